"""``make demo`` / ``scanlab demo``: the main job on the built-in demo scene.

Builds the demo scene (a strongly textured object on a ground plane), captures it with each
rig that has methods, runs the methods, imports the results into the scene and writes
``report.html`` (inputs, results, error maps against the ground truth, a metrics table) and
``scene.blend``. Each family contributes one section function below.
"""

import os
import time

import numpy as np

from .core import registry
from .core.capture import Capture
from .core.io.atomic import atomic_folder
from .core.progress import report as _report, subrange
from .report import colorize, error_image, save_figure, write_report

DEMO_ASSET = "demo"


def _stereo_section(folder, progress, quick):
    """Stereo rig on the demo object: every two-view method side by side."""
    from . import api
    from .addon import scene, rigs, assets  # scene first: it imports bpy, which bmesh needs
    from .addon.capture import capture_rig
    from .addon.importers import import_result

    methods = [m for m in registry.methods(rig="stereo") if m.pair is not None]
    if quick:
        methods = [m for m in methods if m.name == "ssd"] or methods[:1]
    settings = api._rig_settings("stereo", resolution=(320, 240), samples=16)
    scene.reset_scene()
    target = assets.build_asset(DEMO_ASSET)
    root = rigs.add_rig("stereo", target, **settings)
    t0 = time.perf_counter()
    cap_dir = os.path.join(folder, "stereo", "capture")
    capture_rig(root, cap_dir, progress=subrange(progress, 0.0, 0.3))
    t_capture = time.perf_counter() - t0
    cap = Capture.load(cap_dir)
    left = cap.camera("left")
    right = cap.camera("right")
    baseline = float(np.linalg.norm(left.center - right.center))
    fx = float(left.K[0, 0])
    gt_depth = cap.gt("left", "depth")
    mask = cap.gt("left", "mask") if cap.has_ground_truth("left", "mask") else np.isfinite(gt_depth)
    gt_disp = fx * baseline / gt_depth
    known = mask & np.isfinite(gt_disp)
    lo, hi = np.nanpercentile(gt_disp[known], [1, 99]) if known.any() else (0, 1)
    left_img = cap.image(cap.frames_of("left")[0])
    figures = [("left image", save_figure(folder, "stereo_left", left_img, linear=True)),
               ("ground-truth disparity", save_figure(folder, "stereo_gt",
                                                      colorize(np.where(known, gt_disp, np.nan), lo, hi)))]
    rows = []
    best = None
    for i, m in enumerate(methods):
        sub = subrange(progress, 0.3 + 0.6 * i / len(methods), 0.3 + 0.6 * (i + 1) / len(methods))
        _report(sub, 0.0, f"stereo: {m.name}")
        out = os.path.join(folder, "stereo", m.name)
        os.makedirs(out, exist_ok=True)
        summary = api._run_and_save(cap, m, m.resolve({}), out, sub, None,
                                    {"capture_s": round(t_capture, 3)})
        res = summary["result"]
        with np.errstate(divide="ignore", invalid="ignore"):
            disp = fx * baseline / res.depth
        err = np.abs(disp - gt_disp)
        bad1 = float(np.mean(~(err[known] <= 1.0))) if known.any() else float("nan")
        figures.append((f"{m.name}: disparity", save_figure(
            folder, f"stereo_{m.name}_disp", colorize(np.where(mask, disp, np.nan), lo, hi))))
        figures.append((f"{m.name}: error (green < 1 px, red >= 4 px)", save_figure(
            folder, f"stereo_{m.name}_error", error_image(err, 1.0, known))))
        surf = summary["metrics"].get("surface", {})
        row = {"method": m.name,
               "bad 1 px (object) %": 100 * bad1,
               "accuracy (% diag)": 100 * surf.get("accuracy_rel", float("nan")),
               "completeness at 1 % (%)": 100 * surf.get("completeness", float("nan")),
               "points": surf.get("points", 0),
               "time (s)": summary["metrics"]["timings"]["reconstruction_s"]}
        rows.append(row)
        if best is None or bad1 < best[0]:
            best = (bad1, m.name, res)
    if best is not None:
        import_result(best[2], f"{best[1]} stereo scan", capture=cap)
    text = (f"Stereo rig: {left.width}x{left.height} px, baseline {baseline:.3f} m, "
            f"capture {t_capture:.1f} s (Cycles, {settings['samples']} samples). Bad pixels are "
            "counted over the object mask; a pixel without an estimate counts as bad. Accuracy: "
            "distance within which 90 % of the result points lie from the true surface, as a "
            "fraction of the object's bounding-box diagonal.")
    return {"title": "Two-view stereo", "text": text, "figures": figures, "table": rows}


SECTIONS = [_stereo_section]


def run_demo(out="out/demo", overwrite=False, quick=False, progress=None):
    """Run the demo and write ``out/report.html`` and ``out/scene.blend``; returns the report path."""
    from .api import _save_blend
    t0 = time.perf_counter()
    with atomic_folder(out, overwrite=overwrite, what="demo folder") as tmp:
        sections = []
        for i, fn in enumerate(SECTIONS):
            sections.append(fn(tmp, subrange(progress, i / len(SECTIONS), (i + 1) / len(SECTIONS)), quick))
        _save_blend(os.path.join(tmp, "scene.blend"))
        write_report(os.path.join(tmp, "report.html"), "ScanLab demo", sections,
                     intro=f"The built-in demo scene captured and reconstructed by ScanLab in "
                           f"{time.perf_counter() - t0:.0f} s on this machine. Ground truth "
                           "comes from the renderer, so every result carries its accuracy.")
    _report(progress, 1.0, "demo done")
    return os.path.join(os.path.abspath(out), "report.html")
