"""Helmholtz stereopsis (Zickler, Belhumeur and Kriegman, IJCV 2002).

A reciprocal pair is two images: camera ``a`` lit by a point light at camera ``b``'s centre,
and camera ``b`` lit by a point light at camera ``a``'s centre. Helmholtz reciprocity
(``f(l, v) = f(v, l)``) makes the BRDF cancel: for the surface point ``X`` with normal ``n``,

    w . n = 0,   w = e_a v_a / |o_a - X|^2 - e_b v_b / |o_b - X|^2,

with ``e_a`` camera ``a``'s pixel at ``X``'s projection (lit from ``o_b``), ``o_a`` its centre
and ``v_a`` the unit vector from ``X`` toward ``o_a``. For ``P >= 3`` pairs the rows ``w_p``
stack into ``W`` (P x 3), which has rank 2 at the true depth, with the normal its null vector.

For each pixel of the reference camera and each candidate depth along its ray, ``W`` is
built from bilinear samples of all pairs that see the point (inside both images, both
samples positive); the cost is ``sigma_3 / sigma_2`` of ``W`` (from the eigenvalues of
``W^T W``, analytic 3 x 3), the depth its minimum (refined by a parabola through the
neighbouring samples), the normal the eigenvector of ``W^T W``'s smallest eigenvalue,
turned toward the reference camera. Nothing about the BRDF is assumed beyond reciprocity.
"""

import numba
import numpy as np

from ..errors import CaptureError, InputError
from ..memory import check_allocation


@numba.njit(cache=True, nogil=True)
def _bilinear(img, u, v):
    h, w = img.shape
    if not (u >= 0.0 and v >= 0.0 and u <= w - 1.0 and v <= h - 1.0):
        return -1.0
    j0 = int(u)
    i0 = int(v)
    j1 = min(j0 + 1, w - 1)
    i1 = min(i0 + 1, h - 1)
    a = v - i0
    b = u - j0
    return ((1 - a) * ((1 - b) * img[i0, j0] + b * img[i0, j1]) +
            a * ((1 - b) * img[i1, j0] + b * img[i1, j1]))


@numba.njit(cache=True, nogil=True)
def _project(K, R, t, x, y, z):
    xc = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
    yc = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
    zc = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
    if zc <= 1e-9:
        return -1.0, -1.0
    u = K[0, 0] * xc / zc + K[0, 1] * yc / zc + K[0, 2]
    v = K[1, 1] * yc / zc + K[1, 2]
    return u, v


@numba.njit(cache=True, nogil=True)
def _eig3_sym(a00, a01, a02, a11, a12, a22):
    """Eigenvalues (ascending) of a symmetric 3x3 matrix (trigonometric method)."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 <= 1e-30 * (q * q + 1e-300):
        e = np.array([a00, a11, a22])
        e.sort()
        return e[0], e[1], e[2]
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2 * p1
    p = np.sqrt(p2 / 6.0)
    b00 = (a00 - q) / p
    b11 = (a11 - q) / p
    b22 = (a22 - q) / p
    b01 = a01 / p
    b02 = a02 / p
    b12 = a12 / p
    r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) +
               b02 * (b01 * b12 - b11 * b02))
    if r <= -1.0:
        phi = np.pi / 3.0
    elif r >= 1.0:
        phi = 0.0
    else:
        phi = np.arccos(r) / 3.0
    e_max = q + 2 * p * np.cos(phi)
    e_min = q + 2 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    e_mid = 3 * q - e_max - e_min
    return e_min, e_mid, e_max


@numba.njit(cache=True, nogil=True)
def _wtw(ox, oy, oz, dx, dy, dz, d, Ks, Rs, ts, C, imgs, pa, pb, ia, ib, M):
    """Accumulate W^T W (into M[6]) at depth d of one ray; returns the number of pairs used."""
    x = ox + d * dx
    y = oy + d * dy
    z = oz + d * dz
    for q in range(6):
        M[q] = 0.0
    used = 0
    for p in range(pa.shape[0]):
        a = pa[p]
        b = pb[p]
        ua, va = _project(Ks[a], Rs[a], ts[a], x, y, z)
        ub, vb = _project(Ks[b], Rs[b], ts[b], x, y, z)
        ea = _bilinear(imgs[ia[p]], ua, va)
        eb = _bilinear(imgs[ib[p]], ub, vb)
        if ea <= 0.0 or eb <= 0.0:
            continue
        ax = C[a, 0] - x
        ay = C[a, 1] - y
        az = C[a, 2] - z
        ra2 = ax * ax + ay * ay + az * az
        fa = ea / (ra2 * np.sqrt(ra2))
        bx = C[b, 0] - x
        by = C[b, 1] - y
        bz = C[b, 2] - z
        rb2 = bx * bx + by * by + bz * bz
        fb = eb / (rb2 * np.sqrt(rb2))
        w0 = fa * ax - fb * bx
        w1 = fa * ay - fb * by
        w2 = fa * az - fb * bz
        M[0] += w0 * w0
        M[1] += w0 * w1
        M[2] += w0 * w2
        M[3] += w1 * w1
        M[4] += w1 * w2
        M[5] += w2 * w2
        used += 1
    return used


@numba.njit(cache=True, nogil=True, parallel=True)
def _cost_volume(O, Dr, depths, Ks, Rs, ts, C, imgs, pa, pb, ia, ib, min_pairs, cost):
    m = O.shape[0]
    nd = depths.shape[0]
    for j in numba.prange(m):
        M = np.empty(6)
        for k in range(nd):
            used = _wtw(O[j, 0], O[j, 1], O[j, 2], Dr[j, 0], Dr[j, 1], Dr[j, 2], depths[k],
                        Ks, Rs, ts, C, imgs, pa, pb, ia, ib, M)
            if used < min_pairs:
                cost[j, k] = np.inf
                continue
            e0, e1, e2 = _eig3_sym(M[0], M[1], M[2], M[3], M[4], M[5])
            if e1 <= 0.0:
                cost[j, k] = np.inf
            else:
                cost[j, k] = np.sqrt(max(e0, 0.0) / e1)


@numba.njit(cache=True, nogil=True, parallel=True)
def _wtw_at(O, Dr, dep, Ks, Rs, ts, C, imgs, pa, pb, ia, ib, out):
    for j in numba.prange(O.shape[0]):
        M = np.empty(6)
        if not np.isfinite(dep[j]):
            for q in range(6):
                out[j, q] = np.nan
            continue
        _wtw(O[j, 0], O[j, 1], O[j, 2], Dr[j, 0], Dr[j, 1], Dr[j, 2], dep[j],
             Ks, Rs, ts, C, imgs, pa, pb, ia, ib, M)
        for q in range(6):
            out[j, q] = M[q]


def _box_mean(cost, mask, radius):
    """Mean of finite costs over a (2r+1)^2 window of mask pixels, per depth plane."""
    from scipy.ndimage import uniform_filter
    h, w = mask.shape
    vol = np.zeros((h, w, cost.shape[1]))
    fin = np.isfinite(cost)
    vol[mask] = np.where(fin, cost, 0.0)
    cnt = np.zeros_like(vol)
    cnt[mask] = fin
    size = (2 * radius + 1, 2 * radius + 1, 1)
    s = uniform_filter(vol, size, mode="constant")
    c = uniform_filter(cnt, size, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(c > 1e-6, s / c, np.inf)[mask]
    return np.where(fin, out, np.inf)


def helmholtz_stereo(cameras, images, pairs, mask, depth_range, n_depths=128, ref=0,
                     window=0, min_pairs=3, progress=None):
    """Depth and normals of the reference camera from reciprocal pairs.

    Parameters
    ----------
    cameras : list of Camera
        Perspective cameras (the point lights sit at their centres).
    images : dict
        ``(a, b) -> (H_a, W_a) float``: camera ``a``'s image lit by the light at camera
        ``b``'s centre (linear radiance, gray).
    pairs : list of (int, int)
        Camera index pairs ``(a, b)`` whose both images exist.
    mask : (H, W) bool
        Reference-camera pixels to reconstruct.
    depth_range : (float, float)
        Nearest and farthest camera-z depth searched (metres).
    n_depths : int
        Depth samples (uniform in depth).
    ref : int
        Index of the reference camera.
    window : int
        Radius (pixels) of the box over which the cost is averaged (0: per pixel).
    min_pairs : int
        Pairs that must see a point for its cost to count (>= 3).
    Returns
    -------
    depth : (H, W) float32
        Camera-z depth (metres), NaN where no depth was found.
    normals : (H, W, 3) float32
        World unit normals, zero where no depth.
    cost : (H, W) float32
        ``sigma_3 / sigma_2`` at the chosen depth (0 = exactly rank 2).
    """
    if len(pairs) < 3:
        raise InputError(f"Helmholtz stereo needs at least 3 reciprocal pairs, got {len(pairs)}")
    if min_pairs < 3:
        raise InputError("min_pairs must be at least 3 (W must be able to have rank 2)")
    for c in cameras:
        if c.model != "perspective":
            raise InputError(f"camera {c.name!r} is orthographic; Helmholtz pairs need "
                             "perspective cameras with point lights at their centres")
    refcam = cameras[ref]
    mask = np.asarray(mask, bool)
    if mask.shape != (refcam.height, refcam.width):
        raise InputError(f"mask of shape {mask.shape} does not match the reference camera")
    if not mask.any():
        raise InputError("the mask is empty: nothing to reconstruct")
    near, far = float(depth_range[0]), float(depth_range[1])
    if not (0 < near < far) or not np.isfinite(far):
        raise InputError(f"depth range ({near}, {far}) must satisfy 0 < near < far")
    shapes = {np.shape(im) for im in images.values()}
    if len(shapes) != 1:
        raise InputError(f"the Helmholtz images have different sizes {sorted(shapes)}; "
                         "render every camera at one resolution")
    keys = []
    for a, b in pairs:
        for key in ((a, b), (b, a)):
            if key not in images:
                raise InputError(f"pair ({a}, {b}) lacks the image of camera {key[0]} lit "
                                 f"from camera {key[1]}")
            if key not in keys:
                keys.append(key)
    stack = np.stack([np.asarray(images[k], np.float64) for k in keys])
    if stack.ndim == 4:
        stack = stack.mean(axis=3)
    if not np.all(np.isfinite(stack)):
        raise InputError("the Helmholtz images contain NaN or inf")
    kidx = {k: i for i, k in enumerate(keys)}
    pa = np.array([a for a, b in pairs], np.int64)
    pb = np.array([b for a, b in pairs], np.int64)
    ia = np.array([kidx[(a, b)] for a, b in pairs], np.int64)
    ib = np.array([kidx[(b, a)] for a, b in pairs], np.int64)
    Ks = np.stack([c.K for c in cameras])
    Rs = np.stack([c.R for c in cameras])
    ts = np.stack([c.t for c in cameras])
    C = np.stack([c.center for c in cameras])
    pix = np.flatnonzero(mask.ravel())
    vv, uu = np.divmod(pix, refcam.width)
    O, Dr = refcam.pixel_rays(np.stack([uu, vv], axis=1).astype(np.float64))
    # the (pixels, depths) float64 costs; a box window adds 4 (H, W, depths) float64 volumes
    check_allocation("Helmholtz cost volume",
                     (len(pix) if window <= 0 else 5 * mask.size, int(n_depths)), 8,
                     "lower n_depths or the image resolution" +
                     (", or set window=0" if window > 0 else ""))
    depths = np.linspace(near, far, int(n_depths))
    cost = np.empty((len(pix), len(depths)))
    _cost_volume(O, Dr, depths, Ks, Rs, ts, C, stack, pa, pb, ia, ib, int(min_pairs), cost)
    if progress is not None:
        progress(0.8, "Helmholtz: cost volume done")
    agg = _box_mean(cost, mask, window) if window > 0 else cost
    best = np.argmin(agg, axis=1)
    cb = agg[np.arange(len(pix)), best]
    ok = np.isfinite(cb)
    # parabola through the neighbouring samples
    step = depths[1] - depths[0] if len(depths) > 1 else 0.0
    off = np.zeros(len(pix))
    inner = ok & (best > 0) & (best < len(depths) - 1)
    i = np.flatnonzero(inner)
    c0 = agg[i, best[i] - 1]
    c1 = agg[i, best[i]]
    c2 = agg[i, best[i] + 1]
    den = c0 - 2 * c1 + c2
    good = np.isfinite(den) & (den > 0)
    off[i[good]] = np.clip(0.5 * (c0[good] - c2[good]) / den[good], -0.5, 0.5)
    dep = np.where(ok, depths[best] + off * step, np.nan)
    Mv = np.empty((len(pix), 6))
    _wtw_at(O, Dr, dep, Ks, Rs, ts, C, stack, pa, pb, ia, ib, Mv)
    A = np.zeros((len(pix), 3, 3))
    iu = [(0, 0, 0), (0, 1, 1), (0, 2, 2), (1, 1, 3), (1, 2, 4), (2, 2, 5)]
    for r, c, q in iu:
        A[:, r, c] = Mv[:, q]
        A[:, c, r] = Mv[:, q]
    fin = ok & np.all(np.isfinite(Mv), axis=1)
    nrm = np.zeros((len(pix), 3))
    if fin.any():
        _, vec = np.linalg.eigh(A[fin])
        nv = vec[:, :, 0]
        # face the reference camera: n . (o - X) > 0
        X = O[fin] + Dr[fin] * dep[fin, None]
        toward = refcam.center - X
        sgn = np.sign(np.sum(nv * toward, axis=1))
        sgn[sgn == 0] = 1
        nrm[fin] = nv * sgn[:, None]
    h, w = mask.shape
    depth = np.full(h * w, np.nan, np.float32)
    depth[pix] = np.where(fin, dep, np.nan)
    normals = np.zeros((h * w, 3), np.float32)
    normals[pix] = nrm
    costm = np.full(h * w, np.nan, np.float32)
    costm[pix] = np.where(fin, cb, np.nan)
    return depth.reshape(h, w), normals.reshape(h, w, 3), costm.reshape(h, w)


def pair_layout(n_cameras):
    """The reciprocal pairs of a Helmholtz rig of ``n_cameras`` (the ``helmholtz`` rig and
    :func:`tests.scenes.photometric.helmholtz_scene`): cameras ``(2p, 2p + 1)``, and every
    camera with the reference (index 0), so that at least 3 pairs pass through it.

    Returns
    -------
    list of (int, int)
        Camera index pairs ``(a, b)`` with ``a < b``, sorted.
    """
    pairs = {(2 * p, 2 * p + 1) for p in range(n_cameras // 2)}
    return sorted(pairs | {(0, i) for i in range(1, n_cameras)})


def reciprocal_pairs(capture, tolerance=1e-4):
    """Reciprocal pairs of a Helmholtz capture.

    A light belongs to the camera whose centre it sits at (within ``tolerance`` times the
    largest camera distance from their mean), or to the camera named by its ``"camera"`` key.

    Returns
    -------
    images : dict
        ``(a, b) -> frame index`` of camera ``a`` lit by the light at camera ``b``.
    pairs : list of (int, int)
        Camera index pairs (a < b) with both images.
    """
    cams = capture.cameras
    centers = np.stack([c.center for c in cams])
    scale = max(float(np.max(np.linalg.norm(centers - centers.mean(0), axis=1))), 1e-9)
    names = [c.name for c in cams]
    light_cam = {}
    for li, L in enumerate(capture.lights):
        if not isinstance(L, dict):
            raise CaptureError(f"capture.lights[{li}] must be an object")
        if L.get("camera") in names:
            light_cam[li] = names.index(L["camera"])
            continue
        if L.get("type", "point") != "point" or "position" not in L:
            continue
        pos = np.asarray(L["position"], np.float64)
        d = np.linalg.norm(centers - pos, axis=1)
        if d.min() <= tolerance * scale:
            light_cam[li] = int(np.argmin(d))
    lname = {L.get("name"): i for i, L in enumerate(capture.lights) if isinstance(L, dict)}
    frames = {}
    for fi, fr in enumerate(capture.frames):
        key = fr.get("light")
        if isinstance(key, str):
            key = lname.get(key)
        if key not in light_cam:
            continue
        frames[(names.index(fr["camera"]), light_cam[key])] = fi
    pairs = sorted({(min(a, b), max(a, b)) for (a, b) in frames
                    if a != b and (b, a) in frames})
    if len(pairs) < 3:
        raise CaptureError(f"the capture has {len(pairs)} reciprocal pair(s) (frames of camera a "
                           "lit by a point light at camera b's centre, and the reverse); "
                           "Helmholtz stereo needs at least 3")
    return frames, pairs
