"""Depth from normals: Frankot-Chellappa (Fourier) and least-squares (Poisson) integration.

The normals are turned into the camera frame (``n_cam = R n``; the camera looks along +z, a
visible surface has ``n_cam_z < 0``). Depth is camera z (metres).

Least squares on the mask (``poisson``): one equation per pair of 4-neighbours inside the
mask, using the normalised mean ``m`` of their two normals, which is perpendicular to the
chord between their surface points (exactly so on a sphere):

- orthographic: ``m . (dx, dy, z_b - z_a) = 0`` with ``dx = 1 / fx`` (or ``dy = 1 / fy``)
  metres, i.e. ``m_z (z_b - z_a) = -m_x / fx``;
- perspective: the points are ``z r`` with ``r = K^-1 (u, v, 1)``, so
  ``z_b (m . r_b) = z_a (m . r_a)`` and, in log depth, ``l_b - l_a = log(m . r_a) - log(m . r_b)``,
  weighted by ``|m . r| / |r|`` (the cosine of the viewing angle, small at grazing pixels).

The sparse normal equations (a weighted graph Laplacian on the mask's pixels) are solved by
conjugate gradients with an aggregation-multigrid preconditioner (:func:`solve_laplacian`;
sparse LU in nested-dissection order as the fallback). Frankot and Chellappa (1988) project the gradient field
``p = dz/du, q = dz/dv`` onto integrable ones in the Fourier domain over the whole image
(zero gradient outside the mask; periodic boundaries), fast but biased at the object's edge.

Integration fixes depth up to an offset (orthographic) or a scale (perspective, since
``log z`` is found up to a constant); ``anchor`` sets it so that the nearest point of the
surface has that depth.
"""

import numba
import numpy as np

from ..errors import InputError

METHODS = ("poisson", "frankot_chellappa")


def normals_to_camera(normals, camera):
    """(H, W, 3) world normals -> camera-frame normals ``R n``."""
    return np.asarray(normals, np.float64) @ camera.R.T


def _rays(camera):
    """(H, W, 3) camera-frame rays ``K^-1 (u, v, 1)`` (z = 1)."""
    h, w = camera.height, camera.width
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    Kinv = np.linalg.inv(camera.K)
    pix = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
    return pix @ Kinv.T


def _check(normals, mask, camera):
    n = np.asarray(normals, np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise InputError(f"normals must be (H, W, 3), got shape {n.shape}")
    if mask is None:
        raise InputError("integration needs the object mask (H, W) bool")
    mask = np.asarray(mask, bool)
    if mask.shape != n.shape[:2]:
        raise InputError(f"mask of shape {mask.shape} does not match normals {n.shape[:2]}")
    if (camera.height, camera.width) != n.shape[:2]:
        raise InputError(f"normals of {n.shape[1]}x{n.shape[0]} do not match camera "
                         f"{camera.name!r} of {camera.width}x{camera.height}")
    if not np.all(np.isfinite(n[mask])):
        raise InputError("normals contain NaN or inf inside the mask")
    if not mask.any():
        raise InputError("the mask is empty: nothing to integrate")
    return n, mask


def _edges(mask, axis):
    """Index pairs (a, b) of 4-neighbours inside the mask along ``axis`` (1 = columns)."""
    h, w = mask.shape
    idx = np.arange(h * w).reshape(h, w)
    if axis == 1:
        both = mask[:, :-1] & mask[:, 1:]
        return idx[:, :-1][both], idx[:, 1:][both]
    both = mask[:-1, :] & mask[1:, :]
    return idx[:-1, :][both], idx[1:, :][both]


@numba.njit(cache=True, nogil=True)
def _nd_ranks(h, w, leaf):
    """(h, w) rank of each pixel of an h x w grid in nested-dissection order."""
    rank = np.empty((h, w), np.int64)
    cnt = 0
    # stack rows: y0, y1, x0, x1, state (0 = split, 1 = emit)
    st = np.empty((64 * 64, 5), np.int64)
    top = 0
    st[0, 0], st[0, 1], st[0, 2], st[0, 3], st[0, 4] = 0, h, 0, w, 0
    top = 1
    while top > 0:
        top -= 1
        y0, y1, x0, x1, state = st[top, 0], st[top, 1], st[top, 2], st[top, 3], st[top, 4]
        if y1 <= y0 or x1 <= x0:
            continue
        if state == 1 or (y1 - y0) * (x1 - x0) <= leaf:
            for y in range(y0, y1):
                for x in range(x0, x1):
                    rank[y, x] = cnt
                    cnt += 1
            continue
        if y1 - y0 >= x1 - x0:
            mid = (y0 + y1) // 2
            end = mid + 1
            st[top] = (mid, end, x0, x1, 1)
            st[top + 1] = (end, y1, x0, x1, 0)
            st[top + 2] = (y0, mid, x0, x1, 0)
        else:
            mid = (x0 + x1) // 2
            end = mid + 1
            st[top] = (y0, y1, mid, end, 1)
            st[top + 1] = (y0, y1, end, x1, 0)
            st[top + 2] = (y0, y1, x0, mid, 0)
        top += 3
    return rank


def nested_dissection(mask, leaf=16):
    """Nested-dissection order of the pixels of ``mask``: split the grid across its longer
    side at the middle line, order both halves recursively and the separating line last
    (a line of the full grid separates any subset of it too, for a 5-point stencil).

    Returns
    -------
    perm : (N,) int64
        Position ``k`` of the ordering holds the ``perm[k]``-th mask pixel (row-major).
    """
    mask = np.asarray(mask, bool)
    h, w = mask.shape
    rank = _nd_ranks(h, w, leaf)[mask]
    return np.argsort(rank, kind="stable")


def _aggregation_levels(A, py, px, coarse=4000):
    """Multigrid hierarchy by 2 x 2 pixel aggregation: [(A_l, 1/diag(A_l), P_l)], coarse LU."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    levels = []
    while A.shape[0] > coarse and len(levels) < 12:
        cy, cx = py // 2, px // 2
        key = cy * (int(cx.max()) + 1) + cx
        uniq, first, agg = np.unique(key, return_index=True, return_inverse=True)
        agg = agg.reshape(-1)
        if len(uniq) == A.shape[0]:
            break
        P = sp.csr_matrix((np.ones(len(agg)), (np.arange(len(agg)), agg)),
                          shape=(len(agg), len(uniq)))
        levels.append((A, 1.0 / A.diagonal(), P))
        A = (P.T @ A @ P).tocsr()
        py, px = cy[first], cx[first]
    return levels, spla.splu(A.tocsc())


def _vcycle(levels, lu, r, level=0, sweeps=2, omega=0.8, boost=1.8):
    """One symmetric V-cycle (damped Jacobi smoothing, over-corrected piecewise-constant
    coarse correction): an SPD preconditioner for conjugate gradients."""
    if level == len(levels):
        return lu.solve(r)
    A, dinv, P = levels[level]
    x = omega * dinv * r
    for _ in range(sweeps - 1):
        x += omega * dinv * (r - A @ x)
    x += boost * (P @ _vcycle(levels, lu, P.T @ (r - A @ x), level + 1, sweeps, omega, boost))
    for _ in range(sweeps):
        x += omega * dinv * (r - A @ x)
    return x


def solve_laplacian(A, b, py, px, mask, rtol=1e-9):
    """Solve the (regularised, SPD) weighted grid Laplacian ``A x = b`` of the mask pixels.

    Conjugate gradients preconditioned by an aggregation multigrid V-cycle (2 x 2 pixel
    aggregates, damped Jacobi, direct solve below 4000 unknowns); about 15 iterations for a
    512 x 512 mask. Falls back to sparse LU in nested-dissection order when CG stalls.

    Parameters
    ----------
    A : (N, N) scipy.sparse matrix
    b : (N,) float
    py, px : (N,) int
        Row and column of each unknown's pixel.
    mask : (H, W) bool
        The pixels (for the fallback's ordering).
    """
    import scipy.sparse.linalg as spla
    n = A.shape[0]
    if n <= 4000:
        return spla.splu(A.tocsc()).solve(b)
    levels, lu = _aggregation_levels(A, py, px)
    M = spla.LinearOperator(A.shape, matvec=lambda r: _vcycle(levels, lu, r), dtype=np.float64)
    x, info = spla.cg(A, b, rtol=rtol, atol=0.0, M=M, maxiter=200)
    if info == 0 and np.all(np.isfinite(x)):
        return x
    perm = nested_dissection(mask)
    inv = np.empty(n, np.int64)
    inv[perm] = np.arange(n)
    Ap = A.tocsc()[perm][:, perm].tocsc()
    return spla.splu(Ap, permc_spec="NATURAL", options=dict(SymmetricMode=True)).solve(
        b[perm])[inv]


def poisson_integrate(normals_cam, mask, camera, perspective=None):
    """Least-squares integration of camera-frame normals on the mask.

    The system of :func:`poisson_system` solved by :func:`solve_laplacian`.

    Parameters
    ----------
    normals_cam : (H, W, 3) float
        Unit normals in the camera frame (facing the camera: z < 0).
    mask : (H, W) bool
    camera : Camera
        Intrinsics (and the model, when ``perspective`` is None).
    perspective : bool, optional
        Perspective-correct equations (default: the camera's model).

    Returns
    -------
    depth : (H, W) float64
        Orthographic: camera z up to an offset. Perspective: ``log z`` up to an offset.
        NaN outside the mask.
    """
    A, rvec, pix = poisson_system(normals_cam, mask, camera, perspective)
    h, w = np.shape(mask)
    py, px = np.divmod(pix, w)
    x = solve_laplacian(A, rvec, py, px, np.asarray(mask, bool))
    out = np.full(h * w, np.nan)
    out[pix] = x
    return out.reshape(h, w)


def poisson_system(normals_cam, mask, camera, perspective=None):
    """The normal equations of the least-squares integration (see the module docstring).

    Parameters
    ----------
    normals_cam, mask, camera, perspective
        As :func:`poisson_integrate`.

    Returns
    -------
    A : (N, N) scipy.sparse.csr_matrix
        The weighted graph Laplacian of the mask's N pixels (regularised: SPD).
    rhs : (N,) float64
    pixels : (N,) int64
        Flat (row-major) index of each unknown's pixel.
    """
    import scipy.sparse as sp

    n, mask = _check(normals_cam, mask, camera)
    persp = camera.model == "perspective" if perspective is None else bool(perspective)
    h, w = mask.shape
    flat = n.reshape(-1, 3)
    rays = _rays(camera).reshape(-1, 3) if persp else None
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    rows_a, rows_b, rhs, wts = [], [], [], []
    for axis in (1, 0):
        a, b = _edges(mask, axis)
        m = flat[a] + flat[b]
        m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-12)
        if persp:
            da = np.einsum("ij,ij->i", m, rays[a])
            db = np.einsum("ij,ij->i", m, rays[b])
            good = (da < 0) & (db < 0)
            r_mid = 0.5 * (rays[a] + rays[b])
            wt = np.abs(np.einsum("ij,ij->i", m, r_mid)) / np.linalg.norm(r_mid, axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                val = np.log(np.where(good, da / np.where(good, db, 1), 1))
        else:
            good = m[:, 2] < 0
            wt = -m[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                val = -(m[:, 0] / fx if axis == 1 else m[:, 1] / fy) / m[:, 2]
        good &= wt > 1e-3
        rows_a.append(a[good])
        rows_b.append(b[good])
        rhs.append(val[good])
        wts.append(wt[good])
    a = np.concatenate(rows_a)
    b = np.concatenate(rows_b)
    rhs = np.concatenate(rhs)
    wt = np.concatenate(wts)
    pix = np.flatnonzero(mask.ravel())
    col = -np.ones(h * w, np.int64)
    col[pix] = np.arange(len(pix))
    ca, cb = col[a], col[b]
    ne = len(a)
    npx = len(pix)
    w2 = wt * wt
    # normal equations of sum_e w_e^2 (x_b - x_a - r_e)^2 + eps * sum x^2: a weighted graph
    # Laplacian on the mask's pixels
    diag = np.bincount(ca, w2, npx) + np.bincount(cb, w2, npx)
    eps = 1e-9 * (w2.mean() if ne else 1.0)
    rows = np.concatenate([ca, cb, np.arange(npx)])
    cols = np.concatenate([cb, ca, np.arange(npx)])
    vals = np.concatenate([-w2, -w2, diag + eps])
    A = sp.csr_matrix((vals, (rows, cols)), shape=(npx, npx))
    rvec = np.bincount(cb, w2 * rhs, npx) - np.bincount(ca, w2 * rhs, npx)
    return A, rvec, pix


def frankot_chellappa(p, q):
    """Integrate a gradient field in the Fourier domain (Frankot and Chellappa 1988).

    Parameters
    ----------
    p, q : (H, W) float
        ``dz/du`` (along columns) and ``dz/dv`` (along rows), per pixel; finite everywhere.

    Returns
    -------
    z : (H, W) float64
        The integrable surface closest to (p, q) in least squares, zero mean.
    """
    p = np.asarray(p, np.float64)
    q = np.asarray(q, np.float64)
    if p.shape != q.shape or p.ndim != 2:
        raise InputError(f"p and q must be (H, W) of one shape, got {p.shape} and {q.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise InputError("p and q must be finite (set them to 0 outside the object)")
    h, w = p.shape
    wx = 2 * np.pi * np.fft.fftfreq(w)[None, :]
    wy = 2 * np.pi * np.fft.fftfreq(h)[:, None]
    # forward-difference symbols make the discrete derivatives consistent
    dx = np.exp(1j * wx) - 1
    dy = np.exp(1j * wy) - 1
    P = np.fft.fft2(p)
    Q = np.fft.fft2(q)
    den = np.abs(dx) ** 2 + np.abs(dy) ** 2
    den[0, 0] = 1.0
    Z = (np.conj(dx) * P + np.conj(dy) * Q) / den
    Z[0, 0] = 0.0
    return np.real(np.fft.ifft2(Z))


def _fc_depth(n, mask, camera, persp):
    """Frankot-Chellappa from camera-frame normals; returns z (ortho) or log z (persp)."""
    h, w = mask.shape
    nz = np.where(mask, n[..., 2], -1.0)
    nz = np.minimum(nz, -0.05)  # limit gradients at grazing pixels
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    # gradients on the staggered grid between pixel j and j + 1 (forward differences)
    if persp:
        r = _rays(camera)
        den = n[..., 0] * r[..., 0] + n[..., 1] * r[..., 1] + n[..., 2]
        den = np.minimum(np.where(mask, den, -1.0), -0.05)
        p = -(n[..., 0] / fx) / den
        q = -(n[..., 1] / fy) / den
    else:
        p = -(n[..., 0] / fx) / nz
        q = -(n[..., 1] / fy) / nz
    p = np.where(mask, p, 0.0)
    q = np.where(mask, q, 0.0)
    # average neighbouring pixel gradients onto the forward-difference positions
    pe = np.zeros_like(p)
    qe = np.zeros_like(q)
    both_x = mask[:, :-1] & mask[:, 1:]
    both_y = mask[:-1, :] & mask[1:, :]
    pe[:, :-1] = np.where(both_x, 0.5 * (p[:, :-1] + p[:, 1:]), 0.0)
    qe[:-1, :] = np.where(both_y, 0.5 * (q[:-1, :] + q[1:, :]), 0.0)
    return frankot_chellappa(pe, qe)


def integrate_normals(normals, mask, camera, method="poisson", perspective=None, anchor=None):
    """Depth map from a world-frame normal map.

    Parameters
    ----------
    normals : (H, W, 3) float
        World-frame unit normals.
    mask : (H, W) bool
        Pixels of the object.
    camera : Camera
    method : {"poisson", "frankot_chellappa"}
    perspective : bool, optional
        Perspective-correct integration (default: True for a perspective camera).
    anchor : float, optional
        Depth (metres, camera z) given to the nearest pixel; default 1 for a perspective
        camera (the scale is then arbitrary), 0 for orthographic (the offset is arbitrary).

    Returns
    -------
    depth : (H, W) float32
        Camera-z depth (metres), NaN outside the mask.
    """
    if method not in METHODS:
        raise InputError(f"integration method {method!r} is not one of {', '.join(METHODS)}")
    n, mask = _check(normals, mask, camera)
    nc = normals_to_camera(n, camera)
    persp = camera.model == "perspective" if perspective is None else bool(perspective)
    if persp and camera.model == "orthographic":
        raise InputError("perspective integration needs a perspective camera")
    if method == "poisson":
        z = poisson_integrate(nc, mask, camera, persp)
    else:
        z = _fc_depth(nc, mask, camera, persp)
        z = np.where(mask, z, np.nan)
    zm = z[mask]
    if persp:
        a = 1.0 if anchor is None else float(anchor)
        if a <= 0:
            raise InputError("the anchor depth of a perspective camera must be positive")
        z = a * np.exp(z - np.nanmin(zm))
    else:
        a = 0.0 if anchor is None else float(anchor)
        z = z - np.nanmin(zm) + a
    return np.where(mask, z, np.nan).astype(np.float32)


def bounds_anchor(camera, bounds):
    """Camera z of the nearest corner of the object's bounding box (metres), or None."""
    if bounds is None:
        return None
    lo, hi = bounds
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    zc = camera.world_to_camera(corners)[:, 2]
    zmin = float(zc.min())
    if camera.model == "perspective" and zmin <= 0:
        return None
    return zmin


def align_depth(depth, truth, mask, perspective):
    """Best offset (orthographic) or scale (perspective) of ``depth`` onto ``truth`` over
    ``mask`` (the gauge integration cannot know); returns the aligned depth."""
    d = np.asarray(depth, np.float64)
    t = np.asarray(truth, np.float64)
    m = mask & np.isfinite(d) & np.isfinite(t)
    if perspective:
        s = np.sum(d[m] * t[m]) / np.sum(d[m] * d[m])
        return d * s
    return d + np.mean(t[m] - d[m])


def fit_to_bounds(depth, mask, camera, bounds, search=0.5, perspective=None):
    """Fix the gauge of an integrated depth map with the object's bounding box.

    Shading under distant lights says nothing about absolute depth, so the scale
    (perspective: every point slides along its ray) or offset (orthographic) is chosen so
    that the visible surface reaches the faces of the box it should reach: those facing the
    camera and those seen edge-on (``n_face . v >= -0.3``, where the silhouette touches
    them). The misfit of the points' extreme coordinates to those faces is minimised over
    ``exp(+-search)`` (perspective) or ``+-search`` box diagonals (orthographic).

    Parameters
    ----------
    depth : (H, W) float
        Integrated camera-z depth with any gauge (positive for perspective), NaN outside.
    mask : (H, W) bool
    camera : Camera
    bounds : ((3,), (3,)) float
        World bounding box of the object (metres).
    search : float
        Half-width of the gauge range searched.
    perspective : bool, optional
        Whether ``depth`` came from perspective integration (a scale to fit) rather than
        orthographic (an offset); default: the camera's model.

    Returns
    -------
    depth : (H, W) float32
        The same shape with the fitted gauge.
    """
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    centre = 0.5 * (lo + hi)
    diag = float(np.linalg.norm(hi - lo))
    v = camera.center - centre if camera.model == "perspective" else -camera.forward
    v = v / np.linalg.norm(v)
    faces = []  # (axis, sign, coordinate)
    for ax in range(3):
        for sign, coord in ((-1.0, lo[ax]), (1.0, hi[ax])):
            if sign * v[ax] >= -0.3:
                faces.append((ax, sign, coord))
    m = mask & np.isfinite(depth)
    if not faces or m.sum() < 3:
        return np.asarray(depth, np.float32)
    d = np.asarray(depth, np.float64)
    persp = camera.model == "perspective" if perspective is None else bool(perspective)
    origins, dirs = camera.pixel_rays()
    sel = m.ravel()
    o, r, z = origins[sel], dirs[sel], d.ravel()[sel]

    def gauged(g):
        return z * np.exp(g) if persp else z + g * diag

    def cost(g):
        p = o + r * gauged(g)[:, None]
        c = 0.0
        for ax, sign, coord in faces:
            ext = p[:, ax].max() if sign > 0 else p[:, ax].min()
            c += (ext - coord) ** 2
        return c

    grid = np.linspace(-search, search, 41)
    costs = [cost(g) for g in grid]
    i = int(np.argmin(costs))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    phi = (np.sqrt(5) - 1) / 2
    for _ in range(30):
        x1, x2 = b - phi * (b - a), a + phi * (b - a)
        if cost(x1) < cost(x2):
            b = x2
        else:
            a = x1
    g = 0.5 * (a + b)
    out = d * np.exp(g) if persp else d + g * diag
    return np.where(m, out, np.nan).astype(np.float32)
