"""``make demo`` / ``scanlab demo``: the main job on the built-in demo scene.

Builds the demo scene (a strongly textured object on a ground plane), captures it with each
rig that has methods, runs the methods, imports the results into the scene and writes
``report.html`` (inputs, results, error maps against the ground truth, a metrics table) and
``scene.blend``. Each family contributes one section function below.
"""

import os
import time

import numpy as np

from ..core import registry
from ..core.capture import Capture
from ..core.io.atomic import atomic_folder
from ..core.progress import report as _report, subrange
from ..core.errors import ScanLabError
from . import runner
from .report import colorize, error_image, normals_image, save_figure, splat, write_report

DEMO_ASSET = "demo"


def _stereo_section(folder, progress, quick):
    """Stereo rig on the demo object: every two-view method side by side."""
    from . import api
    from ..addon import assets, rigs, scene
    from ..addon.capture import capture_rig
    from ..addon.importers import import_result

    methods = [m for m in registry.methods(rig="stereo") if m.pair is not None]
    if quick:
        methods = [m for m in methods if m.name == "ssd"] or methods[:1]
    settings = api.rig_settings("stereo", resolution=(320, 240), samples=16)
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
        summary = runner.run_and_save(cap, m, m.resolve({}), out, sub, None,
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


def _result_picture(result, cap):
    """A picture of any result, seen from the capture's reference camera."""
    ref = cap.camera()
    if result.kind == "depth":
        return colorize(result.depth)
    if result.kind == "normals":
        return normals_image(result.normals, result.mask)
    if result.kind == "voxels":
        pc = result.surface_points()
        return splat(pc.points, ref, pc.colors)
    if result.kind == "cameras":
        return splat(result.points.points, ref, result.points.colors)
    return splat(result.points, ref, getattr(result, "colors", None))


def camera_paths_image(true_centres, recovered_centres, size=240, margin=12):
    """Two camera paths seen from above (world x right, y up): true wide green, recovered
    thin red on top.

    Parameters
    ----------
    true_centres, recovered_centres : (F, 3) float
        Camera centres (metres, world frame), in frame order; NaN rows are skipped.
    size, margin : int
        Square image edge and border (pixels).

    Returns
    -------
    (size, size, 3) float32 RGB image in [0, 1]
    """
    import cv2
    paths = [np.asarray(p, np.float64)[:, :2] for p in (true_centres, recovered_centres)]
    both = np.concatenate(paths)
    both = both[np.all(np.isfinite(both), axis=1)]
    canvas = np.full((size, size, 3), 255, np.uint8)
    if not len(both):
        return canvas.astype(np.float32) / 255
    lo, hi = both.min(axis=0), both.max(axis=0)
    scale = (size - 1 - 2 * margin) / max(float(np.max(hi - lo)), 1e-12)
    mid = (lo + hi) / 2
    # the true path wide and under the thin recovered one: both stay visible when they agree
    for xy, bgr, width in zip(paths, ((0, 160, 0), (0, 0, 220)), (4, 1)):
        xy = xy[np.all(np.isfinite(xy), axis=1)]
        px = np.stack([(size - 1) / 2 + (xy[:, 0] - mid[0]) * scale,
                       (size - 1) / 2 - (xy[:, 1] - mid[1]) * scale], axis=1)
        pts = np.round(px).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(canvas, [pts], False, bgr, width, cv2.LINE_AA)
        for p in pts[:, 0]:                                   # a dot per camera
            cv2.circle(canvas, (int(p[0]), int(p[1])), width + 1, bgr, -1, cv2.LINE_AA)
    return canvas[..., ::-1].astype(np.float32) / 255


def _normal_figures(folder, kind, name, result, cap):
    """A normal-map result's angular error against the ground truth (degrees, 0-10 on the
    turbo scale) and its albedo, when it has them."""
    from ..core.photometric import angular_error
    out = []
    ref = cap.camera()
    if cap.has_ground_truth(ref.name, "normals"):
        mask = cap.gt(ref.name, "mask") if cap.has_ground_truth(ref.name, "mask") else None
        err = angular_error(result.normals, cap.gt(ref.name, "normals"), mask)
        out.append((f"{name}: normal error, 0 (blue) to 10 deg (red), mean "
                    f"{np.nanmean(err):.2f} deg",
                    save_figure(folder, f"{kind}_{name}_error", colorize(err, 0.0, 10.0))))
    if result.albedo is not None:
        out.append((f"{name}: albedo", save_figure(
            folder, f"{kind}_{name}_albedo", np.nan_to_num(result.albedo), linear=True)))
    return out


def _rig_section(folder, progress, quick, kind, asset, settings, title, text, methods=None,
                 key=None):
    """Capture ``asset`` with a rig of ``kind`` and run every method that fits it (or the
    ``methods`` named: names or ``(name, parameters)`` pairs); ``key`` names the section's
    folder and pictures (default: the rig kind)."""
    from . import api
    from ..addon import scene, rigs, assets
    from ..addon.capture import capture_rig

    runs = [(m, {}) if isinstance(m, str) else m
            for m in (methods or [m.name for m in registry.methods(rig=kind)])]
    names = [name for name, _ in runs]
    key = key or kind
    scene.reset_scene()
    target = assets.build_asset(asset)
    root = rigs.add_rig(kind, target, **api.rig_settings(kind, settings=settings))
    t0 = time.perf_counter()
    cap_dir = os.path.join(folder, key, "capture")
    capture_rig(root, cap_dir, progress=subrange(progress, 0.0, 0.5))
    t_capture = time.perf_counter() - t0
    cap = Capture.load(cap_dir)
    figures = [(f"{kind}: a captured frame ({len(cap.frames)} frames)",
                save_figure(folder, f"{key}_frame", cap.image(0), linear=True))]
    rows = []
    for i, (name, given) in enumerate(runs):
        m = registry.get(name)
        sub = subrange(progress, 0.5 + 0.5 * i / len(names), 0.5 + 0.5 * (i + 1) / len(names))
        out = os.path.join(folder, key, name)
        os.makedirs(out, exist_ok=True)
        try:
            summary = runner.run_and_save(cap, m, m.resolve(given), out, sub, None,
                                        {"capture_s": round(t_capture, 3)})
        except ScanLabError as err:
            rows.append({"method": name, "result": f"not run: {err}"})
            continue
        res, met = summary["result"], summary["metrics"]
        figures.append((f"{name}", save_figure(folder, f"{key}_{name}", _result_picture(res, cap))))
        if res.kind == "normals":
            figures += _normal_figures(folder, key, name, res, cap)
        if res.kind == "cameras" and cap.meta.get("true_poses", True):
            by_name = {c.name: c for c in cap.cameras}
            figures.append((f"{name}: camera paths from above (green true, red recovered)",
                            save_figure(folder, f"{key}_{name}_paths", camera_paths_image(
                                [by_name[c.name].center for c in res.cameras],
                                [c.center for c in res.cameras]))))
        if res.kind == "cameras" and res.extras.get("tracks") is not None and \
                not any(f[0].startswith("tracks") for f in figures):   # once per section
            from ..core.sfm.tracking import track_plot_image
            every = max(1, len(cap.frames) // 12)
            figures.append((f"tracks, sampled every {every} frames (red: long-lived)",
                            save_figure(folder, f"{key}_{name}_tracks", track_plot_image(
                                res.extras["tracks"], cap.cameras[0].width,
                                cap.cameras[0].height, every, cap.image(0)))))
        surf = met.get("surface", {})
        row = {"method": name, "result": res.kind,
               "accuracy (% diag)": 100 * surf.get("accuracy_rel", float("nan")),
               "completeness at 1 % (%)": 100 * surf.get("completeness", float("nan"))}
        if "normals" in met:
            row["mean normal error (deg)"] = met["normals"]["mean_angle_deg"]
        if "cameras" in met:
            cm = met["cameras"]
            row["frames placed"] = f"{cm.get('frames_placed', '?')} of {len(cap.cameras)}"
            row["rotation error, mean (deg)"] = cm.get("rotation_error_deg_mean", float("nan"))
            row["centre error, mean (% orbit)"] = 100 * cm.get("center_error_mean_frac_diameter",
                                                               float("nan"))
        row["time (s)"] = met["timings"]["reconstruction_s"]
        rows.append(row)
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    rows = [{k: r.get(k, "") for k in keys} for r in rows]
    text = f"{text} Capture: {len(cap.frames)} frames in {t_capture:.1f} s."
    return {"title": title, "text": text, "figures": figures, "table": rows}


def _turned_camera(cam, center, angle_deg):
    """``cam`` turned by ``angle_deg`` about the vertical axis through ``center`` (a view the
    capture did not have)."""
    from ..core.camera import Camera
    a = np.radians(angle_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    c = np.asarray(center, np.float64)
    # x_cam = R (Rz^T (X - c) + c) + t
    return Camera(f"{cam.name}_turned", cam.width, cam.height, cam.K, cam.R @ Rz.T,
                  cam.t + cam.R @ (c - Rz.T @ c))


def _surface_section(folder, progress, quick):
    """``scan --fuse poisson --texture``: a time-of-flight camera turned through four
    positions around the demo object, fused into one watertight mesh and textured."""
    from . import api
    from ..core.surface import render_textured
    t0 = time.perf_counter()
    out = os.path.join(folder, "surface")
    summary = api.scan(DEMO_ASSET, rig="tof", method="tof", out=out, resolution=(160, 120),
                       samples=4, fuse="poisson", views=4, texture=True, texture_size=512,
                       fuse_params={"depth": 6}, save_blend=False, progress=progress)
    seconds = time.perf_counter() - t0
    fused = summary["metrics"]["fused"]
    mesh, tex = summary["fused"]["mesh"], summary["fused"]["texture"]
    cap = Capture.load(os.path.join(out, "capture"))
    cam = cap.camera()
    from ..core.surface import colour_views
    original = colour_views(cap)[1][0]
    seen, _ = render_textured(mesh, tex, cam)
    centre = 0.5 * (cap.bounds[0] + cap.bounds[1])
    novel, _ = render_textured(mesh, tex, _turned_camera(cam, centre, 45.0))
    # one display gain for the three pictures (the time-of-flight emitter lights dimly)
    mask = cap.gt(cam.name, "mask") if cap.has_ground_truth(cam.name, "mask") else \
        np.ones(original.shape[:2], bool)
    gain = 0.8 / max(float(np.percentile(original[mask], 99)), 1e-6)
    figures = [("original: the first view's image", save_figure(
                    folder, "surface_original", gain * original, linear=True)),
               ("fused, textured model from the same camera", save_figure(
                   folder, "surface_textured", gain * seen, linear=True)),
               ("the model from a camera between the views (45 degrees)", save_figure(
                   folder, "surface_textured_novel", gain * novel, linear=True))]
    surf = fused.get("surface", {})
    row = {"fusion": f"poisson of {fused['views']} tof views", "vertices": fused["vertices"],
           "watertight": fused["watertight"],
           "accuracy (% diag)": 100 * surf.get("accuracy_rel", float("nan")),
           "completeness at 1 % (%)": 100 * surf.get("completeness", float("nan")),
           "texture PSNR, sRGB (dB)": fused["texture"]["psnr_db_mean"],
           "texture PSNR, linear / peak (dB)": fused["texture"]["psnr_linear_peak_db_mean"],
           "time (s)": round(seconds, 1)}
    text = ("scan --fuse poisson --texture: the time-of-flight rig turned through 4 positions "
            "about the demo object, the depth maps fused by screened Poisson (depth 6) into one "
            "watertight mesh, unwrapped by xatlas and textured from the 4 captured images "
            "(z-buffer visibility, view-angle weights). PSNR: the textured mesh re-rendered "
            "from each capture camera against its image, over the object, on sRGB values (and "
            "on linear values with the brightest object pixel as the peak). Pictures "
            "brightened by one common gain.")
    return {"title": "Surfaces: fused, textured model", "text": text, "figures": figures,
            "table": [row]}


#: (rig kind, asset, rig settings, title, text[, method names]) of the sections after stereo;
#: a section runs when its rig has a Blender builder and methods (only the named ones, if
#: given and registered).
RIG_SECTIONS = [
    ("turntable", "cup", {"views": 12, "elevation_deg": 20.0, "second_ring": True,
                          "second_elevation_deg": 70.0, "resolution_x": 160,
                          "resolution_y": 120, "samples": 8},
     "Volumetric multi-view: turntable", "A textured cup on a turntable, 12 angles seen from "
     "two elevations (20 and 70 degrees, so the inside is seen): the visual hull keeps the "
     "cup's inside filled, Seitz-Dyer voxel colouring (all cameras above the cup) carves it.",
     ("visual_hull", "voxel_coloring")),
    ("ring", "cup", {"views": 10, "rings": 6, "elevation_deg": -45.0,
                     "second_elevation_deg": 80.0, "resolution_x": 128, "resolution_y": 96,
                     "samples": 16},
     "Volumetric multi-view: space carving", "The cup seen by 60 cameras on 6 rings from -45 "
     "to 80 degrees, so that every part of its surface, the inside too, is seen by at least 3 "
     "cameras within 75 degrees of its normal; Kutulakos-Seitz space carving (six plane sweeps "
     "a pass and a check with every camera, 80 voxels along the longest side) against the "
     "visual hull of the same cameras.",
     ("visual_hull", ("space_carving", {"resolution": 80}))),
    ("ring", DEMO_ASSET, {"views": 24, "resolution_x": 160, "resolution_y": 120, "samples": 8},
     "Multi-view stereo: plane sweep and patches", "24 cameras on a ring at 30 degrees around "
     "the demo object; a plane sweep per camera (best half of the views), the depth maps fused "
     "into one oriented point cloud; Furukawa-Ponce patches (pmvs) grown from matched features "
     "into the empty image cells. One ring does not see the object's underside.",
     ("plane_sweep", "pmvs")),
    ("stereo_array", DEMO_ASSET, {"cameras": 5, "resolution_x": 200, "resolution_y": 150,
                                  "samples": 8},
     "Multi-view stereo: multi-baseline", "Five parallel cameras on a line with equal "
     "baselines; Okutomi-Kanade SSD summed over the baselines in inverse depth, depth of the "
     "leftmost (reference) camera.", ("multibaseline",)),
    ("light_dome", "suzanne", {"resolution_x": 200, "resolution_y": 150, "samples": 4,
                               "reference_spheres": True},
     "Photometric methods: light dome", "One camera, a dome of 12 distant lights, a chrome "
     "sphere and a diffuse reference sphere in view."),
    ("helmholtz", "sphere", {"resolution_x": 128, "resolution_y": 128, "samples": 1,
                             "material": "glossy"},
     "Photometric methods: Helmholtz stereo", "Six cameras, each with a point light at its "
     "centre, in 7 reciprocal pairs; a glossy sphere (material=glossy)."),
    ("structured_light", "sphere", {"resolution_x": 200, "resolution_y": 150, "samples": 8},
     "Active: structured light", "A projector (a spot light with an image texture) shows Gray "
     "codes and phase-shifted sinusoids; one camera."),
    ("laser_sheet", "sphere", {"resolution_x": 200, "resolution_y": 150, "steps": 40},
     "Active: laser sheet", "A laser plane swept across the object, one camera."),
    ("shadow", "sphere", {"resolution_x": 160, "resolution_y": 120, "samples": 16, "steps": 100},
     "Active: shadow scanning", "A desk lamp and a stick whose shadow sweeps the object "
     "(Bouguet and Perona)."),
    ("tof", "sphere", {"resolution_x": 160, "resolution_y": 120, "samples": 4},
     "Active: time of flight", "A time-of-flight camera with 20 ps timing jitter."),
    ("spacetime", "sphere", {"resolution_x": 160, "resolution_y": 120, "samples": 8},
     "Active: spacetime stereo", "Two cameras and a projector showing random patterns."),
    ("orbit", DEMO_ASSET, {"frames": 24, "resolution_x": 200, "resolution_y": 150, "samples": 8},
     "Structure from motion: orbit", "One camera orbiting the demo scene; the true poses are "
     "ground truth only."),
]


def _sections():
    from ..addon import rigs
    out = [_stereo_section]
    buildable = set(rigs.builder_kinds())
    registered = {m.name for m in registry.methods()}
    kinds = [section[0] for section in RIG_SECTIONS]
    for kind, asset, settings, title, text, *only in RIG_SECTIONS:
        names = [n for n in (only[0] if only else ())
                 if (n if isinstance(n, str) else n[0]) in registered]
        # a rig kind in two sections: each gets its own folder and pictures
        key = kind if kinds.count(kind) == 1 else f"{kind}_{asset}"
        if kind in buildable and registry.methods(rig=kind) and (names or not only):
            declared = {p.name for p in registry.rig(kind)["params"]}
            kept = {k: v for k, v in settings.items() if k in declared}
            out.append(lambda folder, progress, quick, a=(kind, asset, kept, title, text),
                       m=names or None, k=key: _rig_section(folder, progress, quick, *a,
                                                            methods=m, key=k))
    if "tof" in buildable and "tof" in {m.name for m in registry.methods(rig="tof")}:
        out.append(_surface_section)
    return out


def run_demo(out="out/demo", overwrite=False, quick=False, progress=None):
    """Run the demo and write ``out/report.html`` and ``out/scene.blend``; returns the report path."""
    from .api import write_blend
    from ..addon import scene  # noqa: F401 - start Blender before the output folder exists
    t0 = time.perf_counter()
    with atomic_folder(out, overwrite=overwrite, what="demo folder") as tmp:
        sections = []
        fns = _sections() if not quick else [_stereo_section]
        for i, fn in enumerate(fns):
            sections.append(fn(tmp, subrange(progress, i / len(fns), (i + 1) / len(fns)), quick))
            if i == 0:  # the main job's scene: the stereo rig and its imported result
                write_blend(os.path.join(tmp, "scene.blend"))
        write_report(os.path.join(tmp, "report.html"), "ScanLab demo", sections,
                     intro=f"The built-in demo scene captured and reconstructed by ScanLab in "
                           f"{time.perf_counter() - t0:.0f} s on this machine. Ground truth "
                           "comes from the renderer, so every result carries its accuracy.")
    _report(progress, 1.0, "demo done")
    return os.path.join(os.path.abspath(out), "report.html")
