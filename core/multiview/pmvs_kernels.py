"""Numba kernels of patch-based MVS: patch photo-consistency, refinement, expansion, filters.

A patch p is a small square tangent to the surface: centre ``c`` (3,), unit normal ``n`` (3,)
facing its reference camera ``r``, and a visibility row ``vis`` (n_views,) uint8 with 1 for
the images where it is geometrically visible (in the image, in the silhouette, seen less
than ``max_angle`` off its normal, for an expanded patch also not hidden by a patch made
before it) and 2 for those among them that are also photo-consistent (the paper's V(p) and
V*(p)). Patches live in flat arrays (``centers`` (P, 3), ``normals``
(P, 3), ``ref`` (P,), ``vis`` (P, n), ``score`` (P,) ...), so every kernel here runs over many
patches at once.

The mu x mu sampling grid of a patch is the back-projection onto the patch plane of the
mu x mu pixels around the projection of ``c`` in its reference image, so the reference samples
do not change while the patch moves along its reference ray and turns: they are read once.
Photo-consistency with another image is the normalised cross-correlation (NCC) of the colour
samples (3 mu^2 values, bilinear), and a patch's score is the mean NCC over V*(p) minus the
reference image.

Cameras are the packed arrays of :class:`.views.Views` (perspective only): ``R`` (n, 3, 3),
``t`` (n, 3), ``intr`` (n, 5) = (fx, skew, cx, fy, cy), ``ortho`` (n,), ``size`` (n, 2) and
``centers`` (n, 3); ``images`` (n, H, W, 3) float32 and ``masks`` (n, H, W) uint8.
"""

import math

import numba
import numpy as np
from numba import prange

from ._project import cam_point, to_pixel

_JIT = dict(cache=True, nogil=True)

#: Score of a patch that could not be made (below any NCC).
FAILED = -9.0


@numba.njit(inline="always", **_JIT)
def _ray(R, intr, c, u, v):
    """World direction of the ray through pixel (u, v) of camera c, scaled to camera z = 1."""
    y = (v - intr[c, 4]) / intr[c, 3]
    x = (u - intr[c, 2] - intr[c, 1] * y) / intr[c, 0]
    return (R[c, 0, 0] * x + R[c, 1, 0] * y + R[c, 2, 0],
            R[c, 0, 1] * x + R[c, 1, 1] * y + R[c, 2, 1],
            R[c, 0, 2] * x + R[c, 1, 2] * y + R[c, 2, 2])


@numba.njit(inline="always", **_JIT)
def _bilinear3(images, c, u, v, w, h, out, k):
    """Colour at (u, v) of image c into out[k:k + 3]; False outside the image."""
    if not (u >= 0.0 and v >= 0.0 and u <= w - 1.0 and v <= h - 1.0):
        return False
    x0 = int(u)
    y0 = int(v)
    if x0 > w - 2:
        x0 = w - 2
    if y0 > h - 2:
        y0 = h - 2
    fx = u - x0
    fy = v - y0
    for ch in range(3):
        a = images[c, y0, x0, ch] * (1.0 - fx) + images[c, y0, x0 + 1, ch] * fx
        b = images[c, y0 + 1, x0, ch] * (1.0 - fx) + images[c, y0 + 1, x0 + 1, ch] * fx
        out[k + ch] = a * (1.0 - fy) + b * fy
    return True


@numba.njit(inline="always", **_JIT)
def _project(R, t, intr, ortho, c, X0, X1, X2):
    x, y, z = cam_point(R, t, c, X0, X1, X2)
    if z <= 1e-9:
        return -1e9, -1e9, z
    u, v = to_pixel(intr, ortho, c, x, y, z)
    return u, v, z


@numba.njit(inline="always", **_JIT)
def _patch_cell(R, t, intr, ortho, j, centers_p, p, cell, ncy, ncx):
    """Image cell (cx, cy) of patch p's centre in image j and its camera depth z; cx = -1
    when it is behind the camera or outside the ncy x ncx cells."""
    u, v, z = _project(R, t, intr, ortho, j, centers_p[p, 0], centers_p[p, 1], centers_p[p, 2])
    if z <= 1e-9:
        return -1, -1, z
    cx = int(math.floor((u + 0.5) / cell))
    cy = int(math.floor((v + 0.5) / cell))
    if cx < 0 or cy < 0 or cx >= ncx or cy >= ncy:
        return -1, -1, z
    return cx, cy, z


@numba.njit(inline="always", **_JIT)
def _in_view(j, X0, X1, X2, N0, N1, N2, R, t, intr, ortho, size, centers, masks, use_mask,
             margin, cos_max):
    """Is the patch (X, N) geometrically visible in image j (the paper's V(p) test)?"""
    u, v, z = _project(R, t, intr, ortho, j, X0, X1, X2)
    if z <= 1e-9:
        return False
    w = size[j, 0]
    h = size[j, 1]
    if u < margin or v < margin or u > w - 1 - margin or v > h - 1 - margin:
        return False
    if use_mask and masks[j, int(v + 0.5), int(u + 0.5)] == 0:
        return False
    e0 = centers[j, 0] - X0
    e1 = centers[j, 1] - X1
    e2 = centers[j, 2] - X2
    return N0 * e0 + N1 * e1 + N2 * e2 >= cos_max * math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)


@numba.njit(**_JIT)
def _grid_points(O, D, X0, X1, X2, N0, N1, N2, Xg):
    """Intersect the grid rays ``D`` (m, 3) from ``O`` with the plane through X normal to N."""
    num = N0 * (X0 - O[0]) + N1 * (X1 - O[1]) + N2 * (X2 - O[2])
    for k in range(D.shape[0]):
        den = N0 * D[k, 0] + N1 * D[k, 1] + N2 * D[k, 2]
        if den > -1e-9:
            return False  # the plane is seen edge-on or from behind
        s = num / den
        if s <= 0.0:
            return False
        Xg[k, 0] = O[0] + s * D[k, 0]
        Xg[k, 1] = O[1] + s * D[k, 1]
        Xg[k, 2] = O[2] + s * D[k, 2]
    return True


@numba.njit(**_JIT)
def _ncc_view(j, Xg, A, R, t, intr, ortho, size, images, buf):
    """NCC of the normalised reference samples A (3 m,) with image j's samples at Xg (m, 3);
    -2 when the grid leaves the image."""
    m = Xg.shape[0]
    w = size[j, 0]
    h = size[j, 1]
    for k in range(m):
        u, v, z = _project(R, t, intr, ortho, j, Xg[k, 0], Xg[k, 1], Xg[k, 2])
        if z <= 1e-9 or not _bilinear3(images, j, u, v, w, h, buf, 3 * k):
            return -2.0
    s = 0.0
    ss = 0.0
    sab = 0.0
    for i in range(3 * m):
        b = buf[i]
        s += b
        ss += b * b
        sab += A[i] * b  # A has zero mean, so the mean of b drops out
    var = ss - s * s / (3 * m)
    if var <= 1e-12:
        return 0.0
    return sab / math.sqrt(var)


@numba.njit(**_JIT)
def _mean_ncc(views, nv, O, D, A, X0, X1, X2, N0, N1, N2, R, t, intr, ortho, size, images,
              Xg, buf):
    if nv == 0:
        return -1.0
    if not _grid_points(O, D, X0, X1, X2, N0, N1, N2, Xg):
        return -1.0
    tot = 0.0
    for q in range(nv):
        v = _ncc_view(views[q], Xg, A, R, t, intr, ortho, size, images, buf)
        tot += v if v > -1.5 else -1.0
    return tot / nv


@numba.njit(inline="always", **_JIT)
def _state(x, O, dc, lam0, step, n0, e1, e2):
    """Patch centre and normal for the parameters x = (depth offset in pixels' footprints,
    two tilt angles of the normal)."""
    lam = lam0 + x[0] * step
    X0 = O[0] + lam * dc[0]
    X1 = O[1] + lam * dc[1]
    X2 = O[2] + lam * dc[2]
    ta = math.tan(x[1])
    tb = math.tan(x[2])
    N0 = n0[0] + ta * e1[0] + tb * e2[0]
    N1 = n0[1] + ta * e1[1] + tb * e2[1]
    N2 = n0[2] + ta * e1[2] + tb * e2[2]
    nn = math.sqrt(N0 * N0 + N1 * N1 + N2 * N2)
    return lam, X0, X1, X2, N0 / nn, N1 / nn, N2 / nn


@numba.njit(**_JIT)
def _cost(x, views, nv, O, D, A, dc, lam0, step, n0, e1, e2, max_shift, cos_ref, R, t, intr,
          ortho, size, images, Xg, buf):
    """Minus the mean NCC of the patch of parameters x; 10 outside the allowed range."""
    if abs(x[0]) > max_shift or abs(x[1]) > 1.3 or abs(x[2]) > 1.3:
        return 10.0
    lam, X0, X1, X2, N0, N1, N2 = _state(x, O, dc, lam0, step, n0, e1, e2)
    if lam <= 0.0:
        return 10.0
    e0 = O[0] - X0
    e1_ = O[1] - X1
    e2_ = O[2] - X2
    if N0 * e0 + N1 * e1_ + N2 * e2_ < cos_ref * math.sqrt(e0 * e0 + e1_ * e1_ + e2_ * e2_):
        return 10.0  # the normal must face the reference camera
    return -_mean_ncc(views, nv, O, D, A, X0, X1, X2, N0, N1, N2, R, t, intr, ortho, size,
                      images, Xg, buf)


@numba.njit(**_JIT)
def _nelder_mead(simplex, fv, iters, views, nv, O, D, A, dc, lam0, step, n0, e1, e2,
                 max_shift, cos_ref, R, t, intr, ortho, size, images, Xg, buf):
    """Minimise :func:`_cost` from the simplex (4, 3) with values fv (4,); returns the best
    vertex index."""
    xr = np.empty(3)
    xe = np.empty(3)
    xc = np.empty(3)
    cen = np.empty(3)
    for _ in range(iters):
        # order: best first
        for i in range(1, 4):
            j = i
            while j > 0 and fv[j] < fv[j - 1]:
                tmp = fv[j]
                fv[j] = fv[j - 1]
                fv[j - 1] = tmp
                for k in range(3):
                    tmp = simplex[j, k]
                    simplex[j, k] = simplex[j - 1, k]
                    simplex[j - 1, k] = tmp
                j -= 1
        if fv[3] - fv[0] < 1e-5:
            break
        for k in range(3):
            cen[k] = (simplex[0, k] + simplex[1, k] + simplex[2, k]) / 3.0
            xr[k] = cen[k] + (cen[k] - simplex[3, k])
        fr = _cost(xr, views, nv, O, D, A, dc, lam0, step, n0, e1, e2, max_shift, cos_ref, R,
                   t, intr, ortho, size, images, Xg, buf)
        if fr < fv[0]:
            for k in range(3):
                xe[k] = cen[k] + 2.0 * (cen[k] - simplex[3, k])
            fe = _cost(xe, views, nv, O, D, A, dc, lam0, step, n0, e1, e2, max_shift, cos_ref,
                       R, t, intr, ortho, size, images, Xg, buf)
            if fe < fr:
                simplex[3, :] = xe
                fv[3] = fe
            else:
                simplex[3, :] = xr
                fv[3] = fr
        elif fr < fv[2]:
            simplex[3, :] = xr
            fv[3] = fr
        else:
            if fr < fv[3]:
                for k in range(3):
                    xc[k] = cen[k] + 0.5 * (xr[k] - cen[k])
            else:
                for k in range(3):
                    xc[k] = cen[k] + 0.5 * (simplex[3, k] - cen[k])
            fc = _cost(xc, views, nv, O, D, A, dc, lam0, step, n0, e1, e2, max_shift, cos_ref,
                       R, t, intr, ortho, size, images, Xg, buf)
            if fc < min(fr, fv[3]):
                simplex[3, :] = xc
                fv[3] = fc
            else:
                for i in range(1, 4):
                    for k in range(3):
                        simplex[i, k] = simplex[0, k] + 0.5 * (simplex[i, k] - simplex[0, k])
                    fv[i] = _cost(simplex[i], views, nv, O, D, A, dc, lam0, step, n0, e1, e2,
                                  max_shift, cos_ref, R, t, intr, ortho, size, images, Xg, buf)
    best = 0
    for i in range(1, 4):
        if fv[i] < fv[best]:
            best = i
    return best


@numba.njit(inline="always", **_JIT)
def _near_planes(X0, X1, X2, N0, N1, N2, foot_x, centers_p, normals_p, foot_p, q, rho_px):
    """The paper's neighbour test between the patch (X, N) of ``foot_x`` metres per pixel and
    patch q: both centres within 2 rho of the other's plane, rho being ``rho_px`` pixel
    footprints."""
    d0 = X0 - centers_p[q, 0]
    d1 = X1 - centers_p[q, 1]
    d2 = X2 - centers_p[q, 2]
    a = abs(d0 * N0 + d1 * N1 + d2 * N2)
    b = abs(d0 * normals_p[q, 0] + d1 * normals_p[q, 1] + d2 * normals_p[q, 2])
    return a + b < rho_px * (foot_x + foot_p[q])


@numba.njit(inline="always", **_JIT)
def _occluded(j, X0, X1, X2, N0, N1, N2, foot_new, R, t, intr, ortho, cl_start, cl_pid,
              cl_depth, centers_p, normals_p, foot_p, cell, ncy, ncx, rho_px):
    """The depth-map test of V(p): does a registered patch lie in front of (X, N) in image j's
    cell without being its neighbour? ``cl_*`` are :func:`cell_lists` of the patches made so
    far (a single-entry ``cl_start`` means none)."""
    if cl_start.shape[0] <= 1:
        return False
    u, v, z = _project(R, t, intr, ortho, j, X0, X1, X2)
    if z <= 1e-9:
        return False
    cx = int(math.floor((u + 0.5) / cell))
    cy = int(math.floor((v + 0.5) / cell))
    if cx < 0 or cy < 0 or cx >= ncx or cy >= ncy:
        return False
    qc = (j * ncy + cy) * ncx + cx
    for e in range(cl_start[qc], cl_start[qc + 1]):
        if cl_depth[e] < z and not _near_planes(X0, X1, X2, N0, N1, N2, foot_new, centers_p,
                                                normals_p, foot_p, cl_pid[e], rho_px):
            return True
    return False


@numba.njit(**_JIT)
def make_patch(c0, n0, r, u0, v0, half, thr0, thr, gamma, cos_max, max_shift, iters,
               min_std, use_mask, R, t, intr, ortho, size, centers, images, masks,
               cl_start, cl_pid, cl_depth, centers_p, normals_p, foot_p, cell, ncy, ncx,
               rho_px, out_c, out_n, out_vis, out_col):
    """Build, refine and verify one patch (the paper's section 3.2, steps shared by the
    initial matching and the expansion).

    Parameters
    ----------
    c0, n0 : (3,) float64
        Initial centre (world metres) and unit normal (facing camera ``r``).
    r : int
        Reference image.
    u0, v0 : float
        Pixel of image ``r`` whose ray the patch centre stays on.
    half : int
        Half the grid size (mu = 2 half + 1 pixels).
    thr0, thr : float
        NCC an image needs to count as photo-consistent before and after refinement.
    gamma : int
        Images the patch must be photo-consistent in, the reference included.
    cos_max : float
        Cosine of the largest angle between the normal and the direction to a camera that
        sees the patch.
    max_shift : float
        Largest move of the centre along the ray during refinement, in pixel footprints.
    iters : int
        Nelder-Mead iterations of the refinement (depth and two normal angles).
    min_std : float
        Smallest standard deviation of the reference samples relative to their mean: flat
        patches (smooth shading, no texture) correlate with anything and are refused.
    cl_start, cl_pid, cl_depth : (n ncy ncx + 1,), (E,), (E,)
        :func:`cell_lists` of the patches made so far (``centers_p`` (P, 3), ``normals_p``
        (P, 3), ``foot_p`` (P,) metres per pixel), for the depth-map test of V(p): an image
        where a non-neighbour patch lies in front of the new one in its cell (``cell``
        pixels, ``ncy`` x ``ncx`` per image; neighbours within ``rho_px`` footprints) does
        not see it. A ``cl_start`` of one entry skips the test (the initial matching).

    Returns
    -------
    float
        The patch's mean NCC over its photo-consistent images, or :data:`FAILED`;
        ``out_c``, ``out_n`` (3,), ``out_vis`` (n,) and ``out_col`` (3,) receive it.
    """
    n = R.shape[0]
    mu = 2 * half + 1
    m = mu * mu
    w = size[r, 0]
    h = size[r, 1]
    if u0 < half + 1 or v0 < half + 1 or u0 > w - half - 2 or v0 > h - half - 2:
        return FAILED
    O = centers[r]
    D = np.empty((m, 3))
    A = np.empty(3 * m)
    k = 0
    for dv in range(-half, half + 1):
        for du in range(-half, half + 1):
            d0, d1, d2 = _ray(R, intr, r, u0 + du, v0 + dv)
            D[k, 0] = d0
            D[k, 1] = d1
            D[k, 2] = d2
            _bilinear3(images, r, u0 + du, v0 + dv, w, h, A, 3 * k)
            k += 1
    mean = 0.0
    for i in range(3 * m):
        mean += A[i]
    mean /= 3 * m
    # the patch's colour: the reference image at its centre (the grid's middle sample)
    col0 = A[3 * (m // 2)]
    col1 = A[3 * (m // 2) + 1]
    col2 = A[3 * (m // 2) + 2]
    ss = 0.0
    for i in range(3 * m):
        A[i] -= mean
        ss += A[i] * A[i]
    if ss < 3 * m * (min_std * mean) ** 2 or mean <= 0.0:
        return FAILED
    inv = 1.0 / math.sqrt(ss)
    for i in range(3 * m):
        A[i] *= inv
    # the patch centre on the reference ray through (u0, v0)
    dc0, dc1, dc2 = _ray(R, intr, r, u0, v0)
    dc = np.array([dc0, dc1, dc2])
    x, y, lam0 = cam_point(R, t, r, c0[0], c0[1], c0[2])
    if lam0 <= 1e-9:
        return FAILED
    step = lam0 / intr[r, 0]  # metres of depth per pixel of footprint
    # tangent basis of the initial normal
    a0, a1, a2 = 1.0, 0.0, 0.0
    if abs(n0[0]) > 0.8:
        a0, a1, a2 = 0.0, 1.0, 0.0
    e1 = np.array([n0[1] * a2 - n0[2] * a1, n0[2] * a0 - n0[0] * a2, n0[0] * a1 - n0[1] * a0])
    e1 /= math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e2 = np.array([n0[1] * e1[2] - n0[2] * e1[1], n0[2] * e1[0] - n0[0] * e1[2],
                   n0[0] * e1[1] - n0[1] * e1[0]])
    Xg = np.empty((m, 3))
    buf = np.empty(3 * m)
    views = np.empty(n, np.int64)
    margin = half + 1.0
    cos_ref = 0.5 * cos_max  # the reference may see the patch more obliquely while it turns
    # initial V*(p): images where the initial patch is visible and photo-consistent
    X0 = O[0] + lam0 * dc0
    X1 = O[1] + lam0 * dc1
    X2 = O[2] + lam0 * dc2
    if not _grid_points(O, D, X0, X1, X2, n0[0], n0[1], n0[2], Xg):
        return FAILED
    foot0 = lam0 / intr[r, 0]
    nv = 0
    for j in range(n):
        if j == r or not _in_view(j, X0, X1, X2, n0[0], n0[1], n0[2], R, t, intr, ortho, size,
                                  centers, masks, use_mask, margin, cos_max):
            continue
        if _occluded(j, X0, X1, X2, n0[0], n0[1], n0[2], foot0, R, t, intr, ortho, cl_start,
                     cl_pid, cl_depth, centers_p, normals_p, foot_p, cell, ncy, ncx, rho_px):
            continue
        if _ncc_view(j, Xg, A, R, t, intr, ortho, size, images, buf) >= thr0:
            views[nv] = j
            nv += 1
    if nv + 1 < gamma:
        return FAILED
    # refinement: depth along the ray and two normal angles, maximising the mean NCC
    simplex = np.zeros((4, 3))
    simplex[1, 0] = 1.0
    simplex[2, 1] = 0.15
    simplex[3, 2] = 0.15
    fv = np.empty(4)
    for i in range(4):
        fv[i] = _cost(simplex[i], views, nv, O, D, A, dc, lam0, step, n0, e1, e2, max_shift,
                      cos_ref, R, t, intr, ortho, size, images, Xg, buf)
    b = _nelder_mead(simplex, fv, iters, views, nv, O, D, A, dc, lam0, step, n0, e1, e2,
                     max_shift, cos_ref, R, t, intr, ortho, size, images, Xg, buf)
    if fv[b] >= 10.0:
        return FAILED
    lam, X0, X1, X2, N0, N1, N2 = _state(simplex[b], O, dc, lam0, step, n0, e1, e2)
    # final V(p) and V*(p)
    if not _in_view(r, X0, X1, X2, N0, N1, N2, R, t, intr, ortho, size, centers, masks,
                    use_mask, margin, cos_max):
        return FAILED
    if not _grid_points(O, D, X0, X1, X2, N0, N1, N2, Xg):
        return FAILED
    good = 0
    tot = 0.0
    for j in range(n):
        out_vis[j] = 0
        if j == r:
            continue
        if not _in_view(j, X0, X1, X2, N0, N1, N2, R, t, intr, ortho, size, centers, masks,
                        use_mask, margin, cos_max):
            continue
        # V(p) after refinement: only the images where no other surface hides the patch
        if _occluded(j, X0, X1, X2, N0, N1, N2, lam / intr[r, 0], R, t, intr, ortho, cl_start,
                     cl_pid, cl_depth, centers_p, normals_p, foot_p, cell, ncy, ncx, rho_px):
            continue
        out_vis[j] = 1
        s = _ncc_view(j, Xg, A, R, t, intr, ortho, size, images, buf)
        if s >= thr:
            out_vis[j] = 2
            good += 1
            tot += s
    out_vis[r] = 2
    if good + 1 < gamma:
        return FAILED
    out_c[0] = X0
    out_c[1] = X1
    out_c[2] = X2
    out_n[0] = N0
    out_n[1] = N1
    out_n[2] = N2
    out_col[0] = col0
    out_col[1] = col1
    out_col[2] = col2
    return tot / good


@numba.njit(parallel=True, **_JIT)
def match_seeds(I, slot_feat, fu, fv, cand_start, cand_xyz, occ, cell, half, thr0, thr,
                gamma, cos_max, max_shift, iters, min_std, max_tries, use_mask, R, t, intr,
                ortho, size, centers, images, masks, out_c, out_n, out_vis, out_col,
                out_score):
    """Initial patches from the features ``slot_feat`` (S,) of image I (one per block, so no
    two compete for a cell): each feature's triangulated matches ``cand_xyz[cand_start[f]:
    cand_start[f + 1]]`` (sorted by depth in I) are tried nearest first, with the normal
    facing I, until one gives a patch (the paper's section 3.2). Features in a cell of I that
    already holds a patch (``occ`` (n, ncy, ncx) > 0) are skipped."""
    S = slot_feat.shape[0]
    # no depth-map test for the seeds (the paper's V(p) of a seed is its photo-consistency)
    no_start = np.zeros(1, np.int64)
    no_pid = np.zeros(0, np.int64)
    no_depth = np.zeros(0)
    no_c = np.zeros((0, 3))
    no_foot = np.zeros(0)
    for s in prange(S):
        out_score[s] = FAILED
        f = slot_feat[s]
        if f < 0:
            continue
        u = fu[f]
        v = fv[f]
        cy = int(v + 0.5) // cell
        cx = int(u + 0.5) // cell
        if cy < occ.shape[1] and cx < occ.shape[2] and occ[I, cy, cx] > 0:
            continue
        n0 = np.empty(3)
        c0 = np.empty(3)
        tries = 0
        for q in range(cand_start[f], cand_start[f + 1]):
            if tries >= max_tries:
                break
            tries += 1
            c0[0] = cand_xyz[q, 0]
            c0[1] = cand_xyz[q, 1]
            c0[2] = cand_xyz[q, 2]
            d0 = centers[I, 0] - c0[0]
            d1 = centers[I, 1] - c0[1]
            d2 = centers[I, 2] - c0[2]
            dn = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            n0[0] = d0 / dn
            n0[1] = d1 / dn
            n0[2] = d2 / dn
            sc = make_patch(c0, n0, I, u, v, half, thr0, thr, gamma, cos_max, max_shift, iters,
                            min_std, use_mask, R, t, intr, ortho, size, centers, images, masks,
                            no_start, no_pid, no_depth, no_c, no_c, no_foot, cell, 1, 1, 1.0,
                            out_c[s], out_n[s], out_vis[s], out_col[s])
            if sc > FAILED:
                out_score[s] = sc
                break


@numba.njit(**_JIT)
def epipolar_pairs(fu, fv, kind, start, near, Fm, I, max_dist):
    """Candidate matches of the features of image I: every feature of the same type in an
    image J with ``near[I, J]`` within ``max_dist`` pixels of the feature's epipolar line.

    Returns
    -------
    (K,) int64 feature of I, (K,) int64 feature of J, (K,) int64 image J.
    """
    cap = 1024
    fa = np.empty(cap, np.int64)
    fb = np.empty(cap, np.int64)
    fj = np.empty(cap, np.int64)
    k = 0
    n = near.shape[0]
    for f in range(start[I], start[I + 1]):
        u = fu[f]
        v = fv[f]
        for J in range(n):
            if near[I, J] == 0:
                continue
            l0 = Fm[I, J, 0, 0] * u + Fm[I, J, 0, 1] * v + Fm[I, J, 0, 2]
            l1 = Fm[I, J, 1, 0] * u + Fm[I, J, 1, 1] * v + Fm[I, J, 1, 2]
            l2 = Fm[I, J, 2, 0] * u + Fm[I, J, 2, 1] * v + Fm[I, J, 2, 2]
            nl = math.sqrt(l0 * l0 + l1 * l1)
            if nl <= 0.0:
                continue
            lim = max_dist * nl
            for g in range(start[J], start[J + 1]):
                if kind[g] != kind[f]:
                    continue
                if abs(l0 * fu[g] + l1 * fv[g] + l2) <= lim:
                    if k == cap:
                        cap *= 2
                        fa2 = np.empty(cap, np.int64)
                        fb2 = np.empty(cap, np.int64)
                        fj2 = np.empty(cap, np.int64)
                        fa2[:k] = fa[:k]
                        fb2[:k] = fb[:k]
                        fj2[:k] = fj[:k]
                        fa, fb, fj = fa2, fb2, fj2
                    fa[k] = f
                    fb[k] = g
                    fj[k] = J
                    k += 1
    return fa[:k], fb[:k], fj[:k]


@numba.njit(**_JIT)
def mark_cells(centers_p, vis, level, R, t, intr, ortho, size, cell, occ):
    """Add each patch to ``occ`` (n, ncy, ncx) in the cells of the images where its
    ``vis`` is at least ``level``."""
    n = R.shape[0]
    for p in range(centers_p.shape[0]):
        for j in range(n):
            if vis[p, j] < level:
                continue
            cx, cy, _ = _patch_cell(R, t, intr, ortho, j, centers_p, p, cell, occ.shape[1],
                                    occ.shape[2])
            if cx >= 0:
                occ[j, cy, cx] += 1


@numba.njit(**_JIT)
def cell_lists(centers_p, vis, alive, R, t, intr, ortho, size, cell, ncy, ncx):
    """Patches registered in image cells (in every image of V*(p)), as compressed lists.

    Returns
    -------
    start : (n * ncy * ncx + 1,) int64
        Patches of cell (j, cy, cx) are ``pid[start[q]:start[q + 1]]`` with
        q = (j * ncy + cy) * ncx + cx.
    pid : (E,) int64
    depth : (E,) float64
        Camera-z depth of the patch in that image (metres).
    """
    n = R.shape[0]
    P = centers_p.shape[0]
    ncell = n * ncy * ncx
    key = np.full((P, n), -1, np.int64)
    zz = np.zeros((P, n))
    count = np.zeros(ncell + 1, np.int64)
    for p in range(P):
        if alive[p] == 0:
            continue
        for j in range(n):
            if vis[p, j] < 2:
                continue
            cx, cy, z = _patch_cell(R, t, intr, ortho, j, centers_p, p, cell, ncy, ncx)
            if cx >= 0:
                q = (j * ncy + cy) * ncx + cx
                key[p, j] = q
                zz[p, j] = z
                count[q + 1] += 1
    for q in range(ncell):
        count[q + 1] += count[q]
    fill = count[:-1].copy()
    pid = np.empty(count[ncell], np.int64)
    depth = np.empty(count[ncell])
    for p in range(P):
        for j in range(n):
            q = key[p, j]
            if q >= 0:
                pid[fill[q]] = p
                depth[fill[q]] = zz[p, j]
                fill[q] += 1
    return count, pid, depth


@numba.njit(inline="always", **_JIT)
def _neighbours(centers_p, normals_p, foot, p, q, rho_px):
    """The paper's neighbour test between patches p and q (see :func:`_near_planes`)."""
    return _near_planes(centers_p[p, 0], centers_p[p, 1], centers_p[p, 2], normals_p[p, 0],
                        normals_p[p, 1], normals_p[p, 2], foot[p], centers_p, normals_p, foot, q,
                        rho_px)


@numba.njit(parallel=True, **_JIT)
def expansion_targets(pair_patch, pair_image, centers_p, normals_p, occ, tries, max_tries,
                      cell, use_mask, R, t, intr, ortho, size, centers, masks, out_key, out_c0):
    """The cells C(p) of one expansion wave (the paper's section 3.3). For every pair q of a
    patch p = ``pair_patch[q]`` and an image r = ``pair_image[q]`` of V*(p), each of the 4
    cells around p's cell in r is a target when it is empty (``occ`` (n, ncy, ncx) counts the
    patches registered there through V(p), the paper's Q^t and Q^f: a neighbour of p means
    the surface is already there, any other patch a depth discontinuity), inside the
    silhouette and tried fewer than ``max_tries`` times (``tries`` (n, ncy, ncx)). Slot
    ``4 q + k`` receives the flat cell index (``out_key``, -1 for no target) of direction k
    and where the ray through the cell centre meets p's tangent plane (``out_c0``)."""
    F = pair_patch.shape[0]
    ncy = occ.shape[1]
    ncx = occ.shape[2]
    for q in prange(F):
        p = pair_patch[q]
        r = pair_image[q]
        for k in range(4):
            out_key[4 * q + k] = -1
        u, v, z = _project(R, t, intr, ortho, r, centers_p[p, 0], centers_p[p, 1],
                           centers_p[p, 2])
        if z <= 1e-9:
            continue
        cx = int(math.floor((u + 0.5) / cell))
        cy = int(math.floor((v + 0.5) / cell))
        N0 = normals_p[p, 0]
        N1 = normals_p[p, 1]
        N2 = normals_p[p, 2]
        O = centers[r]
        num = (N0 * (centers_p[p, 0] - O[0]) + N1 * (centers_p[p, 1] - O[1])
               + N2 * (centers_p[p, 2] - O[2]))
        for k in range(4):
            nx = cx + (1 if k == 0 else (-1 if k == 1 else 0))
            ny = cy + (1 if k == 2 else (-1 if k == 3 else 0))
            if nx < 0 or ny < 0 or nx >= ncx or ny >= ncy:
                continue
            if occ[r, ny, nx] > 0 or tries[r, ny, nx] >= max_tries:
                continue
            uc = (nx + 0.5) * cell - 0.5
            vc = (ny + 0.5) * cell - 0.5
            if uc > size[r, 0] - 1 or vc > size[r, 1] - 1:
                continue
            if use_mask and masks[r, int(vc + 0.5), int(uc + 0.5)] == 0:
                continue
            d0, d1, d2 = _ray(R, intr, r, uc, vc)
            den = N0 * d0 + N1 * d1 + N2 * d2
            if den > -1e-9:
                continue
            s = num / den
            if s <= 0.0:
                continue
            slot = 4 * q + k
            out_key[slot] = (r * ncy + ny) * ncx + nx
            out_c0[slot, 0] = O[0] + s * d0
            out_c0[slot, 1] = O[1] + s * d1
            out_c0[slot, 2] = O[2] + s * d2


@numba.njit(parallel=True, **_JIT)
def expand_attempts(att_key, att_c0, att_n0, cell, ncy, ncx, rho_px, half, thr0, thr, gamma,
                    cos_max, max_shift, iters, min_std, use_mask, R, t, intr, ortho, size,
                    centers, images, masks, cl_start, cl_pid, cl_depth, centers_p, normals_p,
                    foot_p, out_c, out_n, out_vis, out_col, out_score):
    """The new patches of one wave: attempt a gets reference image ``att_key[a] // (ncy
    ncx)``, its centre on the ray through the centre of that cell, starting at ``att_c0[a]``
    with the parent's normal ``att_n0[a]``, refined and verified by :func:`make_patch` (with
    the depth-map test against the patches of ``cl_*``); ``out_score[a]`` is its mean NCC or
    :data:`FAILED`."""
    A = att_key.shape[0]
    for a in prange(A):
        key = att_key[a]
        r = key // (ncy * ncx)
        rem = key - r * ncy * ncx
        ny = rem // ncx
        nx = rem - ny * ncx
        out_score[a] = make_patch(att_c0[a], att_n0[a], r, (nx + 0.5) * cell - 0.5,
                                  (ny + 0.5) * cell - 0.5, half, thr0, thr, gamma, cos_max,
                                  max_shift, iters, min_std, use_mask, R, t, intr, ortho, size,
                                  centers, images, masks, cl_start, cl_pid, cl_depth, centers_p,
                                  normals_p, foot_p, cell, ncy, ncx, rho_px, out_c[a], out_n[a],
                                  out_vis[a], out_col[a])


@numba.njit(parallel=True, **_JIT)
def filter_patches(centers_p, normals_p, score, vis, foot, alive, start, pid, depth, cell, ncy,
                   ncx, rho_px, gamma, min_fraction, R, t, intr, ortho, size, keep1, keep2,
                   keep3):
    """The three filters of the paper's section 3.4, each patch judged on the same cell lists.

    keep1 (visibility consistency): the patch's support |V*(p)| score(p) must be at least the
    summed score of the patches that share its cells in V*(p) without being its neighbours
    (an outlier in front of or behind the surface loses against the surface's patches).
    keep2 (depth-map visibility): at least ``gamma`` images of V*(p) must see the patch
    unoccluded: no non-neighbour patch of that image's cell lies in front of it.
    keep3 (weak regularisation): of the patches in its own and the 8 surrounding cells of
    the images of V*(p), at least ``min_fraction`` must be its neighbours.
    """
    P = centers_p.shape[0]
    n = R.shape[0]
    for p in prange(P):
        keep1[p] = 0
        keep2[p] = 0
        keep3[p] = 0
        if alive[p] == 0:
            continue
        nv = 0
        rival = 0.0
        seen = 0
        tot = 0
        nb = 0
        for j in range(n):
            if vis[p, j] < 2:
                continue
            cx, cy, z = _patch_cell(R, t, intr, ortho, j, centers_p, p, cell, ncy, ncx)
            if cx < 0:
                continue
            nv += 1
            qc = (j * ncy + cy) * ncx + cx
            occluded = False
            for e in range(start[qc], start[qc + 1]):
                p2 = pid[e]
                if p2 == p or _neighbours(centers_p, normals_p, foot, p, p2, rho_px):
                    continue
                rival += score[p2]
                if depth[e] < z:
                    occluded = True
            if not occluded:
                seen += 1
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    x2 = cx + dx
                    y2 = cy + dy
                    if x2 < 0 or y2 < 0 or x2 >= ncx or y2 >= ncy:
                        continue
                    q2 = (j * ncy + y2) * ncx + x2
                    for e in range(start[q2], start[q2 + 1]):
                        p2 = pid[e]
                        if p2 == p:
                            continue
                        tot += 1
                        if _neighbours(centers_p, normals_p, foot, p, p2, rho_px):
                            nb += 1
        keep1[p] = 1 if nv * score[p] >= rival else 0
        keep2[p] = 1 if seen >= gamma else 0
        keep3[p] = 1 if (tot > 0 and nb >= min_fraction * tot) else 0


@numba.njit(**_JIT)
def claim_cells(order, cand_key, cand_c, cand_vis, R, t, intr, ortho, cell, occ, keep):
    """Keep the new patches of one wave, best first (``order``), whose target cell
    ``cand_key`` is still empty in ``occ`` (n, ncy, ncx), and register each kept one in the
    cells of every image of its V(p) (``cand_vis`` >= 1) before the next is judged: the
    attempts of a wave run in parallel without seeing each other. Every kept patch so takes a
    cell that held no patch, so an expansion adds at most as many patches as there are cells."""
    n = R.shape[0]
    ncy = occ.shape[1]
    ncx = occ.shape[2]
    flat = occ.reshape(-1)
    one = np.zeros((1, 3))
    for o in range(order.shape[0]):
        c = order[o]
        keep[c] = 0
        if flat[cand_key[c]] > 0:
            continue
        keep[c] = 1
        one[0, 0] = cand_c[c, 0]
        one[0, 1] = cand_c[c, 1]
        one[0, 2] = cand_c[c, 2]
        for j in range(n):
            if cand_vis[c, j] < 1:
                continue
            cx, cy, _ = _patch_cell(R, t, intr, ortho, j, one, 0, cell, ncy, ncx)
            if cx >= 0:
                occ[j, cy, cx] += 1
