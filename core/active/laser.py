"""Laser-sheet scanning: sub-pixel stripe centres, ray-plane triangulation, sheet calibration.

A capture of rig ``laser_sheet`` has one camera and one frame per sweep step; each frame
carries ``plane`` (4,) (the sheet's world plane, ``a x + b y + c z + d = 0``, unit normal) and
``laser_origin`` (3,). A frame with ``pattern = flood`` (one per turntable position) is the
laser's source without its sheet optics: albedo times the laser's shading at every pixel.
Known reference planes (desk, back wall) are in ``rig_params.reference_planes``.

Per frame, the ambient image (the per-pixel minimum over the sweep: the sheet passes each
pixel briefly) is subtracted. Along each image row (or column) every run of pixels above the
threshold is one stripe; its centre is located on the residual divided by the albedo image
(the flood frame's residual, or the sweep's per-pixel sum), since surface texture under a
sheet two or three pixels wide otherwise pulls the centre by a few tenths of a pixel: by a
three-point Gaussian fit (the vertex of the parabola through the logarithms, exact for a
Gaussian sheet; a stripe without a lit pixel on each side of its peak is dropped) or by
centre of mass. Each centre's camera ray meets the sheet plane in the point. With
``plane_source = calibrate`` the sheet plane of each frame is estimated instead from the
stripe's points on the reference planes: the top and bottom bands of the image must see only
reference planes (the rig frames the back wall and the desk there), each band centre's ray
meets its plane, and a plane is fitted (with outlier rejection) through the points of at
least two planes.
"""

import numpy as np
from numba import njit, prange

from ..errors import CaptureError, InputError
from ..progress import check_cancelled, report
from ..registry import Param
from ..results import PointCloud
from .common import OUTPUT_PARAMS, frame_indices, keep_points, object_mask
from .geometry import as_plane, fit_plane, ray_plane, reference_planes
from .merge import merge_sweeps

PARAMS = (
    Param("estimator", str, "gaussian", "stripe centre: a three-point Gaussian fit around its "
          "peak (gaussian; a stripe without a lit pixel on each side of the peak is dropped) or "
          "the centre of mass of the run and one pixel either side (centroid)",
          choices=("gaussian", "centroid")),
    Param("threshold", float, 0.15, "a pixel belongs to the stripe when it exceeds the ambient "
          "by this fraction of the frame's brightest stripe pixel", min=0.0, max=1.0),
    Param("min_peak", float, 0.01, "ignore stripes whose peak is less than this above the "
          "ambient (image units)", min=0.0),
    Param("max_width", int, 12, "drop runs wider than this (pixels): reflections, the sheet "
          "seen edge-on", min=1, max=1000),
    Param("albedo", str, "auto", "locate the centres on the residual divided by a per-pixel "
          "albedo image, so surface texture under the stripe does not pull them: the capture's "
          "flood frame (flood), the sweep's per-pixel sum (sweep: needs a sweep dense enough "
          "that the sheet lights each pixel in several frames), the ambient image (ambient: "
          "needs a well-lit room), or none; auto: flood when the capture has one, else none",
          choices=("auto", "flood", "sweep", "ambient", "none")),
    Param("width_tolerance", float, 0.0, "drop stripe centres whose width across the stripe "
          "is more than this factor off the frame's median width (1 or less = keep all): a "
          "grazing view, an occluding edge or a fold of the surface under the stripe's two or "
          "three pixels bends its profile and moves its centre; 1.4 drops about a third of the "
          "points and the rest lie closer (Suzanne at 160x120: 0.13 % -> 0.08 % of the "
          "diagonal)", min=0.0, max=100.0),
    Param("direction", str, "auto", "search the stripe along rows or columns (auto: across "
          "the sheet's image line)", choices=("auto", "rows", "columns")),
    Param("plane_source", str, "rig", "sheet planes: the rig's (rig) or calibrated per frame "
          "from the stripe on the known reference planes (calibrate)",
          choices=("rig", "calibrate")),
    Param("calibration_tolerance", float, 0.001, "calibrate: largest RMS of the stripe points "
          "on the reference planes about their plane (fraction of the object's diagonal)",
          min=1e-6, max=0.1),
    Param("min_inliers", int, 10, "calibrate: frames with fewer stripe points on the reference "
          "planes are skipped", min=3, max=100000),
    Param("top_band", float, 0.15, "calibrate: the top band of the image (fraction of its "
          "height) sees only reference planes (the back wall)", min=0.01, max=0.5),
    Param("bottom_band", float, 0.15, "calibrate: the bottom band sees only reference planes "
          "(the desk)", min=0.01, max=0.5),
    Param("merge_tolerance", float, 0.004, "turntable positions: a point farther than this "
          "(fraction of the object's diagonal) from another position's surface, where that "
          "position sees it too, is contradicted by it; points contradicted by more positions "
          "than confirm them are dropped", min=1e-5, max=0.5),
    Param("unmasked_reference_tolerance", float, 0.02, "turntable positions without an "
          "object mask (the capture's mask shows the rest pose only): points within this "
          "fraction of the diagonal of a reference plane are dropped", min=0.0, max=0.5),
    Param("align", str, "none", "turntable positions: trust the rig's turntable angles (none) "
          "or refine each position onto the others by point-to-plane ICP (icp)",
          choices=("none", "icp")),
) + OUTPUT_PARAMS


# --- stripe detection -------------------------------------------------------------------------
@njit(cache=True, nogil=True, parallel=True)
def _stripe_rows(img, loc, thr, min_peak, max_width, gaussian, out_u, out_peak, out_sigma,
                 out_count):
    H, W = img.shape
    K = out_u.shape[1]
    for y in prange(H):
        n = 0
        x = 0
        while x < W:
            if not img[y, x] > thr:  # also NaN: it must not start a run (x would not advance)
                x += 1
                continue
            x0 = x
            while x < W and img[y, x] > thr:
                x += 1
            x1 = x  # run [x0, x1)
            if x1 - x0 > max_width or n >= K:
                continue
            peak = img[y, x0]
            for i in range(x0, x1):
                peak = max(peak, img[y, i])
            if peak < min_peak:
                continue
            # the residual says where a stripe is; the located profile (divided by the albedo)
            # where its centre is: a dark neighbour just outside the run may be its true peak
            lo, hi = max(0, x0 - 1), min(W, x1 + 1)
            pk = lo
            for i in range(lo, hi):
                if loc[y, i] > loc[y, pk]:
                    pk = i
            if gaussian:
                if pk == 0 or pk == W - 1:
                    continue
                a, b, c = loc[y, pk - 1], loc[y, pk], loc[y, pk + 1]
                # a stripe cut on one side (silhouette, shadow, the image edge) has no
                # Gaussian to fit: drop it rather than guess
                if not (a > 0.0 and c > 0.0):
                    continue
                la, lb, lc = np.log(a), np.log(b), np.log(c)
                den = la - 2.0 * lb + lc
                if not den < 0.0:
                    continue
                u = pk + min(0.5, max(-0.5, 0.5 * (la - lc) / den))
                sigma = np.sqrt(-1.0 / den)
            else:
                # centre of mass over the run and one pixel either side (the tails)
                s = 0.0
                m = 0.0
                for i in range(lo, hi):
                    w = max(loc[y, i], 0.0)
                    s += w
                    m += w * i
                if not s > 0.0:
                    continue
                u = m / s
                v2 = 0.0
                for i in range(lo, hi):
                    v2 += max(loc[y, i], 0.0) * (i - u) ** 2
                sigma = np.sqrt(v2 / s)
            out_u[y, n] = u
            out_peak[y, n] = peak
            out_sigma[y, n] = sigma
            n += 1
        out_count[y] = n


def stripe_centres(residual, threshold=0.15, min_peak=0.01, max_width=12,
                   estimator="centroid", along="rows", max_per_line=8, albedo=None,
                   return_width=False):
    """Sub-pixel centres of a bright stripe.

    Parameters
    ----------
    residual : (H, W) float
        The frame minus the ambient image (image units).
    threshold : float
        Stripe pixels exceed this fraction of the residual's maximum.
    min_peak : float
        Runs whose peak residual is lower are dropped (image units).
    max_width : int
        Runs wider than this (pixels) are dropped.
    estimator : str
        ``centroid`` or ``gaussian`` (a run without a positive located value on each side of
        its peak gives no centre).
    along : str
        ``rows``: one centre per run along each row (sub-pixel column); ``columns``: per column
        (sub-pixel row).
    max_per_line : int
        At most this many runs per row / column.
    albedo : (H, W) float, optional
        Per-pixel albedo times the light's shading (any scale): the runs are found on
        ``residual``, their centres on ``residual / albedo`` (pixels where ``albedo`` is not
        positive count as unlit).
    return_width : bool
        Also return each stripe's width.

    Returns
    -------
    uv : (N, 2) float64
        Pixel coordinates (u, v) of the centres.
    peak : (N,) float32
        Peak residual of each run.
    width : (N,) float64
        With ``return_width``: the stripe's standard deviation across it (pixels): of the
        fitted Gaussian, or the located profile's second moment (centroid).
    """
    img = np.asarray(residual, np.float32)
    if img.ndim != 2:
        raise InputError(f"the stripe image must be (H, W), got {img.shape}")
    if estimator not in ("centroid", "gaussian"):
        raise InputError(f"estimator must be centroid or gaussian, got {estimator!r}")
    if along not in ("rows", "columns"):
        raise InputError(f"along must be rows or columns, got {along!r}")
    img = np.where(np.isfinite(img), img, np.float32(0.0))  # NaN / inf pixels carry no stripe
    if albedo is None:
        loc = img
    else:
        alb = np.asarray(albedo, np.float32)
        if alb.shape != img.shape:
            raise InputError(f"the albedo image must have the stripe image's shape {img.shape}, "
                             f"got {alb.shape}")
        with np.errstate(divide="ignore", invalid="ignore"):
            loc = np.where(alb > 0, img / alb, np.float32(0.0)).astype(np.float32)
        loc[~np.isfinite(loc)] = 0.0
    a = np.ascontiguousarray(img if along == "rows" else img.T)
    la = np.ascontiguousarray(loc if along == "rows" else loc.T)
    top = float(a.max()) if a.size else 0.0
    thr = np.float32(max(threshold * top, 1e-12))
    H = a.shape[0]
    us = np.full((H, max_per_line), np.nan, np.float64)
    pk = np.zeros((H, max_per_line), np.float32)
    sig = np.full((H, max_per_line), np.nan, np.float64)
    cnt = np.zeros(H, np.int64)
    _stripe_rows(a, la, thr, np.float32(min_peak), int(max_width), estimator == "gaussian", us,
                 pk, sig, cnt)
    rows, k = np.nonzero(np.arange(max_per_line)[None, :] < cnt[:, None])
    u = us[rows, k]
    uv = np.stack([u, rows.astype(np.float64)], axis=1) if along == "rows" else \
        np.stack([rows.astype(np.float64), u], axis=1)
    if return_width:
        return uv, pk[rows, k], sig[rows, k]
    return uv, pk[rows, k]


def scan_direction(camera, plane):
    """``rows`` when the sheet's image line runs more vertically than horizontally, else
    ``columns`` (search across the stripe)."""
    n_cam = camera.R @ np.asarray(plane, np.float64)[:3]
    return "rows" if abs(n_cam[0]) >= abs(n_cam[1]) else "columns"


# --- calibration ------------------------------------------------------------------------------
def calibrate_sheet(origins, directions, refs, tolerance, min_inliers=20):
    """Sheet plane from its stripe on known reference planes.

    Parameters
    ----------
    origins, directions : (N, 3) float
        Camera rays of stripe centres that see reference planes only (the image bands).
    refs : list of (4,) planes
        Reference planes (at least two, not parallel); each ray meets the first one it hits.
    tolerance : float
        Points farther than this from the fitted plane (metres) are dropped as outliers;
        a fit worse than this in RMS gives no plane.

    Returns
    -------
    plane : (4,) float64 or None
        None when fewer than ``min_inliers`` points remain or they lie on fewer than two
        reference planes (a line does not fix a plane).
    inliers : (N,) bool
    """
    from .shadow import nearest_reference
    N = len(origins)
    if len(refs) < 2:
        raise InputError("calibrating the sheet plane needs at least two reference planes (the "
                         "rig records desk and back wall in rig_params.reference_planes)")
    inl = np.zeros(N, bool)
    if N < 3:
        return None, inl
    X, which = nearest_reference(origins, directions, refs)
    ok = which >= 0
    for _ in range(4):
        counts = np.bincount(which[ok], minlength=len(refs))
        if ok.sum() < min_inliers or np.sort(counts)[-2] < max(2, min_inliers // 4):
            return None, inl
        plane, rms = fit_plane(X[ok])
        r = np.abs(X @ plane[:3] + plane[3])
        new = ok & (r <= max(3.0 * np.median(r[ok]), 0.25 * tolerance))
        if np.array_equal(new, ok):
            break
        ok = new
    if rms > tolerance:
        return None, inl
    return plane, ok


# --- the method -------------------------------------------------------------------------------
def frame_pose(frame):
    """(4, 4) transform of the object from its rest pose to its pose in ``frame`` (the frame
    key ``object_transform`` of a turntable position; identity without one)."""
    T = frame.get("object_transform")
    if T is None:
        return np.eye(4)
    T = np.asarray(T, np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise CaptureError("a frame's object_transform must be a finite 4x4 matrix")
    return T


def _albedo_image(capture, stack, ambient, flood, mode):
    """(H, W) float32 albedo image of one sweep (albedo times the laser's shading, any scale)
    and the mode used, or (None, "none").

    ``stack`` (N, H, W) are the sweep's luminance frames, ``flood`` the index of its flood
    frame or None.
    """
    if mode == "auto":
        # the sweep's sum is not the default: where the sheet steps by more than its width
        # between frames, the sum depends on where between two steps a pixel lies (12 % at the
        # rig's 40 steps), and on an untextured surface that only adds error
        mode = "flood" if flood is not None else "none"
    if mode == "none":
        return None, mode
    if mode == "flood":
        if flood is None:
            raise CaptureError("albedo=flood needs a frame with pattern 'flood' (the laser_sheet "
                               "rig renders one per position); use albedo=auto or sweep")
        return capture.image(flood, gray=True).astype(np.float32) - ambient, mode
    if mode == "sweep":
        return (stack - ambient).sum(axis=0), mode
    return ambient, mode  # ambient: the room light's image


def _sweep_points(capture, cam, idx, params, mask, refs, diag, cancelled, progress, done, total,
                  flood=None):
    """Stripe points (world, the frames' object pose), colours, frame ids of one sweep."""
    stack = np.stack([capture.image(i, gray=True) for i in idx]).astype(np.float32)
    ambient = stack.min(axis=0)
    albedo, albedo_mode = _albedo_image(capture, stack, ambient, flood, params["albedo"])
    # the flood frame shows the surface colour under the laser, without the stripe
    colour_img = capture.image(flood if flood is not None else idx[0])
    all_pts, all_cols, all_frame = [], [], []
    calibrated, skipped = [], 0
    for n, i in enumerate(idx):
        check_cancelled(cancelled)
        fr = capture.frames[i]
        rig_plane = as_plane(fr["plane"], f"frames[{i}].plane") if "plane" in fr else None
        along = params["direction"]
        if along == "auto":
            along = scan_direction(cam, rig_plane) if rig_plane is not None else "rows"
        uv, _, width = stripe_centres(stack[n] - ambient, params["threshold"],
                                      params["min_peak"], params["max_width"],
                                      params["estimator"], along, albedo=albedo,
                                      return_width=True)
        tol = params["width_tolerance"]
        if tol > 1.0 and len(uv):
            ratio = width / np.median(width)
            uv = uv[(ratio <= tol) & (ratio >= 1.0 / tol)]
        report(progress, (done + n + 1) / total, f"stripe {done + n + 1}/{total}")
        if len(uv) == 0:
            continue
        o, d = cam.pixel_rays(uv)
        if params["plane_source"] == "calibrate":
            band = (uv[:, 1] < params["top_band"] * cam.height - 0.5) | \
                (uv[:, 1] > (1 - params["bottom_band"]) * cam.height - 0.5)
            plane, _ = calibrate_sheet(o[band], d[band], refs,
                                       params["calibration_tolerance"] * diag,
                                       params["min_inliers"])
            if plane is None:
                skipped += 1
                continue
            if rig_plane is not None and plane[:3] @ rig_plane[:3] < 0:
                plane = -plane
            calibrated.append((i, plane))
        else:
            plane = rig_plane
        pts = ray_plane(o, d, plane)
        iu = np.clip(np.rint(uv[:, 0]), 0, cam.width - 1).astype(np.int64)
        iv = np.clip(np.rint(uv[:, 1]), 0, cam.height - 1).astype(np.int64)
        keep = np.ones(len(pts), bool) if mask is None else mask[iv, iu]
        all_pts.append(pts[keep])
        all_cols.append(colour_img[iv[keep], iu[keep]])
        all_frame.append(np.full(int(keep.sum()), i, np.float32))
    if not all_pts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.float32), np.zeros(0, np.float32), \
            calibrated, skipped, albedo_mode
    cols = np.concatenate(all_cols).astype(np.float32)
    if cols.ndim == 1:
        cols = np.repeat(cols[:, None], 3, axis=1)
    return np.concatenate(all_pts), cols, np.concatenate(all_frame), calibrated, skipped, \
        albedo_mode


def run_laser(capture, params, progress=None, cancelled=None):
    """Method ``laser``: PointCloud of every stripe centre of every frame, with normals.

    Frames with a ``position`` key (turntable positions of the ``laser_sheet`` rig, each with
    the object's ``object_transform``) are reconstructed position by position, mapped back to
    the object's rest pose and merged into one consistent cloud (:mod:`.merge`).
    """
    cam = capture.camera()
    idx = frame_indices(capture, cam.name)
    floods = {int(capture.frames[i].get("position", 0)): i for i in idx
              if capture.frames[i].get("pattern") == "flood"}
    idx = [i for i in idx if capture.frames[i].get("pattern") != "flood" and
           ("plane" in capture.frames[i] or params["plane_source"] == "calibrate")]
    if not idx:
        raise CaptureError("no frame carries a sheet 'plane'; capture with the laser_sheet rig "
                           "or use plane_source=calibrate")
    positions = sorted({int(capture.frames[i].get("position", 0)) for i in idx})
    groups = [[i for i in idx if int(capture.frames[i].get("position", 0)) == p]
              for p in positions]
    refs = list(reference_planes(capture).values())
    diag = capture.diagonal or 1.0
    gt_mask = object_mask(capture, cam, params.get("use_mask", True))
    clouds, colours, frames, viewpoints = [], [], [], []
    calibrated, skipped, done, albedo_modes = [], 0, 0, []
    for p, group in zip(positions, groups):
        T = frame_pose(capture.frames[group[0]])
        # the ground-truth mask shows the object in its rest pose only
        mask = gt_mask if np.allclose(T, np.eye(4)) else None
        pts, cols, frame, cal, sk, mode = _sweep_points(
            capture, cam, group, params, mask, refs, diag, cancelled, progress, done, len(idx),
            flood=floods.get(p))
        albedo_modes.append(mode)
        done += len(group)
        calibrated += cal
        skipped += sk
        # the reference planes stay where they are while the object turns: drop them in the
        # frames' world, crop to the object's bounds in its rest pose
        # without an object mask the desk's own stripe, seen at a grazing angle near the
        # object's foot, scatters well beyond the masked tolerance
        tol = params["reference_tolerance"] if mask is not None else \
            max(params["reference_tolerance"], params["unmasked_reference_tolerance"])
        keep = keep_points(capture, pts, dict(params, crop_margin=-1.0, reference_tolerance=tol))
        Ti = np.linalg.inv(T)
        rest = pts[keep] @ Ti[:3, :3].T + Ti[:3, 3]
        inside = keep_points(capture, rest, dict(params, drop_reference=False))
        clouds.append(rest[inside])
        colours.append(cols[keep][inside])
        frames.append(frame[keep][inside])
        viewpoints.append(Ti[:3, :3] @ cam.center + Ti[:3, 3])
    if not sum(len(c) for c in clouds):
        raise InputError("no laser stripe was found in any frame; lower threshold / min_peak or "
                         "check that the sheet hits the object")
    merged = merge_sweeps(clouds, viewpoints, params["merge_tolerance"] * diag,
                          align=params["align"] if len(clouds) > 1 else "none")
    cols = np.concatenate([c[k] for c, k in zip(colours, merged["keep"])])
    frame = np.concatenate([f[k] for f, k in zip(frames, merged["keep"])])
    if len(cols):
        cols = np.clip(cols / max(float(np.percentile(cols, 99)), 1e-9), 0, 1)
    attrs = {"frame": frame}
    if len(clouds) > 1:
        attrs["position"] = np.asarray(positions, np.float32)[merged["sweep"]]
    cloud = PointCloud(merged["points"], cols, merged["normals"], attrs)
    cloud.extras = {"camera": cam, "calibrated_planes": calibrated, "frames_skipped": skipped,
                    "positions": len(clouds), "merge_dropped": merged["dropped"],
                    "merge_transforms": merged["transforms"], "method": "laser",
                    "albedo": albedo_modes}
    return cloud
