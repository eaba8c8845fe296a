"""The one way a job runs: a method on a capture, its files saved atomically, its metrics
against the ground truth, the fused or textured mesh, the summary.

The command line and the Python API (:mod:`.api`), the Blender operators (from their worker
thread: nothing here touches Blender data), the demo and batch all run a reconstruction through
:func:`reconstruct_capture` or, inside a folder they already write atomically,
:func:`run_and_save` and :func:`fuse_and_save`. What a job writes::

    result.ply                  the object's surface (world coordinates)
    depth.pfm, disparity.pfm    image-based methods; voxels.npz, normals.exr, sparse/ ...
    disparity.png, depth_error.png, normals.png, dsi.npz, dsi_row.png   pictures
    metrics.json                method, rig, parameters, timings, accuracy (and "fused")
    mesh.ply, mesh.obj, mesh_texture.png   with fusion / texture
"""

import json
import os
import time

import numpy as np

from ..core.errors import ScanLabError
from ..core.io.atomic import atomic_folder
from ..core.signals import interruption_point

__all__ = ["reconstruct_capture", "run_and_save", "fuse_and_save", "save_result",
           "evaluate_result", "write_metrics", "json_default"]


def reconstruct_capture(cap, m, values, out, options=None, overwrite=False, progress=None,
                        cancelled=None, what="output folder", **folder_options):
    """Run a method on a capture, save everything into ``out`` atomically, fuse if asked.

    Parameters
    ----------
    cap, m, values
        As for :func:`run_and_save`: the capture, the method and its resolved parameters.
    out : str or None
        The output folder, written as a temporary folder renamed when complete (an existing
        one is replaced only with ``overwrite``); None keeps everything in memory.
    options : dict, optional
        Fusion / texture (:func:`scanlab.jobs.fused_scan.resolve_options`); None: neither.
    what : str
        What ``out`` is, for messages ("output folder", "result folder").
    **folder_options
        Passed to :func:`core.io.atomic.atomic_folder`.

    Returns
    -------
    dict
        ``result``, ``metrics``, ``files`` (names written), ``out`` (absolute, or None); with
        ``options`` also ``fused`` (``mesh``, ``texture``) and ``metrics["fused"]``.
    """
    if out is None:
        summary = _run_into(None, cap, m, values, options, progress, cancelled)
    else:
        with atomic_folder(out, overwrite=overwrite, what=what, **folder_options) as tmp:
            summary = _run_into(tmp, cap, m, values, options, progress, cancelled)
    summary["out"] = os.path.abspath(out) if out is not None else None
    return summary


def _run_into(folder, cap, m, values, options, progress, cancelled):
    if options is None:
        return run_and_save(cap, m, values, folder, progress, cancelled)
    from ..core.progress import subrange
    summary = run_and_save(cap, m, values, folder, subrange(progress, 0.0, 0.6), cancelled)
    return fuse_and_save(folder, summary, [(cap, summary)], options,
                         subrange(progress, 0.6, 1.0), cancelled)


def run_and_save(cap, m, values, folder, progress=None, cancelled=None, extra_timings=None):
    """Run a method on a capture and write its files, pictures and ``metrics.json``.

    Parameters
    ----------
    cap : Capture
    m : registry.Method
        The method (it must fit ``cap.rig``).
    values : dict
        Its resolved parameters (``m.resolve``).
    folder : str or None
        An existing folder to write into (the temporary folder of an atomic output); None
        writes nothing (the result and its metrics stay in memory).
    progress, cancelled : callable, optional
        As for every method.
    extra_timings : dict, optional
        More ``timings`` entries for ``metrics.json`` (``capture_s``).

    Returns
    -------
    dict
        ``result``, ``metrics`` (as ``metrics.json``), ``files`` (names written).
    """
    t0 = time.perf_counter()
    result = m.run(cap, values, progress=progress, cancelled=cancelled)
    seconds = time.perf_counter() - t0
    files = []
    if folder is not None:
        files = save_result(result, folder)
        interruption_point("result-saved")  # tests: a stop signal with files in the partial folder
        files += save_previews(result, cap, folder)
    metrics = {"method": m.name, "rig": cap.rig, "params": values,
               "timings": {"reconstruction_s": round(seconds, 3), **(extra_timings or {})}}
    metrics.update(evaluate_result(result, cap))
    predicted = (cap.meta.get("coverage") or {}).get(m.name)
    if predicted:
        metrics["coverage_predicted"] = predicted
    from ..core.metrics import trust
    metrics["trust"] = trust(metrics, frames=len(cap.frames) if m.family == "sfm" else None)
    if folder is not None:
        write_metrics(folder, metrics)
        files.append("metrics.json")
    return {"result": result, "metrics": metrics, "files": files}


def write_metrics(folder, metrics):
    """``folder/metrics.json`` (numpy values as plain numbers and lists)."""
    with open(os.path.join(folder, "metrics.json"), "w", encoding="utf-8") as f:
        json.dump(metrics, f, indent=1, default=json_default)


def json_default(o):
    """``json.dump``'s ``default`` for metrics: numpy scalars and arrays as numbers, lists."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def save_previews(result, cap, folder):
    """PNG pictures beside the data files: disparity, depth error against the ground truth,
    a DSI slice, normal map. Returns the names written."""
    from .report import colorize, error_image, normals_image
    from ..core.io.images import write_png
    written = []
    if result.kind == "depth":
        if result.disparity is not None:
            write_png(os.path.join(folder, "disparity.png"), colorize(result.disparity))
            written.append("disparity.png")
        cam = result.camera
        if cap.has_ground_truth(cam.name, "depth") and cap.diagonal:
            gt = cap.gt(cam.name, "depth")
            known = np.isfinite(gt) & (result.mask if result.mask is not None else True)
            err = np.abs(result.depth - gt)
            write_png(os.path.join(folder, "depth_error.png"),
                      error_image(err, 0.01 * cap.diagonal / 4, known))
            written.append("depth_error.png")
        dsi = result.extras.get("dsi")
        if dsi is not None:
            from ..core.stereo.postprocess import dsi_slice, save_dsi
            save_dsi(os.path.join(folder, "dsi.npz"), dsi,
                     int(result.extras.get("min_disparity", 0)))
            write_png(os.path.join(folder, "dsi_row.png"), colorize(dsi_slice(dsi, row=dsi.shape[0] // 2)))
            written += ["dsi.npz", "dsi_row.png"]
    elif result.kind == "normals":
        write_png(os.path.join(folder, "normals.png"), normals_image(result.normals, result.mask))
        written.append("normals.png")
    return written


def save_result(result, folder):
    """Write a result's files into ``folder``; returns the names written.

    ``result.ply`` is always the object's surface: the depth mesh (no triangles across depth
    jumps, background removed by the object mask), the surface voxels, the points or the mesh.
    """
    kind = result.kind
    files = []
    if kind == "depth":
        result.save(folder)
        files += ["depth.pfm"] + (["disparity.pfm"] if result.disparity is not None else [])
        result.to_mesh().save(os.path.join(folder, "result.ply"))
    elif kind == "voxels":
        result.save(os.path.join(folder, "voxels.npz"))
        files.append("voxels.npz")
        mesh = result.extras.get("mesh")
        (mesh if mesh is not None else result.surface_points()).save(
            os.path.join(folder, "result.ply"))
    elif kind == "normals":
        result.save(folder)
        files += ["normals.exr"] + (["albedo.exr"] if result.albedo is not None else []) + \
            (["depth.pfm"] if result.depth is not None else [])
        surface = result.extras.get("mesh") or result.extras.get("points")
        if surface is not None:
            surface.save(os.path.join(folder, "result.ply"))
    elif kind in ("points", "mesh"):
        result.save(os.path.join(folder, "result.ply"))
    elif kind == "cameras":
        result.points.save(os.path.join(folder, "result.ply"))
        writer = result.extras.get("write_model")
        if writer is not None:
            writer(os.path.join(folder, "sparse"))
            files.append("sparse")
    else:
        raise ScanLabError(f"cannot save a result of kind {kind!r}")
    if os.path.exists(os.path.join(folder, "result.ply")):
        files.append("result.ply")
    return files


def evaluate_result(result, cap):
    """Accuracy of a result against the capture's ground truth (empty when there is none)."""
    from ..core.metrics import accuracy_completeness
    out = {}
    diag = cap.diagonal
    surface = cap.surface_points()
    pts = None
    if result.kind == "depth":
        pts = result.to_points().points
        cam = result.camera
        if "min_disparity" in result.extras:   # two-view stereo: the range searched, resampled?
            out["stereo"] = {"rectified": bool(result.extras.get("rectified")),
                             "min_disparity": int(result.extras["min_disparity"]),
                             "max_disparity": int(result.extras["max_disparity"])}
        if cap.has_ground_truth(cam.name, "depth"):
            gt = cap.gt(cam.name, "depth")
            valid = np.isfinite(gt)
            if result.mask is not None:
                valid &= result.mask
            est = result.depth
            have = valid & np.isfinite(est)
            err = np.abs(est[have] - gt[have])
            out["depth"] = {
                "pixels": int(valid.sum()),
                "coverage": float(have.sum() / max(1, valid.sum())),
                "median_abs_error_m": float(np.median(err)) if err.size else None,
                "within_1pct_diag": float(np.mean(err <= 0.01 * diag)) if err.size and diag else None,
            }
    elif result.kind == "voxels":
        pts = result.surface_points().points
    elif result.kind in ("points", "mesh"):
        pts = result.points
        if "stats" in getattr(result, "extras", {}):  # counts and speed (pmvs: patches/s)
            out["stats"] = result.extras["stats"]
    elif result.kind == "cameras":
        pts = result.points.points
        # the similarity that maps the reconstruction onto the world, and pose errors
        for key in ("similarity", "metrics"):
            if key in result.extras:
                out["cameras" if key == "metrics" else key] = result.extras[key]
    elif result.kind == "normals":
        cam = result.camera
        if cap.has_ground_truth(cam.name, "normals"):
            gt = cap.gt(cam.name, "normals")
            mask = result.mask if result.mask is not None else np.linalg.norm(gt, axis=2) > 0.5
            if cap.has_ground_truth(cam.name, "mask"):
                mask = mask & cap.gt(cam.name, "mask")
            dots = np.clip(np.sum(result.normals[mask] * gt[mask], axis=1), -1, 1)
            ang = np.degrees(np.arccos(dots))
            out["normals"] = {"mean_angle_deg": float(ang.mean()) if ang.size else None,
                              "median_angle_deg": float(np.median(ang)) if ang.size else None}
        surf = result.extras.get("mesh") or result.extras.get("points")
        if surf is not None:
            pts = surf.points
    if pts is not None and surface is not None and diag and len(pts):
        out["surface"] = accuracy_completeness(pts, surface, diag,
                                               surface_normals=cap.surface_normals())
    return out


def fuse_and_save(folder, summary, views, options, progress=None, cancelled=None):
    """Fuse / texture the views' results, write the mesh files into ``folder`` and add the
    ``fused`` section to ``folder/metrics.json`` and to ``summary`` (updated in place).

    Parameters
    ----------
    folder : str or None
        Where :func:`run_and_save` wrote view 0 (None: nothing is written).
    summary : dict
        View 0's summary (:func:`run_and_save`).
    options : dict
        :func:`scanlab.jobs.fused_scan.resolve_options`.
    views : list of (Capture, dict)
        Every view's capture and summary, view 0 first.

    Returns
    -------
    dict
        ``summary`` with ``fused`` (``mesh``, ``texture``) and the new files.
    """
    from ..core.surface import fuse_scans, write_textured
    caps = [c for c, _ in views]
    results = [s["result"] for _, s in views]
    noise_report = None
    if options.get("pose_noise"):
        from ..core.progress import subrange
        from .fused_scan import register_noisy_views
        results, caps, noise_report = register_noisy_views(
            results, caps, options["pose_noise"], subrange(progress, 0.0, 0.3), cancelled)
        progress = subrange(progress, 0.3, 1.0)
    mesh, tex, met = fuse_scans(results, caps, method=options["fuse"],
                                texture=options["texture"], texture_size=options["texture_size"],
                                progress=progress, cancelled=cancelled, **options["params"])
    met["params"] = dict(options["params"])
    if noise_report is not None:
        met["pose_noise"] = noise_report
    met["files"] = write_textured(folder, mesh, tex) if folder is not None else []
    if len(views) > 1:
        met["view_folders"] = [f"view_{k:02d}" for k in range(1, len(views))]
    summary["metrics"]["fused"] = met
    if folder is not None:
        write_metrics(folder, summary["metrics"])
    summary["files"] += met["files"] + met.get("view_folders", [])
    summary["fused"] = {"mesh": mesh, "texture": tex}
    return summary
