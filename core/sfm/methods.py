"""The registered structure-from-motion methods: ``factorization`` and ``bundle_adjustment``.

Both read the frames of an ``orbit`` capture in order (one camera per frame), track features,
reconstruct, and return a :class:`core.results.CameraSet`. The capture's cameras hold the TRUE
poses: the methods read only their intrinsics (and only when the rig says
``known_intrinsics``), and use the poses for the final evaluation alone: the similarity that
best maps the recovered cameras onto the true ones. The returned cameras and points are in the
world frame through that similarity; ``extras["similarity"]`` records it.
"""

import numpy as np

from ..camera import Camera, intrinsics
from ..errors import InputError
from ..progress import check_cancelled, report, subrange
from ..results import CameraSet, PointCloud
from .bundle import bundle_adjust, reprojection_errors
from .colmap import write_colmap_model
from .factorization import (affine_factorization, affine_to_metric, largest_complete_block,
                            necker_reverse, projective_to_metric, sturm_triggs)
from .geometry import pose_errors, similarity_to_truth, transform_cameras, triangulate
from .incremental import grow_reconstruction, incremental_reconstruction
from .matching import link_tracks
from .tracking import drop_shared_observations, filter_tracks, presmooth, track_features


# --------------------------------------------------------------------------------------------
# reading the capture
# --------------------------------------------------------------------------------------------

def _sequence(capture):
    """Images (gray) and the capture cameras of the frames, in frame order."""
    if len(capture.frames) < 3:
        raise InputError(f"structure from motion needs at least 3 frames, the capture has "
                         f"{len(capture.frames)}")
    cams = [capture.camera(fr["camera"]) for fr in capture.frames]
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise InputError("structure from motion needs one camera per frame; this capture "
                         "reuses cameras across frames")
    return cams


def _camera_model(capture, cams):
    ortho = bool(capture.rig_params.get("orthographic", cams[0].model == "orthographic"))
    known = bool(capture.rig_params.get("known_intrinsics", True))
    return ortho, known


def _initial_K(cam, known, focal_guess):
    if known:
        return cam.K.copy()
    f = focal_guess if focal_guess > 0 else 1.2 * max(cam.width, cam.height)
    return intrinsics(cam.width, cam.height, f)


def _track(capture, params, progress, cancelled, K=None):
    """KLT tracks, joined and verified by SIFT matching unless ``reidentify`` is off.

    ``K`` (known intrinsics) selects the essential-matrix check; None the fundamental matrix."""
    images = presmooth([capture.image(i, gray=True) for i in range(len(capture.frames))],
                       params.get("presmooth_px", 0.0))
    link = bool(params.get("reidentify", True))
    tr = track_features(images, max_corners=params["max_corners"], quality=params["quality"],
                        fb_max_px=params["fb_max_px"],
                        progress=subrange(progress, 0.0, 0.5 if link else 1.0),
                        cancelled=cancelled)
    if link:
        h, w = np.asarray(images[0]).shape[:2]
        n_feat = int(params.get("features", 0)) or max(600, h * w // 200)
        tr = link_tracks(tr, images, K, max_features=n_feat,
                         progress=subrange(progress, 0.5, 1.0), cancelled=cancelled)
    tr = filter_tracks(drop_shared_observations(tr), params["min_track_length"])
    if tr.uv.shape[1] < 8:
        raise InputError(f"only {tr.uv.shape[1]} tracks last {params['min_track_length']} "
                         "frames or more; the images need more texture or smaller motion")
    # a still camera gives long tracks that do not move: no baseline, any poses fit them
    with np.errstate(invalid="ignore"):
        travel = np.linalg.norm(np.nanmax(tr.uv, axis=0) - np.nanmin(tr.uv, axis=0), axis=1)
    if not np.nanmedian(travel) >= 1.0:
        raise InputError(f"the tracks barely move (median {np.nanmedian(travel):.2g} px over "
                         "their frames): the camera stood still, so there is no baseline to "
                         "triangulate; use images taken while moving around the object")
    return tr


# --------------------------------------------------------------------------------------------
# reconstruction cores (arrays in, arrays out)
# --------------------------------------------------------------------------------------------

def factorization_cameras(uv, K, orthographic, known_scale=None):
    """Cameras and points from :func:`affine_factorization` and the metric upgrade.

    Parameters
    ----------
    uv : (F, N, 2) track matrix (pixels, NaN missing)
    K : (3, 3) intrinsics: principal point (and focal length for perspective cameras)
    orthographic : bool
        Return orthographic cameras (K[0, 0] = estimated pixels per unit); otherwise
        perspective cameras whose depth follows from the scale: ``t_z = f / s``.
    known_scale : float, optional
        Known pixels per metre of orthographic cameras (fixes the units of the shape).

    Returns
    -------
    candidates : list of (Rs (F, 3, 3), ts (F, 3), X (N, 3), scales (F,))
        The solution and its Necker reversal (the images cannot tell them apart under an
        affine camera; perspective effects or a bundle adjustment can).
    placed : (F,) bool
    rms : float
        Affine residual RMS per coordinate (pixels).
    """
    rec = affine_factorization(uv)
    Rs, s, a, S = affine_to_metric(rec, scale=known_scale if orthographic else None)
    placed = np.isfinite(s)
    out = []
    for R_, S_ in ((Rs, S), necker_reverse(Rs, S)):
        ts = np.full((len(R_), 3), np.nan)
        ts[:, :2] = (a - K[:2, 2]) / s[:, None]
        if orthographic:
            ext = np.nanmax(np.linalg.norm(S_, axis=1)) if np.isfinite(S_).any() else 1.0
            ts[:, 2] = 2.0 * ext
        else:
            ts[:, 2] = K[0, 0] / s
        out.append((R_, ts, S_, s))
    return out, placed, rec.rms


def sturm_triggs_cameras(uv, K, iterations=100, outlier_px=2.0, ba_every=3, progress=None,
                         cancelled=None, reasons=None):
    """Perspective factorization (Sturm-Triggs) of the largest complete block, upgraded to
    metric with the known intrinsics, then extended by resection (PnP) and intersection.

    Parameters
    ----------
    uv : (F, N, 2) track matrix (pixels, NaN missing)
    K : (3, 3) intrinsics
    outlier_px : float
        Block tracks whose projective fit misses by more than this (pixels) are dropped and
        the block factorized again.
    ba_every : int
        Short bundle adjustments while the block is extended (see ``grow_reconstruction``).

    Returns
    -------
    Rs : (F, 3, 3), ts : (F, 3), X : (N, 3), placed : (F,) bool
        NaN where a frame or track could not be placed.
    """
    uv = np.asarray(uv, dtype=np.float64)
    F, N, _ = uv.shape
    vis = np.all(np.isfinite(uv), axis=2)
    frames, pts = largest_complete_block(vis)
    block = uv[np.ix_(frames, pts)]
    xh = np.concatenate([block, np.ones(block.shape[:2] + (1,))], axis=2) @ np.linalg.inv(K).T
    keep = np.ones(len(pts), dtype=bool)
    for _ in range(4):      # tracks that slid spoil the rank-4 fit: drop them and fit again
        P, Xh, _ = sturm_triggs(xh[:, keep, :2], iterations)
        proj = np.einsum("fij,nj->fni", P, Xh)
        err = np.abs(proj[..., :2] / proj[..., 2:] - xh[:, keep, :2]).max(axis=(0, 2)) * K[0, 0]
        bad = err > max(outlier_px, 3.0 * np.median(err))
        if not bad.any() or keep.sum() - bad.sum() < 8:
            break
        keep[np.nonzero(keep)[0][bad]] = False
    Rb, tb, Xb = projective_to_metric(P, Xh)
    Rs = np.full((F, 3, 3), np.nan)
    ts = np.full((F, 3), np.nan)
    X = np.full((N, 3), np.nan)
    Rs[frames], ts[frames], X[pts[keep]] = Rb, tb, Xb
    placed = np.zeros(F, dtype=bool)
    placed[frames] = True
    grow_reconstruction(uv, K, Rs, ts, X, placed, ba_every=ba_every, min_angle_deg=1.0,
                        progress=progress, cancelled=cancelled, reasons=reasons)
    return Rs, ts, X, placed


def _twin_cost(cand, uv, K, placed, params, iterations=3):
    """Cost after a few perspective bundle-adjustment iterations from one Necker twin."""
    Rs, ts, X, _ = cand
    try:
        res = refine(np.nan_to_num(Rs), np.nan_to_num(ts), X, uv, K, placed, False, False, 1.0,
                     iterations)[0]
    except InputError:
        return np.inf
    return res.cost


def _observations(uv, placed, X):
    ok = np.isfinite(X[:, 0])
    vis = np.all(np.isfinite(uv), axis=2) & placed[:, None] & ok[None]
    keep = vis.sum(0) >= 2
    vis &= keep[None]
    pt, ci = np.nonzero(vis.T)
    return ci, pt, uv[ci, pt], keep


def refine(Rs, ts, X, uv, K, placed, refine_focal, refine_distortion, huber_px, max_iterations,
           progress=None, cancelled=None):
    """Full bundle adjustment of placed frames and triangulated tracks, with one round of
    outlier removal (observations off by more than ``max(3 px, 4 huber_px)``).

    Returns
    -------
    res : BundleResult over the placed cameras and the kept points
    cams : (C,) indices of the placed frames
    pts : (P,) indices of the kept tracks
    obs : (cam_idx, pt_idx, uv) of the final adjustment (indices into ``cams`` / ``pts``)
    """
    cams = np.nonzero(placed)[0]
    res = None
    for rnd in range(2):
        ci, pt, ob, keep = _observations(uv[cams], np.ones(len(cams), bool), X)
        pts = np.nonzero(keep)[0]
        remap = -np.ones(len(X), dtype=np.int64)
        remap[pts] = np.arange(len(pts))
        res = bundle_adjust(Rs[cams], ts[cams], X[pts], ci, remap[pt], ob, K,
                            refine_focal=refine_focal, refine_distortion=refine_distortion,
                            huber_px=huber_px, max_iterations=max_iterations,
                            fixed_cameras=(0,), progress=subrange(progress, rnd / 2,
                                                                  (rnd + 1) / 2),
                            cancelled=cancelled)
        Rs, ts = Rs.copy(), ts.copy()
        Rs[cams], ts[cams], X = res.Rs, res.ts, X.copy()
        X[pts] = res.points
        K = res.K[0]
        err = np.linalg.norm(res.residuals, axis=1)
        bad = err > max(3.0, 4.0 * huber_px)
        if rnd == 1 or not bad.any():
            return res, cams, pts, (ci, remap[pt], ob)
        uv = uv.copy()
        uv[cams[ci[bad]], pt[bad]] = np.nan
    return res, cams, pts, (ci, remap[pt], ob)


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------

def _result(capture, cams_true, Rs, ts, X, Ks, dist, orthographic, obs, point_err, extras,
            necker=None):
    """Align to the truth, build the CameraSet and its COLMAP writer.

    ``Rs, ts, Ks, dist`` are per placed camera (``cams_true`` the matching capture cameras),
    X the kept points, ``obs`` = (cam_idx, pt_idx, uv) into them. ``necker`` is the
    reflected twin (Rs, ts, X) of an orthographic solution."""
    R_true = np.array([c.R for c in cams_true])
    t_true = np.array([c.t for c in cams_true])
    align = bool(capture.meta.get("true_poses", True))
    scale = 1.0
    if orthographic:
        scale = float(np.mean([c.K[0, 0] for c in cams_true]) / np.mean(Ks[:, 0, 0]))
    chosen = "as recovered"
    if align:
        sim = similarity_to_truth(Rs, ts, R_true, t_true, orthographic, scale)
        if necker is not None:
            rot_a = pose_errors(Rs, ts, R_true, t_true, sim, orthographic)[0].mean()
            sim_b = similarity_to_truth(necker[0], necker[1], R_true, t_true, True, scale)
            rot_b = pose_errors(necker[0], necker[1], R_true, t_true, sim_b, True)[0].mean()
            if rot_b < rot_a:
                Rs, ts, X, sim = necker[0], necker[1], necker[2], sim_b
                chosen = "necker reversed"
        rot, cerr = pose_errors(Rs, ts, R_true, t_true, sim, orthographic)
    else:
        sim = {"scale": 1.0, "rotation": np.eye(3), "translation": np.zeros(3),
               "matrix": np.eye(4)}
        rot = cerr = None
    s, G, T = sim["scale"], sim["rotation"], sim["translation"]
    Rw, tw = transform_cameras(Rs, ts, s, G, T)
    Xw = s * X @ G.T + T
    cameras = []
    for i, ct in enumerate(cams_true):  # loop over cameras
        K = Ks[i].copy()
        if orthographic:
            K[:2, :2] = K[:2, :2] / s    # pixels per metre of the aligned world
        cameras.append(Camera(ct.name, ct.width, ct.height, K, Rw[i], tw[i],
                              "orthographic" if orthographic else "perspective",
                              {"k1": float(dist[i, 0]), "k2": float(dist[i, 1])}
                              if np.any(dist[i] != 0) else {}))
    centres_true = -np.einsum("fji,fj->fi", R_true, t_true)
    diameter = float(np.max(np.linalg.norm(centres_true[:, None] - centres_true[None], axis=2)))
    metrics = dict(extras.pop("metrics", {}))
    if rot is not None:
        metrics.update({"rotation_error_deg_max": float(rot.max()),
                        "rotation_error_deg_mean": float(rot.mean()),
                        "center_error_max_frac_diameter": float(cerr.max() / diameter),
                        "center_error_mean_frac_diameter": float(cerr.mean() / diameter),
                        "orbit_diameter_m": diameter, "solution": chosen})
    ci, pi, ob = obs
    sim_json = {"scale": float(s), "rotation": G.tolist(), "translation": T.tolist(),
                "matrix": sim["matrix"].tolist(),
                "maps": "world = scale * rotation @ reconstructed + translation"}

    def write_model(folder):
        """Write the COLMAP text model (aligned to the world) into ``folder``."""
        return write_colmap_model(folder, cameras, Xw, ci, pi, ob, dist=dist, errors=point_err)

    cloud = PointCloud(Xw, attributes={"reprojection_error": point_err.astype(np.float32)})
    if capture.meta.get("source") == "photos" and capture.meta.get("folder"):
        extras["images_dir"] = capture.meta["folder"]    # the photos, by camera (file) name
    return CameraSet(cameras, cloud, extras={"similarity": sim_json, "write_model": write_model,
                                             "metrics": metrics, **extras})


def reprojection_summary(err):
    """Reprojection-error figures of a model from its (M,) per-observation error norms (px).

    ``reprojection_error_mean_px`` is COLMAP's "mean reprojection error" (the mean over
    observations of the distance between the observed and the projected point);
    ``reprojection_error_rms_px`` the root mean square of the same distances;
    ``reprojection_rms_per_axis_px`` the RMS per image coordinate (the RMS over sqrt 2, the
    figure comparable with a per-axis noise level).
    """
    e = np.asarray(err, np.float64)
    if not len(e):
        return {"observations": 0}
    return {"reprojection_error_mean_px": float(e.mean()),
            "reprojection_error_rms_px": float(np.sqrt(np.mean(e * e))),
            "reprojection_error_median_px": float(np.median(e)),
            "reprojection_rms_per_axis_px": float(np.sqrt(np.mean(e * e) / 2)),
            "observations": int(len(e))}


def gross_outlier_threshold(err, floor_px=3.0, factor=4.0):
    """Largest reprojection error (px) an observation of a fitted model may keep:
    ``max(floor_px, factor x median)`` of the errors ``err``."""
    return max(float(floor_px), float(factor) * float(np.median(err))) if len(err) else floor_px


def _reject_outliers(Rs, ts, X, ci, pi, ob, K, retriangulate):
    """Drop the observations of a factorization model that miss by more than
    :func:`gross_outlier_threshold`, re-triangulate the points they belonged to (perspective
    cameras: ``retriangulate``) and drop points left with fewer than two views or still off.

    Returns
    -------
    X : (P', 3), (ci, pi, ob) re-indexed, e : per-observation errors, counts : dict
    """
    e = reprojection_errors(Rs, ts, X, ci, pi, ob, K)
    thr = gross_outlier_threshold(e)
    bad = e > thr
    n_bad = int(bad.sum())
    if not n_bad:
        return X, (ci, pi, ob), e, {"outlier_observations": 0, "outlier_points": 0,
                                    "outlier_threshold_px": thr}
    X = X.copy()
    hit = np.unique(pi[bad])
    ci, pi, ob = ci[~bad], pi[~bad], ob[~bad]
    if retriangulate and len(hit):
        sel = np.isin(pi, hit)
        col = np.searchsorted(hit, pi[sel])
        uvh = np.full((len(Rs), len(hit), 2), np.nan)
        uvh[ci[sel], col] = ob[sel]
        P = np.einsum("ij,fjk->fik", K, np.concatenate([Rs, ts[:, :, None]], axis=2))
        X[hit] = triangulate(P, uvh)
    e = reprojection_errors(Rs, ts, np.nan_to_num(X), ci, pi, ob, K)
    # a point whose remaining views disagree still, or seen once, goes
    off = np.zeros(len(X), bool)
    np.logical_or.at(off, pi, ~(e <= thr))
    off |= np.bincount(pi, minlength=len(X)) < 2
    keep = ~off
    remap = -np.ones(len(X), np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    sel = keep[pi]
    ci, pi, ob, e = ci[sel], remap[pi[sel]], ob[sel], e[sel]
    return X[keep], (ci, pi, ob), e, {"outlier_observations": n_bad,
                                      "outlier_points": int(off.sum()),
                                      "outlier_threshold_px": thr}


def _not_placed(cams, placed_idx, tracks, reasons):
    """``[{"image", "reason"}]`` for every frame the reconstruction left out."""
    vis = tracks.visibility()
    out = []
    for f in sorted(set(range(len(cams))) - {int(i) for i in placed_idx}):
        why = reasons.get(f) or (f"it has {int(vis[f].sum())} verified tracks; the "
                                 "reconstruction could not place it")
        out.append({"image": cams[f].name, "reason": why})
    return out


def _mean_by(idx, values, n):
    s = np.bincount(idx, weights=values, minlength=n)
    c = np.bincount(idx, minlength=n)
    return s / np.maximum(c, 1)


def _track_extras(tr):
    st = tr.stats
    return {"tracks": tr.uv, "track_stats": {
        "tracks": int(st["tracks"]), "mean_length": st["mean_length"],
        "median_length": st["median_length"], "lengths": st["lengths"].tolist(),
        "alive": st["alive"].tolist(), "born": st["born"].tolist(),
        "died": st["died"].tolist(),
        **{k: st[k] for k in ("klt", "links", "joined", "klt_steps_rejected",
                              "shared_observations_dropped") if k in st}}}


# --------------------------------------------------------------------------------------------
# run functions
# --------------------------------------------------------------------------------------------

def run_factorization(capture, params, progress=None, cancelled=None):
    """Track, factorize (Tomasi-Kanade with metric constraints), align to the truth."""
    cams = _sequence(capture)
    ortho, known = _camera_model(capture, cams)
    K = _initial_K(cams[0], known, params["focal_px"])
    tr = _track(capture, params, subrange(progress, 0.0, 0.7), cancelled,
                K if known and not ortho else None)
    check_cancelled(cancelled)
    model = params["camera_model"]
    if model == "auto":
        model = "affine" if ortho else "perspective"
    if model == "perspective":
        if ortho:
            raise InputError("the perspective (Sturm-Triggs) factorization needs a perspective "
                             "camera; use camera_model=affine on the orthographic rig")
        return _perspective_factorization(capture, cams, tr, K, known, progress, cancelled)
    cands, placed, arms = factorization_cameras(tr.uv, K, ortho,
                                                known_scale=K[0, 0] if known else None)
    report(progress, 0.9, "factorization done")
    if not ortho:   # the twin that perspective foreshortening prefers (a short adjustment)
        errs = [_twin_cost(c, tr.uv, K, placed, params) for c in cands]
        cands = [cands[int(np.argmin(errs))]]
    Rs, ts, X, s = cands[0]
    ok = np.isfinite(X[:, 0])
    idx = np.nonzero(placed)[0]
    uvp = tr.uv[idx][:, ok]
    ci, pi, ob, _ = _observations(uvp, np.ones(len(idx), bool), X[ok])
    Ks = np.repeat(K[None], len(idx), axis=0)
    Xk = X[ok]
    if ortho:
        Ks[:, 0, 0] = Ks[:, 1, 1] = s[idx]
        pred = np.einsum("fki,ni->fnk", Rs[idx][:, :2], Xk) + ts[idx][:, None, :2]
        pred = pred * s[idx][:, None, None] + K[:2, 2]
        e = np.linalg.norm(pred[ci, pi] - ob, axis=1)
        # gross outliers leave the model (the affine shape is kept: no re-intersection)
        thr = gross_outlier_threshold(e)
        bad = e > thr
        n_bad = int(bad.sum())
        ci, pi, ob, e = ci[~bad], pi[~bad], ob[~bad], e[~bad]
        keep = np.bincount(pi, minlength=len(Xk)) >= 2
        remap = -np.ones(len(Xk), np.int64)
        remap[keep] = np.arange(int(keep.sum()))
        sel = keep[pi]
        ci, pi, ob, e, Xk = ci[sel], remap[pi[sel]], ob[sel], e[sel], Xk[keep]
        counts = {"outlier_observations": n_bad, "outlier_points": int((~keep).sum()),
                  "outlier_threshold_px": thr}
    else:
        Xk, (ci, pi, ob), e, counts = _reject_outliers(Rs[idx], ts[idx], Xk, ci, pi, ob, K,
                                                       retriangulate=False)
    perr = _mean_by(pi, e, len(Xk))
    extras = {"metrics": {**reprojection_summary(e), **counts,
                          "affine_rms_px": arms, "frames_placed": int(placed.sum()),
                          "points": int(len(Xk)), **_factorization_focal(K, known, ortho,
                                                 capture.rig_params.get("focal_source")),
                          "images_not_placed": _not_placed(cams, idx, tr, {})},
              **_track_extras(tr)}
    necker = None
    if ortho:
        other = necker_reverse(Rs[idx], Xk)
        necker = (other[0], ts[idx], other[1])
    result = _result(capture, [cams[i] for i in idx], Rs[idx], ts[idx], Xk, Ks,
                     np.zeros((len(idx), 2)), ortho, (ci, pi, ob), perr, extras, necker)
    report(progress, 1.0, "done")
    return result


def _factorization_focal(K, known, orthographic, source=None):
    """The focal-length entries of a factorization's metrics (it does not estimate f)."""
    if orthographic:
        return {}
    if not known:
        how = "the start value: factorization does not estimate the focal length"
    elif source == "exif":
        how = "from EXIF, not refined by factorization"
    else:
        how = "given"
    return {"focal_px": float(K[0, 0]), "focal_px_start": float(K[0, 0]), "focal_source": how}


def _perspective_factorization(capture, cams, tr, K, known, progress, cancelled):
    reasons = {}
    Rs, ts, X, placed = sturm_triggs_cameras(tr.uv, K, progress=subrange(progress, 0.7, 0.95),
                                             cancelled=cancelled, reasons=reasons)
    idx = np.nonzero(placed)[0]
    ok = np.isfinite(X[:, 0])
    ci, pi, ob, keep = _observations(tr.uv[idx][:, ok], np.ones(len(idx), bool), X[ok])
    Xk = X[ok][keep]
    remap = -np.ones(int(ok.sum()), dtype=np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    pi = remap[pi]
    Xk, (ci, pi, ob), e, counts = _reject_outliers(Rs[idx], ts[idx], Xk, ci, pi, ob, K,
                                                   retriangulate=True)
    extras = {"metrics": {**reprojection_summary(e), **counts,
                          "frames_placed": int(len(idx)), "points": int(len(Xk)),
                          **_factorization_focal(K, known, False,
                                                 capture.rig_params.get("focal_source")),
                          "images_not_placed": _not_placed(cams, idx, tr, reasons)},
              **_track_extras(tr)}
    result = _result(capture, [cams[i] for i in idx], Rs[idx], ts[idx], Xk,
                     np.repeat(K[None], len(idx), axis=0), np.zeros((len(idx), 2)), False,
                     (ci, pi, ob), _mean_by(pi, e, len(Xk)), extras)
    report(progress, 1.0, "done")
    return result


def run_bundle_adjustment(capture, params, progress=None, cancelled=None):
    """Track, initialize (incremental two-view or factorization), bundle-adjust, align."""
    cams = _sequence(capture)
    ortho, known = _camera_model(capture, cams)
    if ortho:
        raise InputError("bundle_adjustment models perspective cameras; for the orthographic "
                         "orbit use the factorization method")
    K = _initial_K(cams[0], known, params["focal_px"])
    tr = _track(capture, params, subrange(progress, 0.0, 0.5), cancelled, K if known else None)
    focal_start = float(K[0, 0])
    focal_source = capture.rig_params.get("focal_source", "given" if known else "estimated")
    # a focal length read from EXIF is a good start, not a calibration: refine it
    refine_focal = bool(params["refine_focal"]) or not known or focal_source == "exif"
    reasons = {}
    if params["init"] == "factorization":
        cands, placed, _ = factorization_cameras(tr.uv, K, False)
        best = None
        for Rs, ts, X, _ in cands:          # keep the twin the perspective adjustment prefers
            Rs, ts = np.nan_to_num(Rs), np.nan_to_num(ts)
            try:
                res, c_, p_, _ = refine(Rs, ts, X, tr.uv, K, placed, refine_focal, False,
                                        params["huber_px"], 5)
            except InputError:
                continue
            if best is None or res.cost < best[0]:
                Xf = X.copy()
                Xf[p_] = res.points
                Rf, tf = Rs.copy(), ts.copy()
                Rf[c_], tf[c_] = res.Rs, res.ts
                best = (res.cost, Rf, tf, Xf, res.K[0])
        if best is None:
            raise InputError("the factorization gave no usable start for the adjustment; try "
                             "init=incremental")
        _, Rs, ts, X, K = best
    elif params["init"] == "sturm_triggs":
        Rs, ts, X, placed = sturm_triggs_cameras(tr.uv, K, progress=subrange(progress, 0.5, 0.7),
                                                 cancelled=cancelled, reasons=reasons)
    else:
        Rs, ts, X, placed = incremental_reconstruction(
            tr.uv, K, huber_px=params["huber_px"], progress=subrange(progress, 0.5, 0.7),
            cancelled=cancelled, reasons=reasons)
    check_cancelled(cancelled)
    refine_dist = bool(params["refine_distortion"])
    if refine_focal and refine_dist:
        # focal length and distortion trade off against each other: settle the focal length
        # of the pinhole model first, then add k1, k2 from there
        res, cidx, pidx, _ = refine(Rs, ts, X, tr.uv, K, placed, True, False, params["huber_px"],
                                    params["max_iterations"], subrange(progress, 0.7, 0.8),
                                    cancelled)
        Rs, ts, X = Rs.copy(), ts.copy(), X.copy()
        Rs[cidx], ts[cidx], X[pidx], K = res.Rs, res.ts, res.points, res.K[0]
    res, cidx, pidx, obs = refine(Rs, ts, X, tr.uv, K, placed, refine_focal, refine_dist,
                                  params["huber_px"], params["max_iterations"],
                                  subrange(progress, 0.8 if refine_focal and refine_dist else 0.7,
                                           0.95), cancelled)
    ci, pi, ob = obs
    e = np.linalg.norm(res.residuals, axis=1)
    perr = _mean_by(pi, e, len(pidx))
    extras = {"metrics": {**reprojection_summary(e), "cost": res.cost,
                          "iterations": res.iterations, "frames_placed": int(len(cidx)),
                          "points": int(len(pidx)), "focal_px": float(res.K[0, 0, 0]),
                          "focal_source": ("refined" if focal_source == "given" else
                                           focal_source) if refine_focal else "given",
                          "focal_px_start": focal_start,
                          "images_not_placed": _not_placed(cams, cidx, tr, reasons),
                          "k1": float(res.dist[0, 0]), "k2": float(res.dist[0, 1]),
                          "ba_seconds": res.seconds}, **_track_extras(tr)}
    result = _result(capture, [cams[i] for i in cidx], res.Rs, res.ts, res.points, res.K,
                     res.dist, False, obs, perr, extras)
    report(progress, 1.0, "done")
    return result
