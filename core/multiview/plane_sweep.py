"""Plane-sweep stereo (Collins 1996) for N calibrated cameras, with depth-map fusion.

For a reference camera, planes fronto-parallel to it are swept through the object's depth range
at equal steps of inverse depth. Plane ``z`` maps reference pixels to neighbour k by the
homography ``H_k(z) = K_k (R_rel + t_rel e3^T / z) K_ref^-1`` (``x_k = R_rel x_ref + t_rel``);
each neighbour image is warped onto the reference by it (bilinear, numba) and compared with the
reference over a window (``ssd``, or ``ncc`` = 1 - zero-mean normalised cross-correlation, all
channels as one vector), the window sums by running box sums
(:func:`..stereo.cost.box_filter_volume`). The per-view costs of a pixel are aggregated
occlusion-robustly: the mean of the best half of the views that see the pixel (Kang, Szeliski
and Chai 2001). Winner-take-all with parabola refinement (:func:`..stereo.postprocess.
winner_take_all`), or alpha-expansion on the cost volume (:func:`..stereo.graphcut.
alpha_expansion`, ``regularize``), gives the depth map of the reference view.

With several reference views (``references=all`` or a count) the depth maps are fused
(:func:`.fusion.fuse_depth_maps`) into one oriented point cloud.
"""

import math

import numba
import numpy as np
from numba import njit, prange

from ..errors import InputError
from ..memory import check_allocation
from ..progress import check_cancelled, report, subrange
from ..registry import Method, Param, register
from ..results import DepthMap
from ..stereo.cost import box_filter_volume, check_window
from ..stereo.postprocess import subpixel_refine, winner_take_all
from .fusion import fuse_depth_maps
from .multibaseline import inverse_depth_range

COSTS = ("ncc", "ssd")

#: Variance floor per channel sample of the NCC windows ((1/255)^2, as in stereo/cost.py).
_NCC_NOISE = (1.0 / 255) ** 2


@njit(cache=True, nogil=True, inline="always")
def _bilinear(views, k, c, h, w, u, v):
    """Bilinear sample of channel c of view k at (u, v), 0 <= u <= w - 1, 0 <= v <= h - 1."""
    x0 = int(u)
    y0 = int(v)
    a = u - x0
    b = v - y0
    x1 = min(x0 + 1, w - 1)
    y1 = min(y0 + 1, h - 1)
    return ((1 - a) * (1 - b) * views[k, c, y0, x0] + a * (1 - b) * views[k, c, y0, x1]
            + (1 - a) * b * views[k, c, y1, x0] + a * b * views[k, c, y1, x1])


@njit(cache=True, nogil=True, inline="always")
def _row_terms(ref, views, sizes, h, k, ncc, T, y, W, out):
    """Channel-summed terms of view k warped by homography ``h`` along reference row y into
    ``out[x, k T:(k + 1) T]``: ncc (w, w^2, r w, valid), ssd ((r - w)^2, valid); zeros where
    the warped point leaves view k's image or lies behind it."""
    C = ref.shape[0]
    wk, hk = sizes[k, 0], sizes[k, 1]
    o = k * T
    for x in range(W):
        for q in range(T):
            out[x, o + q] = 0.0
        den = h[2, 0] * x + h[2, 1] * y + h[2, 2]
        if den <= 1e-12:
            continue
        u = (h[0, 0] * x + h[0, 1] * y + h[0, 2]) / den
        v = (h[1, 0] * x + h[1, 1] * y + h[1, 2]) / den
        if not (u >= 0.0 and v >= 0.0 and u <= wk - 1 and v <= hk - 1):
            continue
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        for c in range(C):
            wv = _bilinear(views, k, c, hk, wk, u, v)
            r = ref[c, y, x]
            if ncc:
                s1 += wv
                s2 += wv * wv
                s3 += r * wv
            else:
                s1 += (r - wv) * (r - wv)
        out[x, o] = s1
        if ncc:
            out[x, o + 1] = s2
            out[x, o + 2] = s3
        out[x, o + T - 1] = 1.0


@njit(cache=True, nogil=True, inline="always")
def _clampi(i, n):
    return 0 if i < 0 else (n - 1 if i >= n else i)


@njit(cache=True, nogil=True)
def _sweep_strip(ref, views, sizes, Hs, ncc, r, ref_mean, ref_sq, fraction, min_views, bad,
                 vol, j0, ys, ye):
    """Costs of planes j0 .. j0 + B - 1 for reference rows ys .. ye - 1.

    Per plane: the view terms of the rows ys - r .. ye + r - 1 (edge rows repeated), their
    running box sums along x, then running sums down the columns; each output pixel's per-view
    window costs are aggregated by the mean of the best ``fraction`` of the views whose window
    lies inside their image (``bad`` when fewer than ``min_views`` do).
    """
    C, H, W = ref.shape
    V, B = Hs.shape[0], Hs.shape[1]
    T = 4 if ncc else 2
    TV = T * V
    n_rows = ye - ys + 2 * r
    row = np.empty((W, TV), np.float32)
    hsum = np.empty((n_rows, W, TV), np.float32)
    col = np.empty((W, TV), np.float64)
    acc = np.empty(TV, np.float64)
    costs = np.empty(V, np.float32)
    inv_n = 1.0 / ((2 * r + 1) * (2 * r + 1))
    fC = float(C)
    for b in range(B):
        # horizontal running sums of each (clamped) row of the strip and its halo
        for i in range(n_rows):
            y = _clampi(ys - r + i, H)
            for k in range(V):
                _row_terms(ref, views, sizes, Hs[k, b], k, ncc, T, y, W, row)
            # running sums along x, all terms at once (edge pixels repeated)
            for q in range(TV):
                acc[q] = 0.0
            for jx in range(-1 - r, r):
                jj = _clampi(jx, W)
                for q in range(TV):
                    acc[q] += row[jj, q]
            for x in range(W):
                xa = _clampi(x + r, W)
                xb = _clampi(x - r - 1, W)
                for q in range(TV):
                    acc[q] += row[xa, q] - row[xb, q]
                    hsum[i, x, q] = acc[q]
        for x in range(W):
            for q in range(TV):
                a = 0.0
                for i in range(2 * r):
                    a += hsum[i, x, q]
                col[x, q] = a
        for y in range(ys, ye):
            i_in = y - ys + 2 * r  # the row entering the window (y + r)
            i_out = y - ys  # its top row (y - r), leaving after y
            for x in range(W):
                for q in range(TV):
                    col[x, q] += hsum[i_in, x, q]
                n = 0
                for k in range(V):
                    o = k * T
                    if col[x, o + T - 1] * inv_n < 0.999:
                        continue
                    if ncc:
                        mr = ref_mean[y, x]
                        vr = max(ref_sq[y, x] - mr * mr / fC, 0.0) + fC * _NCC_NOISE
                        mw = col[x, o] * inv_n
                        vw = max(col[x, o + 1] * inv_n - mw * mw / fC, 0.0) + fC * _NCC_NOISE
                        rho = (col[x, o + 2] * inv_n - mr * mw / fC) / math.sqrt(vr * vw)
                        cst = 1.0 - min(1.0, max(-1.0, rho))
                    else:
                        cst = col[x, o] * inv_n
                    # insertion sort: V is small
                    p = n
                    while p > 0 and costs[p - 1] > cst:
                        costs[p] = costs[p - 1]
                        p -= 1
                    costs[p] = cst
                    n += 1
                if n < min_views:
                    vol[y, x, j0 + b] = bad
                else:
                    m = max(1, int(math.ceil(fraction * n)))
                    sc = 0.0
                    for p in range(m):
                        sc += costs[p]
                    vol[y, x, j0 + b] = sc / m
                for q in range(TV):
                    col[x, q] -= hsum[i_out, x, q]


@njit(cache=True, nogil=True, parallel=True)
def _sweep_block(ref, views, sizes, Hs, ncc, r, ref_mean, ref_sq, fraction, min_views, bad,
                 vol, j0, nstrips):
    H = ref.shape[1]
    h = (H + nstrips - 1) // nstrips
    for s in prange(nstrips):
        ys = s * h
        ye = min(ys + h, H)
        if ys < ye:
            _sweep_strip(ref, views, sizes, Hs, ncc, r, ref_mean, ref_sq, fraction, min_views,
                         bad, vol, j0, ys, ye)


def plane_homographies(reference, cameras, depths):
    """(V, D, 3, 3) homographies mapping reference pixels onto each camera's pixels through
    the fronto-parallel planes ``z = depths[j]`` of the reference camera (metres)."""
    Kinv = np.linalg.inv(reference.K)
    e3 = np.array([0.0, 0.0, 1.0])
    out = np.empty((len(cameras), len(depths), 3, 3))
    for k, cam in enumerate(cameras):
        R_rel = cam.R @ reference.R.T
        t_rel = cam.t - R_rel @ reference.t
        for j, z in enumerate(depths):
            out[k, j] = cam.K @ (R_rel + np.outer(t_rel, e3) / z) @ Kinv
    return out


def select_neighbors(reference, cameras, count, max_angle_deg=60.0):
    """Up to ``count`` cameras whose viewing directions are closest to the reference's (and,
    at equal angle, nearest), within ``max_angle_deg``; never the reference itself."""
    cand = []
    for cam in cameras:
        if cam.name == reference.name:
            continue
        ang = math.degrees(math.acos(max(-1.0, min(1.0, float(cam.forward @ reference.forward)))))
        dist = float(np.linalg.norm(cam.center - reference.center))
        if ang <= max_angle_deg and dist > 1e-9:
            cand.append((round(ang, 3), dist, cam))
    cand.sort(key=lambda a: (a[0], a[1]))
    return [c for _, _, c in cand[:int(count)]]


def auto_planes(reference, neighbors, z0, z1, step_px=1.0, max_planes=512):
    """Planes so that one step of inverse depth moves the image-centre point of the farthest
    moving neighbour by about ``step_px`` pixels."""
    c = np.array([[(reference.width - 1) / 2.0, (reference.height - 1) / 2.0]])
    o, d = reference.pixel_rays(c)
    span = 0.0
    for cam in neighbors:
        a, _ = cam.project(o + d / z0)
        b, _ = cam.project(o + d / z1)
        if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
            span = max(span, float(np.linalg.norm(a - b)))
    return int(min(max_planes, max(8, math.ceil(span / step_px) + 1)))


def _planar(img):
    a = np.asarray(img, np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    return np.ascontiguousarray(np.moveaxis(a, 2, 0))


def sweep(reference, ref_image, neighbors, images, inverse_depths, cost="ncc", window=7,
          best_fraction=0.5, min_views=1, progress=None, cancelled=None):
    """The plane-sweep cost volume of one reference view.

    Parameters
    ----------
    reference : Camera
    ref_image : (H, W) or (H, W, C) float32
    neighbors : list of Camera
    images : list of (Hk, Wk) or (Hk, Wk, C) float32
        The neighbours' images (same channels as the reference).
    inverse_depths : (D,) float
        Planes ``z = 1 / inverse_depths[j]`` of the reference camera (1/m).
    cost : {"ncc", "ssd"}
    window : int
        Odd window (pixels).
    best_fraction : float
        Share of the views (the best ones) averaged per pixel (0.5: occlusion-robust).
    min_views : int
        Views that must see a pixel's window; otherwise its cost is the worst.

    Returns
    -------
    volume : (H, W, D) float32
        Cost of each plane (lower is better): NCC 1 - rho in [0, 2]; SSD channel-summed mean
        squared difference. Pixels seen by too few views get the worst cost (2 or C).
    worst : float
        That worst cost.
    """
    if cost not in COSTS:
        raise InputError(f"plane_sweep: cost {cost!r} is not one of {', '.join(COSTS)}")
    window = check_window(window)
    if not neighbors:
        raise InputError(f"plane_sweep: reference {reference.name!r} has no neighbour view; "
                         "give more cameras or raise max_angle_deg")
    ref = _planar(ref_image)
    C, H, W = ref.shape
    Hv = max(c.height for c in neighbors)
    Wv = max(c.width for c in neighbors)
    stack = np.zeros((len(neighbors), C, Hv, Wv), np.float32)
    for k, (cam, img) in enumerate(zip(neighbors, images)):
        p = _planar(img)
        if p.shape != (C, cam.height, cam.width):
            raise InputError(f"plane_sweep: the image of {cam.name!r} has shape {p.shape} "
                             f"(C, H, W), expected {(C, cam.height, cam.width)}")
        stack[k, :, :cam.height, :cam.width] = p
    sizes = np.array([[c.width, c.height] for c in neighbors], np.int32)
    zetas = np.asarray(inverse_depths, np.float64)
    D = len(zetas)
    hint = "use fewer planes, a smaller image or fewer neighbours"
    check_allocation("plane-sweep cost volume", (H, W, D), 4, hint)
    ncc = cost == "ncc"
    r = window // 2
    ref_mean = ref_sq = np.zeros((1, 1), np.float32)
    if ncc:
        both = np.ascontiguousarray(np.stack([ref.sum(axis=0), (ref * ref).sum(axis=0)], axis=2))
        m = box_filter_volume(both, r)
        ref_mean = np.ascontiguousarray(m[:, :, 0])
        ref_sq = np.ascontiguousarray(m[:, :, 1])
    Hs = np.ascontiguousarray(plane_homographies(reference, neighbors, 1.0 / zetas))
    worst = 2.0 if ncc else float(C)
    vol = np.empty((H, W, D), np.float32)
    nstrips = max(1, min(H // 8, 2 * numba.get_num_threads()))
    block = 8  # planes per call: progress and cancellation points
    for j0 in range(0, D, block):
        check_cancelled(cancelled)
        report(progress, j0 / D, f"plane sweep: planes {j0 + 1}-{min(D, j0 + block)} of {D}")
        _sweep_block(ref, stack, sizes, np.ascontiguousarray(Hs[:, j0:j0 + block]), ncc, r,
                     ref_mean, ref_sq, float(best_fraction), int(min_views), np.float32(worst),
                     vol, j0, nstrips)
    report(progress, 1.0, "plane sweep done")
    return vol, worst


def _regularize(vol, image, p, progress, cancelled):
    """Alpha-expansion labels on the (normalised, truncated) cost volume."""
    from ..stereo.graphcut import alpha_expansion, contrast_weights
    scale = 1.0 if p["cost"] == "ncc" else 1.0 / 0.05  # about 1 for a wrong match
    U = np.minimum(vol * np.float32(scale), np.float32(p["data_trunc"]))
    wr, wd = contrast_weights(image, p["contrast"], 0.03)
    labels, _ = alpha_expansion(U, wr, wd, p["lam"], "truncated_linear", p["trunc"],
                                p["cycles"], progress=progress, cancelled=cancelled)
    return subpixel_refine(U, labels.astype(np.float32), 0), U


def depth_map(capture, reference, params, progress=None, cancelled=None):
    """The plane-sweep depth map of one reference camera of ``capture`` (see :func:`run`)."""
    p = params
    gray = not p.get("color", True)
    neighbors = select_neighbors(reference, [c for c in capture.cameras
                                             if capture.frames_of(c.name)],
                                 p["neighbors"], p["max_angle_deg"])
    if not neighbors:
        raise InputError(f"plane_sweep: no camera looks within {p['max_angle_deg']} deg of "
                         f"reference {reference.name!r}; raise max_angle_deg")
    z0, z1 = inverse_depth_range(reference, capture.bounds, p["min_depth"], p["max_depth"])
    D = p["planes"] or auto_planes(reference, neighbors, z0, z1)
    zetas = np.linspace(z0, z1, D)
    img = capture.image(capture.frames_of(reference.name)[0], gray=gray)
    imgs = [capture.image(capture.frames_of(c.name)[0], gray=gray) for c in neighbors]
    vol, worst = sweep(reference, img, neighbors, imgs, zetas, p["cost"], p["window"],
                       p["best_fraction"], p["min_views"],
                       subrange(progress, 0.0, 0.7 if p["regularize"] else 1.0), cancelled)
    if p["regularize"]:
        label, U = _regularize(vol, img, p, subrange(progress, 0.7, 1.0), cancelled)
        k = np.clip(np.rint(label).astype(np.int64), 0, D - 1)
        cost = np.take_along_axis(vol, k[:, :, None], axis=2)[:, :, 0]
    else:
        label, cost = winner_take_all(vol, 0, subpixel=True)
    step = (z1 - z0) / max(D - 1, 1)
    depth = (1.0 / (z0 + step * label)).astype(np.float32)
    depth[cost >= p["max_cost"] * worst] = np.nan
    mask = None
    if p["use_masks"] and capture.has_ground_truth(reference.name, "mask"):
        mask = capture.gt(reference.name, "mask")
    colors = capture.image(capture.frames_of(reference.name)[0])
    return DepthMap(depth, reference, colors=colors, mask=mask,
                    extras={"cost": cost, "inverse_depths": zetas.astype(np.float32),
                            "neighbors": [c.name for c in neighbors], "method": "plane_sweep"})


def reference_cameras(capture, references):
    """The reference cameras named by the ``references`` parameter: ``all``, a count (spread
    evenly over the cameras in capture order) or one camera name."""
    cams = [c for c in capture.cameras if capture.frames_of(c.name)]
    spec = str(references).strip()
    if spec == "all":
        return cams
    if spec.isdigit():
        n = int(spec)
        if not 1 <= n <= len(cams):
            raise InputError(f"plane_sweep: references={n} must be between 1 and the "
                             f"{len(cams)} cameras with images (or 'all', or a camera name)")
        idx = np.unique(np.round(np.linspace(0, len(cams), n, endpoint=False)).astype(int))
        return [cams[i] for i in idx]
    for c in cams:
        if c.name == spec:
            return [c]
    some = ", ".join(c.name for c in cams[:6]) + (" ..." if len(cams) > 6 else "")
    raise InputError(f"plane_sweep: references={spec!r} is not 'all', a count or a camera "
                     f"name ({some})")


def run(capture, params, progress=None, cancelled=None):
    """Plane-sweep stereo on a capture of calibrated cameras.

    Parameters
    ----------
    capture : core.capture.Capture
        Perspective cameras with one image each (rigs ring, turntable, stereo_array).
    params : dict
        Resolved parameters of :data:`PARAMS`.

    Returns
    -------
    DepthMap or PointCloud
        One reference view: its DepthMap (metres; ``extras``: ``cost`` (H, W), ``inverse_depths``
        (D,), ``neighbors``). Several: the fused PointCloud (normals from the depth gradients,
        colours from the images, attribute ``consistent``: how many other maps agreed);
        :func:`depth_map` gives the depth map of any one reference.
    """
    refs = reference_cameras(capture, params["references"])
    if any(c.model != "perspective" for c in capture.cameras):
        raise InputError("plane_sweep needs perspective cameras (homographies of planes); the "
                         "capture has an orthographic one")
    if len(refs) == 1:
        return depth_map(capture, refs[0], params, progress, cancelled)
    maps = []
    for i, cam in enumerate(refs):
        sub = subrange(progress, 0.9 * i / len(refs), 0.9 * (i + 1) / len(refs))
        report(sub, 0.0, f"plane sweep: reference {i + 1} of {len(refs)} ({cam.name})")
        maps.append(depth_map(capture, cam, params, sub, cancelled))
    report(progress, 0.9, "fusing depth maps")
    k = min(int(params["min_consistent"]), len(maps) - 1)
    return fuse_depth_maps(maps, k, params["depth_tolerance"], params["reprojection_px"],
                           subrange(progress, 0.9, 1.0), cancelled)


PARAMS = (
    Param("references", str, "all", "reference views: all (depth maps fused into a point "
          "cloud), a count spread over the cameras, or one camera name (its depth map)"),
    Param("cost", str, "ncc", "photo-consistency: ncc (1 - normalised cross-correlation, gain "
          "invariant) or ssd", choices=COSTS),
    Param("window", int, 7, "matching window (odd, pixels)", min=1, max=51),
    Param("neighbors", int, 4, "views compared with each reference (those looking most alike)",
          min=1, max=64),
    Param("max_angle_deg", float, 60.0, "largest angle between a neighbour's and the "
          "reference's viewing directions (degrees)", min=0.0, max=180.0),
    Param("best_fraction", float, 0.5, "share of the neighbour views averaged per pixel, the "
          "best ones (0.5: the best half, robust to occlusion; 1: all)", min=0.01, max=1.0),
    Param("min_views", int, 1, "neighbour views that must see a pixel", min=1, max=64),
    Param("planes", int, 0, "depth planes, equal steps in inverse depth (0 = about one pixel "
          "of parallax per step)", min=0, max=2048),
    Param("min_depth", float, 0.0, "nearest plane (metres); 0 = from the object bounds",
          min=0.0, max=1e6),
    Param("max_depth", float, 0.0, "farthest plane (metres); 0 = from the object bounds",
          min=0.0, max=1e6),
    Param("max_cost", float, 0.3, "drop pixels whose best cost is above this fraction of the "
          "worst cost (ncc: 0.3 keeps correlations above 0.4)", min=0.0, max=1.0),
    Param("use_masks", bool, True, "keep depth only inside the capture's object masks (the "
          "silhouettes the volumetric methods use), when it has them"),
    Param("color", bool, True, "compare all colour channels (off: luminance)"),
    Param("regularize", bool, False, "alpha-expansion graph cut on the cost volume instead of "
          "winner-take-all (slower)"),
    Param("lam", float, 0.3, "regularize: smoothness weight (data cost units: 1 = a wrong "
          "match)", min=0.0, max=100.0),
    Param("trunc", float, 2.0, "regularize: truncation of the linear label penalty (planes)",
          min=1.0, max=1000.0),
    Param("data_trunc", float, 1.0, "regularize: truncation of the data cost", min=0.01,
          max=100.0),
    Param("contrast", float, 3.0, "regularize: smoothness across flat regions over smoothness "
          "across image edges", min=1.0, max=20.0),
    Param("cycles", int, 2, "regularize: expansion cycles over all planes", min=1, max=20),
    Param("min_consistent", int, 2, "fusion: other depth maps a point must agree with",
          min=1, max=64),
    Param("depth_tolerance", float, 0.01, "fusion: largest relative depth difference of "
          "agreeing maps", min=1e-5, max=1.0),
    Param("reprojection_px", float, 1.0, "fusion: largest forward-backward reprojection error "
          "(pixels)", min=0.01, max=100.0),
)

register(Method(
    name="plane_sweep", family="multiview", rigs=("ring", "turntable", "stereo_array"),
    result="points", label="Plane sweep",
    summary="plane-sweep stereo: fronto-parallel planes in inverse depth warped by homographies, "
            "NCC or SSD windows, best half of the views, winner-take-all or graph cuts; depth "
            "maps of all reference views fused into an oriented point cloud (one reference: "
            "its depth map)",
    params=PARAMS, run=run))
