"""Screened Poisson surface reconstruction (Kazhdan, Bolitho and Hoppe 2006; Kazhdan and
Hoppe 2013) on a dense grid.

The oriented points define a vector field ``V``: each normal, weighted by the surface area
its point stands for (``h^2 / density``, the density of samples per cell from a blurred splat
of the points), is splatted trilinearly onto the faces of a cell-centred grid of ``2**depth``
cells per side (a staggered, MAC-style layout, so divergence and gradient are exact adjoints)
and blurred once by ``[1 2 1] / 4`` along each axis. The indicator ``u`` (1
inside, 0 outside, Dirichlet 0 at the grid boundary) minimises

    ``sum_faces (grad u + V)^2 + alpha sum_p w_p (u(p) - 1/2)^2``

whose normal equations ``(-L + alpha S) u = div V + alpha/2 s`` (``L`` the 7-point Laplacian,
``S = sum_p w_p b_p b_p^T`` with ``b_p`` the trilinear weights of point p, ``s = sum_p w_p b_p``)
are solved by conjugate gradients preconditioned with a symmetric geometric multigrid V-cycle
(trilinear prolongation, its transpose as restriction; red-black Gauss-Seidel on the coarse
levels, where the screening is its diagonal, and damped Jacobi on the full operator at the
finest level, so the screening's coupling between cells is smoothed too), all in numba.
The second term is the screening: it pulls the level set through the points.

The surface is the level ``mean(u(p))`` (scikit-image's marching cubes). Each vertex carries
the attribute ``density``, the sampling density around it (splatted sample area, blurred,
relative to the median of the points'); ``trim`` drops vertices whose density falls below
that fraction, the unsupported surface the solver closes over holes.
"""

import numba
import numpy as np

from ..errors import InputError
from ..memory import check_allocation
from ..progress import check_cancelled, report
from ..results import Mesh
from ._common import as_normals, as_points, compact, vertex_normals


# --- grid kernels ---------------------------------------------------------------------------
@numba.njit(cache=True, nogil=True, inline="always")
def _corner(c, i0, j0, k0, fx, fy, fz, shape):
    """Corner ``c`` (0..7) of the grid cell at (i0, j0, k0): its index (i, j, k), its
    trilinear weight for fractional offsets (fx, fy, fz), and whether it lies in a grid of
    ``shape``."""
    di, dj, dk = c >> 2, (c >> 1) & 1, c & 1
    i, j, k = i0 + di, j0 + dj, k0 + dk
    inside = 0 <= i < shape[0] and 0 <= j < shape[1] and 0 <= k < shape[2]
    b = (fx if di else 1.0 - fx) * (fy if dj else 1.0 - fy) * (fz if dk else 1.0 - fz)
    return i, j, k, b, inside


@numba.njit(cache=True, nogil=True, inline="always")
def _cell(g, p):
    """Cell (i0, j0, k0) holding grid point ``g[p]`` and the fractional offsets in it."""
    x, y, z = g[p, 0], g[p, 1], g[p, 2]
    i0 = int(np.floor(x))
    j0 = int(np.floor(y))
    k0 = int(np.floor(z))
    return i0, j0, k0, x - i0, y - j0, z - k0


@numba.njit(cache=True, nogil=True)
def _splat(grid, g, values, squared=False):
    """Trilinear splat of ``values`` at grid coordinates ``g``; ``squared`` splats with the
    squared weights (for the screening term's diagonal)."""
    for p in range(g.shape[0]):
        i0, j0, k0, fx, fy, fz = _cell(g, p)
        for c in range(8):
            i, j, k, b, inside = _corner(c, i0, j0, k0, fx, fy, fz, grid.shape)
            if inside:
                grid[i, j, k] += (b * b if squared else b) * values[p]


@numba.njit(cache=True, nogil=True, parallel=True)
def _sample(grid, g):
    out = np.zeros(g.shape[0])
    for p in numba.prange(g.shape[0]):
        i0, j0, k0, fx, fy, fz = _cell(g, p)
        acc = 0.0
        for c in range(8):
            i, j, k, b, inside = _corner(c, i0, j0, k0, fx, fy, fz, grid.shape)
            if inside:
                acc += b * grid[i, j, k]
        out[p] = acc
    return out


@numba.njit(cache=True, nogil=True)
def _screen_add(u, out, g, w, alpha):
    """out += alpha * sum_p w_p b_p (b_p . u)."""
    for p in range(g.shape[0]):
        i0, j0, k0, fx, fy, fz = _cell(g, p)
        acc = 0.0
        for c in range(8):
            i, j, k, b, inside = _corner(c, i0, j0, k0, fx, fy, fz, u.shape)
            if inside:
                acc += b * u[i, j, k]
        acc *= alpha * w[p]
        for c in range(8):
            i, j, k, b, inside = _corner(c, i0, j0, k0, fx, fy, fz, u.shape)
            if inside:
                out[i, j, k] += b * acc


@numba.njit(cache=True, nogil=True, inline="always")
def _stencil_row(x, i, j, zero, c, D, alpha, out):
    """One k-row of ``c (6 x - sum of neighbours) + alpha D x`` (zero outside the grid)."""
    nx, ny, nz = x.shape
    xa = x[i - 1, j] if i > 0 else zero
    xb = x[i + 1, j] if i < nx - 1 else zero
    xc = x[i, j - 1] if j > 0 else zero
    xd = x[i, j + 1] if j < ny - 1 else zero
    xr = x[i, j]
    Dr = D[i, j]
    o = out[i, j]
    for k in range(nz):
        s = xa[k] + xb[k] + xc[k] + xd[k]
        if k > 0:
            s += xr[k - 1]
        if k < nz - 1:
            s += xr[k + 1]
        o[k] = c * (6.0 * xr[k] - s) + alpha * Dr[k] * xr[k]


def _apply_py(x, c, D, alpha, out):
    """out = c (6 x - sum of the 6 neighbours, 0 outside) + alpha D x."""
    nx, ny, nz = x.shape
    zero = np.zeros(nz, x.dtype)
    for i in numba.prange(nx):
        for j in range(ny):
            _stencil_row(x, i, j, zero, c, D, alpha, out)


def _gauss_seidel_py(x, b, c, D, alpha, color):
    """In-place Gauss-Seidel update of the cells with (i + j + k) % 2 == color (red-black)."""
    nx, ny, nz = x.shape
    zero = np.zeros(nz, x.dtype)
    for i in numba.prange(nx):
        for j in range(ny):
            xa = x[i - 1, j] if i > 0 else zero
            xb = x[i + 1, j] if i < nx - 1 else zero
            xc = x[i, j - 1] if j > 0 else zero
            xd = x[i, j + 1] if j < ny - 1 else zero
            xr = x[i, j]
            Dr = D[i, j]
            br = b[i, j]
            for k in range((i + j + color) % 2, nz, 2):
                s = xa[k] + xb[k] + xc[k] + xd[k]
                if k > 0:
                    s += xr[k - 1]
                if k < nz - 1:
                    s += xr[k + 1]
                xr[k] = (br[k] + c * s) / (6.0 * c + alpha * Dr[k])


def _restrict_py(f, out):
    """Coarse = P^T fine / 8 with the cell-centred trilinear prolongation P."""
    nx, ny, nz = out.shape
    fx, fy, fz = f.shape
    w = np.array([0.25, 0.75, 0.75, 0.25])
    for I in numba.prange(nx):
        for J in range(ny):
            for K in range(nz):
                acc = 0.0
                for a in range(4):
                    i = 2 * I - 1 + a
                    if i < 0 or i >= fx:
                        continue
                    for b in range(4):
                        j = 2 * J - 1 + b
                        if j < 0 or j >= fy:
                            continue
                        wab = w[a] * w[b]
                        for c in range(4):
                            k = 2 * K - 1 + c
                            if k < 0 or k >= fz:
                                continue
                            acc += wab * w[c] * f[i, j, k]
                out[I, J, K] = acc / 8.0


def _prolong_add_py(cg, f):
    """fine += P coarse (cell-centred trilinear: weights 3/4, 1/4 per axis)."""
    fx, fy, fz = f.shape
    cx, cy, cz = cg.shape
    for i in numba.prange(fx):
        I0 = i // 2
        I1 = I0 - 1 if i % 2 == 0 else I0 + 1
        for j in range(fy):
            J0 = j // 2
            J1 = J0 - 1 if j % 2 == 0 else J0 + 1
            for k in range(fz):
                K0 = k // 2
                K1 = K0 - 1 if k % 2 == 0 else K0 + 1
                acc = 0.0
                for a in range(2):
                    I = I0 if a == 0 else I1
                    if I < 0 or I >= cx:
                        continue
                    wa = 0.75 if a == 0 else 0.25
                    for b in range(2):
                        J = J0 if b == 0 else J1
                        if J < 0 or J >= cy:
                            continue
                        wb = 0.75 if b == 0 else 0.25
                        for c in range(2):
                            K = K0 if c == 0 else K1
                            if K < 0 or K >= cz:
                                continue
                            wc = 0.75 if c == 0 else 0.25
                            acc += wa * wb * wc * cg[I, J, K]
                f[i, j, k] += acc


@numba.njit(cache=True, nogil=True, parallel=True)
def _divergence(vx, vy, vz, out):
    nx, ny, nz = out.shape
    for i in numba.prange(nx):
        for j in range(ny):
            for k in range(nz):
                out[i, j, k] = (vx[i + 1, j, k] - vx[i, j, k] + vy[i, j + 1, k] - vy[i, j, k]
                                + vz[i, j, k + 1] - vz[i, j, k])


def _dot_py(a, b):
    s = 0.0
    for i in numba.prange(a.size):
        s += np.float64(a[i]) * b[i]
    return s


def _axpy_py(alpha, x, y):
    """y += alpha x (flat arrays)."""
    for i in numba.prange(x.size):
        y[i] += alpha * x[i]


def _jacobi_update_py(x, b, ax, dinv, omega):
    """x += omega (b - ax) dinv (flat arrays)."""
    for i in numba.prange(x.size):
        x[i] += omega * (b[i] - ax[i]) * dinv[i]


def _xpby_py(x, beta, y):
    """y = x + beta y (flat arrays)."""
    for i in numba.prange(x.size):
        y[i] = x[i] + beta * y[i]


_SMALL = 64 ** 3  # below this many cells the serial kernels win (no thread start-up)


def _pair(fn):
    par = numba.njit(cache=True, nogil=True, parallel=True)(fn)
    ser = numba.njit(cache=True, nogil=True)(fn)

    def call(*args):
        big = max(a.size for a in args if isinstance(a, np.ndarray)) > _SMALL
        return (par if big else ser)(*args)

    call.__doc__ = fn.__doc__
    return call


_apply = _pair(_apply_py)
_gauss_seidel = _pair(_gauss_seidel_py)
_restrict = _pair(_restrict_py)
_prolong_add = _pair(_prolong_add_py)
_dot = _pair(_dot_py)
_axpy = _pair(_axpy_py)
_xpby = _pair(_xpby_py)
_jacobi_update = _pair(_jacobi_update_py)


# --- multigrid-preconditioned conjugate gradients ------------------------------------------
class _Hierarchy:
    _omega = 2.0 / 3.0  # damped Jacobi weight at the finest level

    def __init__(self, n, D0, alpha, smooth=1, coarsest=4, fine_apply=None):
        self.alpha = alpha
        self.fine_apply = fine_apply
        self.fine_dinv = (1.0 / (6.0 + alpha * D0)).astype(np.float32) if fine_apply else None
        self.smooth = smooth
        self.levels = []
        D = D0
        size = n
        level = 0
        while True:
            self.levels.append({"c": 4.0 ** (-level), "D": D, "shape": D.shape,
                                "x": np.zeros(D.shape, np.float32),
                                "t": np.zeros(D.shape if level == 0 else (1, 1, 1),
                                              np.float32),
                                "r": np.zeros(D.shape, np.float32),
                                "b": np.zeros(D.shape, np.float32)})
            if size <= coarsest or size % 2:
                break
            size //= 2
            Dc = np.zeros((size,) * 3, np.float32)
            _restrict(D, Dc)
            D = Dc
            level += 1

    def _smooth(self, L, b, sweeps, reverse=False):
        """Red-black Gauss-Seidel sweeps (black-red when ``reverse``: the adjoint, so that
        pre- and post-smoothing together keep the V-cycle symmetric)."""
        order = (1, 0) if reverse else (0, 1)
        for _ in range(sweeps):
            for color in order:
                _gauss_seidel(L["x"], b, L["c"], L["D"], self.alpha, color)

    def _fine_jacobi(self, L, b, sweeps):
        """Damped Jacobi on the full finest operator (with the screening's off-diagonal
        coupling, which the coarse levels only know as its diagonal)."""
        for _ in range(sweeps):
            self.fine_apply(L["x"], L["t"])
            _jacobi_update(L["x"].ravel(), b.ravel(), L["t"].ravel(), self.fine_dinv.ravel(),
                           self._omega)

    def vcycle(self, b, out):
        """out = M^-1 b (a symmetric positive definite V-cycle)."""
        self.levels[0]["b"][...] = b
        nl = len(self.levels)
        for lv in range(nl):
            L = self.levels[lv]
            L["x"][...] = 0.0
            if lv == nl - 1:
                self._smooth(L, L["b"], 20)
                self._smooth(L, L["b"], 20, reverse=True)
                break
            if lv == 0 and self.fine_apply is not None:
                self._fine_jacobi(L, L["b"], 2)
                self.fine_apply(L["x"], L["r"])
            else:
                self._smooth(L, L["b"], self.smooth)
                _apply(L["x"], L["c"], L["D"], self.alpha, L["r"])
            L["r"][...] = L["b"] - L["r"]
            _restrict(L["r"], self.levels[lv + 1]["b"])
        for lv in range(nl - 2, -1, -1):
            L = self.levels[lv]
            _prolong_add(self.levels[lv + 1]["x"], L["x"])
            if lv == 0 and self.fine_apply is not None:
                self._fine_jacobi(L, L["b"], 2)
            else:
                self._smooth(L, L["b"], self.smooth, reverse=True)
        out[...] = self.levels[0]["x"]


def _pcg(b, apply_A, precond, tol, max_iter, cancelled=None, progress=None):
    x = np.zeros_like(b)
    r = b.copy()
    z = np.zeros_like(b)
    Ap = np.zeros_like(b)
    precond(r, z)
    p = z.copy()
    rz = _dot(r.ravel(), z.ravel())
    bnorm = np.sqrt(_dot(b.ravel(), b.ravel()))
    if bnorm == 0:
        return x, 0, 0.0
    rel = 1.0
    for it in range(1, max_iter + 1):
        check_cancelled(cancelled)
        apply_A(p, Ap)
        pAp = _dot(p.ravel(), Ap.ravel())
        if pAp <= 0:
            break
        a = rz / pAp
        _axpy(a, p.ravel(), x.ravel())
        _axpy(-a, Ap.ravel(), r.ravel())
        rel = np.sqrt(_dot(r.ravel(), r.ravel())) / bnorm
        report(progress, min(1.0, np.log(max(rel, 1e-12)) / np.log(tol)), "poisson solve")
        if rel < tol:
            break
        precond(r, z)
        rz_new = _dot(r.ravel(), z.ravel())
        _xpby(z.ravel(), rz_new / rz, p.ravel())
        rz = rz_new
    return x, it, rel


def _blur(a, passes=2):
    """Separable [1 2 1]/4 blur along each axis, ``passes`` times (zero outside)."""
    out = a.astype(np.float32)
    for _ in range(passes):
        for ax in range(3):
            pad = np.pad(out, [(1, 1) if d == ax else (0, 0) for d in range(3)])
            sl = [slice(None)] * 3
            lo, mid, hi = list(sl), list(sl), list(sl)
            lo[ax], mid[ax], hi[ax] = slice(0, -2), slice(1, -1), slice(2, None)
            out = 0.25 * pad[tuple(lo)] + 0.5 * pad[tuple(mid)] + 0.25 * pad[tuple(hi)]
    return out


#: Bytes per grid cell: V (3 staggered), rhs, D, density, PCG (x, r, z, p, Ap), multigrid
#: (4 per level, 8/7 over the levels), float32; the grid is (2**depth + 1, 2**depth, 2**depth).
CELL_BYTES = 4 * (3 + 3 + 5 + 4 * 8 / 7 + 1)


def poisson_reconstruct(points, normals, *, depth=8, scale=1.1, screening=1.0,
                        trim=0.0, tolerance=1e-4, max_iterations=80, return_grid=False,
                        progress=None, cancelled=None):
    """Watertight mesh of an oriented point set by screened Poisson reconstruction.

    Parameters
    ----------
    points : (N, 3) array or PointCloud
        Samples of the surface (world metres); a PointCloud brings its normals.
    normals : (N, 3) array or None
        Outward normals (need not be unit; they are normalised). Required.
    depth : int
        Grid of ``2**depth`` cells per side (5..9; 8 = 256^3, as Open3D's ``depth``).
    scale : float
        The grid's cube is the points' bounding cube enlarged by this factor.
    screening : float
        ``alpha``, the weight of the screening term (0 = the unscreened 2006 method); larger
        values follow the points more closely (sharper features, but also more of their
        noise): on 200 k samples with 0.05 % noise 1.0 is more accurate than 4.0.
    trim : float
        Drop vertices whose sampling density is below ``trim`` times the points' median
        density (0 keeps the watertight surface; 0.1 - 0.5 removes surface closed over holes).
    tolerance : float
        Relative residual at which conjugate gradients stop.
    max_iterations : int
        Conjugate gradient iterations at most.
    return_grid : bool
        Also return a dict with ``indicator`` (the solved grid), ``origin``, ``cell``, ``iso``,
        ``iterations``, ``residual``.

    Returns
    -------
    Mesh
        Vertices (metres), outward-facing triangles, vertex normals, attribute ``density``.
    """
    if normals is None and getattr(points, "normals", None) is not None:
        normals = points.normals
    pts = as_points(points, "poisson points", min_count=10)
    if normals is None:
        raise InputError("poisson: the points have no normals; Poisson reconstruction needs "
                         "oriented points (estimate normals first, e.g. "
                         "core.surface.estimate_normals, or use method tsdf with depth maps)")
    nrm = as_normals(normals, len(pts), "poisson normals")
    depth = int(depth)
    if not 4 <= depth <= 10:
        raise InputError(f"poisson: depth {depth} must lie in [4, 10]")
    if not scale >= 1.0:
        raise InputError("poisson: scale must be at least 1")
    if screening < 0:
        raise InputError("poisson: screening must be >= 0")
    n = 2 ** depth
    check_allocation("Poisson grid", (n + 1, n, n), CELL_BYTES, "lower depth")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    side = float((hi - lo).max()) * scale
    if side <= 0:
        raise InputError("poisson: all points coincide")
    origin = (lo + hi) / 2 - side / 2
    h = side / n
    g = (pts - origin) / h - 0.5
    # area each point stands for, from the sampling density around it: points splatted on the
    # grid and blurred (about 3 cells wide) count the samples per cell of surface, so a point
    # speaks for ``h^2 / density`` of it (Kazhdan et al. weight by a kernel density estimate too)
    count = np.zeros((n, n, n), np.float32)
    _splat(count, g, np.ones(len(pts)))
    rho = _sample(_blur(count, passes=2), g)
    del count
    w = 1.0 / np.maximum(rho, 1e-3)
    w = np.minimum(w, 10.0 * np.median(w))
    report(progress, 0.05, "poisson: splatting normals")
    vx = np.zeros((n + 1, n, n), np.float32)
    vy = np.zeros((n, n + 1, n), np.float32)
    vz = np.zeros((n, n, n + 1), np.float32)
    for ax, grid in enumerate((vx, vy, vz)):
        ga = g.copy()
        ga[:, ax] += 0.5
        _splat(grid, ga, nrm[:, ax] * w)
    # one [1 2 1] / 4 pass per axis widens the splat to a quadratic-B-spline-like kernel:
    # smoother normal field, less of the points' noise in the surface
    vx, vy, vz = (_blur(a, passes=1) for a in (vx, vy, vz))
    rhs = np.zeros((n, n, n), np.float32)
    _divergence(vx, vy, vz, rhs)
    del vx, vy, vz
    s = np.zeros((n, n, n), np.float32)
    _splat(s, g, w)
    alpha = float(screening)
    rhs += (0.5 * alpha) * s
    D0 = np.zeros((n, n, n), np.float32)
    _splat(D0, g, w, True)
    check_cancelled(cancelled)

    def apply_A(x, out):
        _apply(x, 1.0, D0, 0.0, out)
        if alpha > 0:
            _screen_add(x, out, g, w, alpha)

    hier = _Hierarchy(n, D0, alpha, fine_apply=apply_A if alpha > 0 else None)
    report(progress, 0.1, "poisson: solving")
    u, its, rel = _pcg(rhs, apply_A, hier.vcycle, float(tolerance), int(max_iterations),
                       cancelled, None)
    report(progress, 0.8, "poisson: extracting the surface")
    iso = float(np.mean(_sample(u, g)))
    from skimage.measure import marching_cubes
    vol = (iso - u).astype(np.float32)
    if vol.min() >= 0 or vol.max() <= 0:
        raise InputError("poisson: the indicator has no level set; are the normals oriented "
                         "consistently (all outward)?")
    verts, faces, _, _ = marching_cubes(vol, level=0.0, allow_degenerate=False)
    faces = faces.astype(np.int64)
    dens_grid = _blur(s)
    ref = float(np.median(_sample(dens_grid, g)))
    dens = _sample(dens_grid, verts.astype(np.float64)) / max(ref, 1e-300)
    V = origin + (verts.astype(np.float64) + 0.5) * h
    if trim > 0:
        faces, kept = compact(V, faces, dens >= trim)
        V, dens = V[kept], dens[kept]
    mesh = Mesh(V, faces, None, vertex_normals(V, faces) if len(faces) else None,
                {"density": dens.astype(np.float32)})
    report(progress, 1.0, "poisson done")
    if return_grid:
        return mesh, {"indicator": u, "origin": origin, "cell": h, "iso": iso,
                      "iterations": its, "residual": rel}
    return mesh
