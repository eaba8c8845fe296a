"""Incremental reconstruction: two views from the essential matrix, then PnP and triangulation.

The first frame and the first later frame with enough parallax give the essential matrix
(``cv2.findEssentialMat``, RANSAC) and the relative pose (``cv2.recoverPose``); their common
tracks are triangulated. Every further frame is placed by PnP with RANSAC
(``cv2.solvePnPRansac``) on the tracks already triangulated: next is the sequence neighbour of
a placed frame that sees the most of them (any frame when no neighbour can be placed), a pose
counts when enough of those points agree with it, and a frame that fails is tried again once
others have added points. New tracks are triangulated as soon as two placed views with enough
parallax see them; a short bundle adjustment after each of the first frames and then every few
keeps the drift down.
"""

import cv2
import numpy as np

from ..errors import InputError
from ..progress import check_cancelled, report
from .bundle import bundle_adjust
from .geometry import triangulate


def _P(K, Rs, ts):
    return np.einsum("ij,fjk->fik", K, np.concatenate([Rs, ts[:, :, None]], axis=2))


def two_view(x1, x2, K, threshold_px=1.0):
    """Relative pose of two calibrated views from point matches.

    Parameters
    ----------
    x1, x2 : (N, 2) arrays
        Matching pixel positions, N >= 8.
    K : (3, 3) intrinsics
    threshold_px : float
        RANSAC inlier threshold (pixels).

    Returns
    -------
    R : (3, 3), t : (3,) unit
        Pose of view 2 relative to view 1 (``x2_cam = R x1_cam + t``).
    inliers : (N,) bool
    """
    x1 = np.ascontiguousarray(x1, dtype=np.float64)
    x2 = np.ascontiguousarray(x2, dtype=np.float64)
    if len(x1) < 8:
        raise InputError(f"two views need at least 8 common tracks, got {len(x1)}")
    E, mask = cv2.findEssentialMat(x1, x2, K, method=cv2.RANSAC, prob=0.999,
                                   threshold=float(threshold_px))
    if E is None or E.shape != (3, 3):
        raise InputError("the essential matrix of the first two views could not be estimated; "
                         "the views may share too few tracks or have no parallax")
    n, R, t, mask2 = cv2.recoverPose(E, x1, x2, K, mask=mask.copy())
    inl = mask2.ravel() > 0
    if n < 8:
        raise InputError("the first two views have fewer than 8 points in front of both "
                         "cameras; choose frames with more motion between them")
    return R, t.ravel(), inl


def _triangulate_new(K, Rs, ts, placed, uv, vis, X, min_angle_deg, max_err_px):
    """Triangulate tracks not yet known that two or more placed views see; returns the mask of
    newly triangulated tracks (X is written in place)."""
    cand = ~np.isfinite(X[:, 0]) & ((vis & placed[:, None]).sum(0) >= 2)
    if not cand.any():
        return cand
    P = _P(K, Rs[placed], ts[placed])
    sub_vis = vis[placed][:, cand]
    Xn = triangulate(P, uv[placed][:, cand], sub_vis)
    ok = _check_points(K, Rs[placed], ts[placed], Xn, uv[placed][:, cand], sub_vis,
                       min_angle_deg, max_err_px)
    idx = np.nonzero(cand)[0][ok]
    X[idx] = Xn[ok]
    out = np.zeros(len(X), dtype=bool)
    out[idx] = True
    return out


def _check_points(K, Rs, ts, X, uv, vis, min_angle_deg, max_err_px):
    """(N,) bool: finite, in front of every view, reprojecting within ``max_err_px`` and seen
    under a parallax of at least ``min_angle_deg``."""
    fin = np.isfinite(X[:, 0])
    Xz = np.nan_to_num(X)
    Xc = np.einsum("fij,nj->fni", Rs, Xz) + ts[:, None, :]
    z = Xc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = Xc[..., :2] / z[..., None] * K[0, 0] + K[:2, 2]
        err = np.linalg.norm(proj - uv, axis=2)
    front = np.all(~vis | (z > 0), axis=0)
    good = np.all(~vis | (err < max_err_px), axis=0)
    # parallax between the first and the last view that see the point
    C = -np.einsum("fji,fj->fi", Rs, ts)
    first = np.argmax(vis, axis=0)
    last = vis.shape[0] - 1 - np.argmax(vis[::-1], axis=0)
    d1 = Xz - C[first]
    d2 = Xz - C[last]
    cosang = np.sum(d1 * d2, 1) / (np.linalg.norm(d1, axis=1) * np.linalg.norm(d2, axis=1) + 1e-300)
    wide = cosang < np.cos(np.radians(min_angle_deg))
    return fin & front & good & wide


def incremental_reconstruction(uv, K, min_flow_frac=0.04, min_angle_deg=2.0, max_err_px=4.0,
                               ba_every=3, huber_px=1.0, progress=None, cancelled=None,
                               reasons=None):
    """Cameras and points from a track matrix, one view at a time.

    Parameters
    ----------
    uv : (F, N, 2) array
        Track matrix (pixels), NaN where missing; frames in sequence order.
    K : (3, 3) intrinsics (known or a guess that a later bundle adjustment refines)
    min_flow_frac : float
        The second view of the initial pair is the first whose median track displacement from
        frame 0 exceeds this fraction of the image diagonal (estimated from the tracks).
    min_angle_deg : float
        Least parallax a triangulated track needs (degrees).
    max_err_px : float
        Largest reprojection error a triangulated track may have in any view (pixels).
    ba_every : int
        Run a short bundle adjustment after this many newly placed frames (and after each of
        the first few, see :func:`grow_reconstruction`).
    reasons : dict, optional
        Filled with ``frame -> why it was not placed`` (see :func:`grow_reconstruction`).

    Returns
    -------
    Rs : (F, 3, 3), ts : (F, 3)
        World-to-camera poses (world = first camera; NaN for frames that could not be placed).
    X : (N, 3)
        Points (NaN for tracks not triangulated); the scale is that of the first baseline.
    placed : (F,) bool
    """
    uv = np.asarray(uv, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[2] != 2:
        raise InputError(f"the track matrix must have shape (frames, tracks, 2), got {uv.shape}")
    F, N, _ = uv.shape
    if F < 3:
        raise InputError(f"incremental reconstruction needs at least 3 frames, got {F}")
    vis = np.all(np.isfinite(uv), axis=2)
    span = np.nanmax(uv.reshape(-1, 2), axis=0) - np.nanmin(uv.reshape(-1, 2), axis=0)
    diag = float(np.hypot(*span))
    second = None
    for k in range(1, F):
        common = vis[0] & vis[k]
        if common.sum() < 30:
            break
        flow = np.median(np.linalg.norm(uv[k, common] - uv[0, common], axis=1))
        second = k
        if flow > min_flow_frac * diag:
            break
    if second is None:
        raise InputError("the first two frames share fewer than 30 tracks; the tracking lost "
                         "the features too early")
    common = np.nonzero(vis[0] & vis[second])[0]
    R, t, inl = two_view(uv[0, common], uv[second, common], K)
    Rs = np.full((F, 3, 3), np.nan)
    ts = np.full((F, 3), np.nan)
    Rs[0], ts[0] = np.eye(3), np.zeros(3)
    Rs[second], ts[second] = R, t
    placed = np.zeros(F, dtype=bool)
    placed[[0, second]] = True
    X = np.full((N, 3), np.nan)
    vis_init = vis.copy()
    outl = common[~inl]
    vis_init[:, outl] = False                     # RANSAC outliers wait for later views
    _triangulate_new(K, Rs, ts, placed, uv, vis_init, X, min_angle_deg, max_err_px)
    order = list(range(second + 1, F)) + list(range(second - 1, 0, -1))
    grow_reconstruction(uv, K, Rs, ts, X, placed, order, min_angle_deg, max_err_px, ba_every,
                        huber_px, progress, cancelled, reasons=reasons)
    return Rs, ts, X, placed


def grow_reconstruction(uv, K, Rs, ts, X, placed, order=None, min_angle_deg=2.0,
                        max_err_px=4.0, ba_every=10, huber_px=1.0, progress=None,
                        cancelled=None, min_inliers=10, min_inlier_ratio=0.3,
                        early_ba_frames=6, reasons=None, min_points=6):
    """Place further frames by PnP and triangulate new tracks (arrays updated in place).

    Parameters
    ----------
    uv : (F, N, 2) track matrix (pixels, NaN missing)
    K : (3, 3)
    Rs : (F, 3, 3), ts : (F, 3), X : (N, 3), placed : (F,) bool
        The reconstruction so far (NaN where unknown); written in place.
    order : sequence of int, optional
        Frames that may be placed; ties of :func:`_next_frame` go to the earlier (default:
        outwards from the placed frames, forwards first).
    ba_every : int
        A short bundle adjustment after this many newly placed frames (0 = never), and after
        each frame while no more than ``early_ba_frames`` are placed.
    min_inliers, min_inlier_ratio : int, float
        A PnP pose is accepted when this many of the frame's known points, and this fraction of
        them, agree with it.
    reasons : dict, optional
        Filled with ``frame -> reason`` (a sentence) for every frame left unplaced.
    min_points : int
        Triangulated points a frame must see before a pose is tried (PnP).

    Returns
    -------
    placed : (F,) bool
    """
    F = uv.shape[0]
    vis = np.all(np.isfinite(uv), axis=2)
    if order is None:
        idx = np.nonzero(placed)[0]
        order = list(range(idx.max() + 1, F)) + list(range(idx.min() - 1, -1, -1)) + \
            [f for f in range(idx.min(), idx.max()) if not placed[f]]
    if not np.isfinite(X[:, 0]).any():
        _triangulate_new(K, Rs, ts, placed, uv, vis, X, min_angle_deg, max_err_px)
    since_ba = 0
    order = list(order)
    failed = set()
    why = {}
    while True:                                    # loop over cameras
        check_cancelled(cancelled)
        f = _next_frame(order, placed, failed, vis, X, min_points)
        if f is None:
            break
        known = vis[f] & np.isfinite(X[:, 0])
        failed.add(f)                              # until a later frame adds points
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            X[known].astype(np.float64), uv[f, known].astype(np.float64), K, None,
            reprojectionError=float(max_err_px), iterationsCount=200, confidence=0.999,
            flags=cv2.SOLVEPNP_EPNP)
        # a pose that few of the known points support may come from chance matches
        need = max(min_inliers, min_inlier_ratio * known.sum())
        if not ok or inliers is None or len(inliers) < need:
            n_in = 0 if inliers is None or not ok else len(inliers)
            why[f] = (f"its pose (PnP, RANSAC at {max_err_px:g} px) agrees with only {n_in} of "
                      f"the {int(known.sum())} reconstructed points it sees ({int(np.ceil(need))}"
                      " needed)")
            continue
        idx = np.nonzero(known)[0][inliers.ravel()]
        rvec, tvec = cv2.solvePnPRefineLM(X[idx], uv[f, idx], K, None, rvec, tvec)
        Rs[f] = cv2.Rodrigues(rvec)[0]
        ts[f] = tvec.ravel()
        placed[f] = True
        failed.clear()
        _triangulate_new(K, Rs, ts, placed, uv, vis, X, min_angle_deg, max_err_px)
        since_ba += 1
        # two-view poses of a narrow field of view confuse rotation with translation (by
        # degrees): adjust after each of the first frames, then every ba_every frames
        if ba_every and (since_ba >= ba_every or placed.sum() <= early_ba_frames):
            since_ba = 0
            _local_bundle(K, Rs, ts, X, uv, vis, placed, huber_px)
            # the adjusted cameras triangulate tracks the earlier poses refused (or dropped)
            _triangulate_new(K, Rs, ts, placed, uv, vis, X, min_angle_deg, max_err_px)
        report(progress, placed.sum() / F, f"placed {int(placed.sum())}/{F} frames")
    if reasons is not None:
        pts = np.isfinite(X[:, 0])
        for f in range(F):                         # loop over the frames left out
            if placed[f]:
                reasons.pop(f, None)
                continue
            seen = int((vis[f] & pts).sum())
            if f in why and seen >= min_points:
                reasons[f] = why[f]
            elif f not in order:
                reasons[f] = "not tried (outside the frames to place)"
            else:
                shared = int((vis[f] & (vis[placed].sum(0) > 0)).sum())
                reasons[f] = (f"it sees only {seen} reconstructed points ({min_points} needed "
                              f"for a pose); {int(vis[f].sum())} tracks in it, {shared} shared "
                              "with placed images")
    if placed.sum() < 3:
        raise InputError("fewer than 3 frames could be placed; the tracks are too short or "
                         "the motion too small")
    return placed


def _next_frame(order, placed, failed, vis, X, min_points=6):
    """The frame of ``order`` to place next, or None when no frame sees ``min_points``
    triangulated points.

    Neighbours in the sequence of placed frames come first, the one seeing the most
    triangulated points (ties: the earlier in ``order``); other frames only when no neighbour
    can be placed. Points seen again from far along the sequence (the ground seen from the other
    side, say) then constrain the adjustment without being the sole support of a pose, where a
    few nearly coplanar points leave PnP a mirrored twin. Frames that failed since the last
    success are skipped."""
    cand = np.array([f for f in order if not placed[f] and f not in failed], dtype=np.int64)
    if not len(cand):
        return None
    counts = (vis[cand] & np.isfinite(X[:, 0])[None]).sum(axis=1)
    F = len(placed)
    near = placed[np.clip(cand - 1, 0, F - 1)] | placed[np.clip(cand + 1, 0, F - 1)]
    for pool in (near & (counts >= min_points), counts >= min_points):
        if pool.any():
            best = int(np.argmax(np.where(pool, counts, -1)))
            return int(cand[best])
    return None


def _local_bundle(K, Rs, ts, X, uv, vis, placed, huber_px, iterations=5):
    """A few bundle-adjustment iterations over the placed frames (in place)."""
    cams = np.nonzero(placed)[0]
    ptsk = np.isfinite(X[:, 0]) & ((vis[cams]).sum(0) >= 2)
    if len(cams) < 2 or ptsk.sum() < 3:
        return
    sub = vis[cams][:, ptsk]
    pt, ci = np.nonzero(sub.T)
    pidx = np.nonzero(ptsk)[0]
    obs = uv[cams][:, ptsk][ci, pt]
    res = bundle_adjust(Rs[cams], ts[cams], X[ptsk], ci, pt, obs, K, huber_px=huber_px,
                        max_iterations=iterations, fixed_cameras=(0,))
    Rs[cams], ts[cams], X[pidx] = res.Rs, res.ts, res.points
    # drop tracks that stay far off after the adjustment
    err = np.linalg.norm(res.residuals, axis=1)
    bad = np.zeros(len(pidx), dtype=bool)
    np.logical_or.at(bad, pt, err > 4 * max(huber_px, 1.0))
    X[pidx[bad]] = np.nan
