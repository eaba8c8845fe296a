"""The Python API: the same jobs as the ``scanlab`` command, as functions.

``stereo`` needs only numpy images. ``capture`` and ``scan`` drive Blender through the ``bpy``
module (imported on first use); ``reconstruct`` reads a capture folder written by Blender, by
hand, or by a loader for real photographs.
"""

import os
import time
from collections.abc import Mapping

import numpy as np

from ..core import memory, registry
from ..core.capture import Capture
from ..core.errors import InputError, RegistryError
from ..core.io.atomic import atomic_folder, check_output
from ..core.signals import interruption_point
from .runner import (evaluate_result, fuse_and_save, reconstruct_capture, run_and_save,
                     save_result)

__all__ = ["stereo", "capture", "reconstruct", "sfm", "scan", "merge", "save_result",
           "evaluate_result"]


def _as_image(a, what):
    if isinstance(a, (str, os.PathLike)):
        from ..core.io.images import read_image
        a = read_image(a)
    try:
        a = np.asarray(a)
    except (TypeError, ValueError) as err:  # a ragged nested list
        raise InputError(f"{what} must be an image array; {err}") from None
    if a.dtype == np.uint8:
        a = a.astype(np.float32) / 255.0
    elif a.dtype == np.uint16:
        a = a.astype(np.float32) / 65535.0
    if a.ndim == 3 and a.shape[2] == 4:
        a = a[:, :, :3]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise InputError(f"{what} must be an (H, W) or (H, W, 3) image, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number):
        raise InputError(f"{what} must hold numbers, got dtype {a.dtype}")
    return a.astype(np.float32)


def stereo(left, right, method="ssd", max_disparity=64, min_disparity=0, progress=None,
           cancelled=None, **params):
    """Disparity of a rectified stereo pair.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) array, or a path to an image file
        The rectified pair (uint8, uint16 or float; colour or grey).
    method : str
        A two-view method of the registry (``scanlab methods``), e.g. ``"ssd"``.
    max_disparity, min_disparity : int
        Disparity search range in pixels (``x_left - x_right``).
    **params
        The method's parameters (see ``scanlab methods``).

    Returns
    -------
    disparity : (H, W) float32
        Disparity of the left image in pixels, NaN where there is no estimate.
    """
    memory.limit_bytes()  # a malformed SCANLAB_MEMORY_LIMIT_MB is refused before any work
    m = registry.get(method)
    if m.pair is None:
        pairs = ", ".join(x.name for x in registry.methods() if x.pair is not None)
        raise RegistryError(f"method {method!r} is not a two-view stereo method; use one of {pairs}")
    left, right = _as_image(left, "left image"), _as_image(right, "right image")
    for name, v in (("min_disparity", min_disparity), ("max_disparity", max_disparity)):
        try:
            ok = not isinstance(v, (bool, str)) and float(v).is_integer()
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise InputError(f"{name} must be an integer number of pixels, got {v!r:.40}")
    values = m.resolve(_mapping(params, "stereo parameters"))
    from ..core.stereo.pipeline import pair_memory
    memory.check_run(f"stereo {method}", [left.shape[:2], right.shape[:2]],
                     left.shape[2] if left.ndim == 3 else 1,
                     pair_memory(m.name, values, left.shape[0], left.shape[1],
                                 int(min_disparity), int(max_disparity)),
                     "use smaller images or a narrower disparity range")
    disp = m.pair(left, right, int(min_disparity), int(max_disparity), values,
                  progress=progress, cancelled=cancelled)
    return np.asarray(disp, dtype=np.float32)


# --- Blender-side jobs -------------------------------------------------------------------------

def _mapping(value, what):
    """``value`` as a dict of str names (``None``: empty), or an InputError naming ``what``."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise InputError(f"{what} must be a dict of name: value, got {type(value).__name__} "
                         f"{value!r:.60}")
    for k in value:
        if not isinstance(k, str) or not k:
            raise InputError(f"{what}: names must be non-empty strings, got {k!r}")
    return dict(value)


def _resolution(resolution):
    """``(width, height)`` as two positive ints, or an InputError."""
    if resolution is None:
        return None
    ok = isinstance(resolution, (tuple, list, np.ndarray)) and len(resolution) == 2
    if ok:
        try:
            ok = all(not isinstance(v, (bool, np.bool_)) and float(v).is_integer() and v > 0
                     for v in resolution)
        except (TypeError, ValueError):
            ok = False
    if not ok:
        raise InputError(f"resolution must be (width, height) in pixels, two positive integers, "
                         f"got {resolution!r:.60}")
    return int(resolution[0]), int(resolution[1])


def rig_settings(rig, resolution=None, samples=None, settings=None):
    """A rig's settings checked against the registry: ``settings`` (name -> value), with
    ``resolution`` (width, height) and ``samples`` as the settings they stand for; each value
    coerced (a RegistryError names an unknown setting, an InputError a bad value)."""
    decl = registry.rig(rig)
    values = {}
    params = {p.name: p for p in decl["params"]}
    raw = _mapping(settings, f"rig {rig} settings")
    resolution = _resolution(resolution)
    for name, given in (("resolution_x", resolution), ("resolution_y", resolution),
                        ("samples", samples)):
        if given is not None and name in raw:  # --samples 8 --set samples=abc
            raise InputError(f"rig setting {name} is given twice (as a setting, "
                             f"{name}={raw[name]!r}, and as "
                             f"{'resolution' if name != 'samples' else 'samples'}); give it once")
    if resolution is not None:
        raw["resolution_x"], raw["resolution_y"] = resolution
    if samples is not None:
        raw["samples"] = samples
    for name, value in raw.items():
        if name not in params:
            raise RegistryError(f"rig {rig} has no setting {name!r}; its settings are "
                                f"{', '.join(params)}")
        values[name] = params[name].coerce(value, f"rig {rig}")
    return values


def _split_overrides(method, rig, overrides):
    """Split ``--set`` pairs into method parameters and rig settings (method first)."""
    mparams, rparams = {}, {}
    method_names = {p.name for p in method.params}
    rig_names = {p.name for p in registry.rig(rig)["params"]}
    for k, v in _mapping(overrides, "overrides").items():
        if k in method_names:
            mparams[k] = v
        elif k in rig_names:
            rparams[k] = v
        else:
            raise RegistryError(f"--set {k}: neither method {method.name} nor rig {rig} has it; "
                                f"method parameters: {', '.join(sorted(method_names)) or 'none'}; "
                                f"rig settings: {', '.join(sorted(rig_names))}")
    return mparams, rparams


_MESH_EXTS = (".obj", ".ply", ".stl", ".glb", ".gltf", ".blend")


def _check_object_spec(obj, object_name):
    """Fail early (before Blender starts) on a missing file or a .blend without --object."""
    if not isinstance(obj, str) or not obj:
        raise InputError(f"OBJECT must be a file path or a built-in asset name, got {obj!r}")
    ext = os.path.splitext(obj)[1].lower()
    if ext or os.sep in obj or "/" in obj:
        if ext not in _MESH_EXTS:
            raise InputError(f"{obj}: unsupported object file type {ext!r}; use one of "
                             f"{', '.join(_MESH_EXTS)} or a built-in asset name")
        if not os.path.isfile(obj):
            raise InputError(f"object file {obj} does not exist")
        if ext == ".blend" and not object_name:
            raise InputError(f"{obj} is a .blend file: name the object with --object NAME")


def _start_blender():
    """Import bpy, the Blender side of ScanLab and the OpenImageIO inside bpy, with stop
    signals held: an interrupt while a C extension initialises turns into ``ImportError:
    initialization failed`` or a crash; a held one is raised as KeyboardInterrupt after it."""
    from ..core.signals import arm_import_interruption, deferred
    interruption_point("before-blender")
    arm_import_interruption()
    with deferred("blender-import"):
        import bpy  # noqa: F401
        from ..addon import capture, compat, importers, scene  # noqa: F401
        compat.openimageio()
    interruption_point("blender-started")


def _build_scene(obj, rig, object_name, settings):
    from ..addon import rigs, scene
    _check_object_spec(obj, object_name)
    scene.reset_scene()
    target = scene.load_object(obj, object_name=object_name)
    root = rigs.add_rig(rig, target, **settings)
    return target, root


def capture(obj, rig="stereo", out=None, object_name=None, resolution=None, samples=None,
            settings=None, overwrite=False, progress=None, cancelled=None, notes=None):
    """Render a capture folder of an object with a rig fitted around it (needs ``bpy``).

    Parameters
    ----------
    obj : str
        A mesh file (.obj, .ply, .stl, .glb, .gltf), a .blend file (with ``object_name``), or the
        name of a built-in asset (``demo``, ``sphere``, ``cup``, ``suzanne``).
    rig : str
        Rig kind (``scanlab methods`` lists them).
    out : str
        Capture folder to create; an existing one is replaced only with ``overwrite``.
    resolution : (int, int), optional
    samples : int, optional
    settings : dict, optional
        Rig settings (names and ranges as ``scanlab methods`` lists them).
    notes : callable(str), optional
        Called with lines to show before the capture: the coverage each method of the rig can
        reach (also recorded in capture.json, ``meta["coverage"]``).

    Returns
    -------
    str
        The capture folder.
    """
    if out is None:
        raise InputError("capture: give an output folder (out=...)")
    check_output(out, [obj], overwrite, "capture")
    memory.limit_bytes()
    values = rig_settings(rig, resolution, samples, settings)
    _check_object_spec(obj, object_name)
    _start_blender()
    from ..addon.capture import capture_rig
    _, root = _build_scene(obj, rig, object_name, values)
    cov = _predict_coverage(root, {m.name: None for m in registry.methods(rig=rig)})
    if notes and cov:
        notes("coverage (share of the surface each method can recover): " + ", ".join(
            f"{name} {c['share'] * 100:.0f} %" for name, c in cov.items()))
    return capture_rig(root, out, overwrite=overwrite, progress=progress, cancelled=cancelled,
                       meta={"coverage": cov})


def _predict_coverage(root, method_params):
    from ..addon.rigs import predict_coverage
    return predict_coverage(root, method_params)


def coverage_line(method, cov):
    """One line about a method's predicted coverage (``predict_coverage`` entry)."""
    line = (f"coverage: {method} can recover {cov['share'] * 100:.0f} % of the surface "
            f"(the cameras see {cov['seen'] * 100:.0f} %)")
    return line + (f"; {cov['hint']}" if cov.get("hint") else "")


def reconstruct(capture_dir, method="ssd", out=None, params=None, overwrite=False,
                progress=None, cancelled=None, fuse=None, texture=False, texture_size=1024,
                fuse_params=None):
    """Run a method on a capture folder and write its outputs.

    Writes ``result.ply`` (the object's surface, world coordinates), method-specific files
    (``disparity.pfm`` and ``depth.pfm`` for image-based methods, ``voxels.npz``,
    ``normals.exr`` ...) and ``metrics.json``; with ``fuse`` / ``texture`` (as for
    :func:`scan`, one view) also ``mesh.ply`` and the texture files.

    Returns
    -------
    dict
        ``result`` (the result object), ``metrics`` (dict), ``files`` (list of written names),
        ``out`` (the folder).
    """
    if out is None:
        raise InputError("reconstruct: give an output folder (out=...)")
    check_output(out, [capture_dir], overwrite)
    memory.limit_bytes()
    cap = Capture.load(capture_dir)
    m = registry.get(method)
    m.check_rig(cap.rig)
    values = m.resolve(_mapping(params, "params"))
    _check_run_memory(cap, f"{m.name} on {capture_dir}", m, values)
    fuse_params = _mapping(fuse_params, "fuse_params")
    from .fused_scan import resolve_options
    options = resolve_options(cap.rig, fuse, texture, 1, texture_size, fuse_params)
    return reconstruct_capture(cap, m, values, out, options, overwrite, progress, cancelled,
                               inputs=[capture_dir])


def merge(scans, out, method="tsdf", params=None, overwrite=False, progress=None,
          cancelled=None):
    """Many scans of unknown pose into one mesh (``scanlab merge``).

    Coarse registration of every pair (FPFH + RANSAC beside ICP from the scans' own frames),
    robust ICP, rejection of pairs that disagree with the rest, global relaxation and a
    volumetric merge (:mod:`core.surface.merge`).

    Parameters
    ----------
    scans : list of str
        PLY point clouds with normals, or ScanLab result folders (``result.ply``).
    out : str
        The mesh (PLY), in the first scan's frame; ``OUT.merge.json`` beside it holds the
        poses, per-pair residuals and the loop-closure error before and after relaxation.
    method : {"tsdf", "poisson"}
    params : mapping, optional
        :data:`core.surface.merge.MERGE_PARAMS` values.

    Returns
    -------
    dict
        ``mesh`` (Mesh), ``report`` (the merge.json body), ``report_path``.
    """
    from ..core.surface.merge import merge_files
    scans = [os.fspath(p) for p in (scans or [])]
    report_path = os.path.splitext(os.fspath(out))[0] + ".merge.json"
    check_output(out, scans, overwrite, "mesh file", file=True)
    check_output(report_path, scans, overwrite, "merge report", file=True)
    mesh, body = merge_files(scans, out, method, _mapping(params, "params"),
                             report_path=report_path, progress=progress, cancelled=cancelled)
    return {"mesh": mesh, "report": body, "report_path": os.path.abspath(report_path)}


def sfm(images_dir, out, method="bundle_adjustment", focal_px=None, estimate_focal=False,
        params=None, overwrite=False, progress=None, cancelled=None, blend=False):
    """Structure from motion on a folder of photographs (one sequence, no known poses).

    The images (PNG/JPEG, sorted by name, one size) become an in-memory ``orbit`` capture
    (:func:`core.io.exchange.read_image_sequence`); the method runs as in :func:`reconstruct`
    and writes the same files: ``sparse/`` (COLMAP text model), ``result.ply`` (sparse points)
    and ``metrics.json``, in the reconstruction's own frame and scale (no ground truth).

    Parameters
    ----------
    focal_px : float, optional
        Focal length in pixels (principal point at the image centre); with ``estimate_focal``
        only the starting guess. None (and no ``estimate_focal``): the images' EXIF focal
        length, refined by the adjustment.
    estimate_focal : bool
        Estimate the focal length (the rig's ``known_intrinsics`` false).
    params : dict, optional
        Method parameters; ``refine_distortion`` defaults to True here (photographs) unless
        ``estimate_focal``, ``min_track_length`` to 2.
    blend : bool
        Also write ``scene.blend`` (needs ``bpy``): a camera per placed photo with the photo as
        its background image, the sparse points, the animated camera and the camera path.

    Returns
    -------
    dict
        As :func:`reconstruct`, and ``frames`` (the number of images read). The metrics
        name every image not placed with the reason (``cameras.images_not_placed``).
    """
    from ..core.io.exchange import read_image_sequence
    if out is None:
        raise InputError("sfm: give an output folder (out=...)")
    check_output(out, [images_dir], overwrite)
    memory.limit_bytes()
    m = registry.get(method)
    m.check_rig("orbit")  # before reading the images: refuses methods of other rigs
    cap = read_image_sequence(images_dir, focal_px, estimate_focal)
    params = _mapping(params, "params")
    if estimate_focal and focal_px is not None:
        params.setdefault("focal_px", focal_px)
    if "refine_distortion" in {p.name for p in m.params}:
        # a phone or compact camera always has some radial distortion: model it by default,
        # unless the focal length itself starts from nothing (a guess, no EXIF): focal length,
        # distortion and depth then trade off too freely (a 300 px orbit went to 780 px)
        params.setdefault("refine_distortion", not estimate_focal)
    if "min_track_length" in {p.name for p in m.params}:
        # photographs are matched across all pairs and every match is checked by the epipolar
        # geometry: a point seen in two images is as sound as COLMAP's two-view tracks (on the
        # 23 monstree photos 8916 points instead of 4023, 0.38 px against 0.47 px)
        params.setdefault("min_track_length", 2)
    values = m.resolve(params)
    _check_run_memory(cap, f"{m.name} on {images_dir}", m, values)
    if not blend:
        summary = reconstruct_capture(cap, m, values, out, None, overwrite, progress, cancelled,
                                      inputs=[images_dir])
    else:
        _start_blender()
        from ..addon import scene
        from ..addon.importers import import_result
        with atomic_folder(out, overwrite=overwrite, what="output folder",
                           inputs=[images_dir]) as tmp:
            summary = run_and_save(cap, m, values, tmp, progress, cancelled)
            scene.reset_scene()
            import_result(summary["result"], f"{m.name} sfm")
            write_blend(os.path.join(tmp, "scene.blend"))
            summary["files"].append("scene.blend")
        summary["out"] = os.path.abspath(out)
    summary["frames"] = len(cap.frames)
    return summary


def _check_run_memory(cap, what, m=None, values=None):
    """The run's estimated peak memory against the limit, before any work: the images plus,
    for a two-view method, its cost volume over the range it will search and the capture
    run's per-pixel arrays; for a voxel method its grid; else a per-pixel figure."""
    sizes = {c.name: (c.height, c.width) for c in cap.cameras}
    shapes = [sizes[fr["camera"]] for fr in cap.frames if fr.get("camera") in sizes]
    work, hint = None, "use smaller images"
    if m is not None and m.pair is not None and cap.rig == "stereo":
        from ..core.stereo.pipeline import CAPTURE_BYTES_PER_PIXEL, pair_memory, planned_range
        H, W, dmin, dmax = planned_range(cap, values)
        work = pair_memory(m.name, values, H, W, dmin, dmax)
        work.append(("capture run arrays", H * W * CAPTURE_BYTES_PER_PIXEL))
        hint = "use smaller images or a narrower disparity range (min_disparity, max_disparity)"
    elif m is not None and m.result == "voxels" and cap.bounds is not None \
            and "resolution" in values:
        from ..core.multiview.grid import grid_estimate
        dims, _, grid = grid_estimate(cap.bounds[0], cap.bounds[1], m.name,
                                      values["resolution"], values.get("margin", 0.05))
        px = max((h * w for h, w in shapes), default=0)
        work = [(f"voxel grid {tuple(int(d) for d in dims)}", grid),
                ("per-pixel arrays", px * memory.RUN_BYTES_PER_PIXEL)]
        hint = f"lower the resolution parameter (now {values['resolution']})"
    memory.check_run(what, shapes, work=work, hint=hint)


def scan(obj, rig="stereo", method="ssd", out=None, object_name=None, overrides=None,
         resolution=None, samples=None, overwrite=False, progress=None, cancelled=None,
         save_blend=True, fuse=None, texture=False, views=None, texture_size=1024,
         fuse_params=None, notes=None):
    """Capture an object and reconstruct it: the ``scanlab scan`` command (needs ``bpy``).

    Parameters
    ----------
    obj, object_name, resolution, samples
        As for :func:`capture`.
    rig, method : str
        Rig kind and method name (the method must fit the rig).
    out : str
        Output folder: ``capture/``, ``result.ply``, ``disparity.pfm`` / ``depth.pfm`` (image
        methods), ``metrics.json`` and ``scene.blend``.
    overrides : dict, optional
        ``--set NAME=VALUE`` pairs: method parameters or rig settings.
    fuse : {"tsdf", "poisson"}, optional
        Turn the rig through ``views`` positions about the object, scan at each and fuse the
        results into ``mesh.ply`` (layout and defaults in :mod:`scanlab.jobs.fused_scan`).
    texture : bool
        Unwrap the (fused) mesh and bake ``mesh_texture.png`` (+ ``mesh.obj`` / ``mesh.mtl``)
        from the captured images.
    views : int, optional
        Rig positions (default 3 with ``fuse`` on a one-sided rig, else 1).
    texture_size : int
        Texture edge in texels.
    fuse_params : dict, optional
        ``resolution``, ``voxel_size``, ``truncation`` (tsdf); ``depth``, ``screening``,
        ``trim`` (poisson).
    notes : callable(str), optional
        Called with lines to show before the capture: the rig settings chosen for the method
        (:func:`core.registry.fit_rig`; settings given by hand are kept, with a warning when
        they do not serve the method), its predicted coverage with a hint, and the method's
        known limits. All are recorded in capture.json (``meta["fitted"]``,
        ``meta["coverage"]``).

    Returns
    -------
    dict
        As :func:`reconstruct`, plus ``capture`` (the capture folder) and ``blend``; with
        ``fuse`` / ``texture`` also ``fused`` (``mesh``, ``texture``) and
        ``metrics["fused"]``.
    """
    if out is None:
        raise InputError("scan: give an output folder (out=...)")
    check_output(out, [obj], overwrite)
    memory.limit_bytes()
    from .fused_scan import capture_more_views, resolve_options
    options = resolve_options(rig, fuse, texture, views, texture_size,
                              _mapping(fuse_params, "fuse_params"))
    from ..core.progress import subrange
    m = registry.get(method)
    registry.rig(rig)
    m.check_rig(rig)
    mparams, rparams = _split_overrides(m, rig, overrides)
    values = m.resolve(mparams)
    settings, chosen, warnings = registry.fit_rig(
        method, rig, rig_settings(rig, resolution, samples, rparams))
    need = registry.capture_needs(method, rig)
    fitted = {"method": method, "settings": chosen, "why": need["why"] if chosen else "",
              "warnings": warnings, "limit": need["limit"]}
    _check_object_spec(obj, object_name)
    # import Blender before the output folder exists: an interrupt during bpy's start-up
    # must not leave a partial folder or a traceback
    _start_blender()
    from ..addon.capture import capture_rig
    from ..addon.importers import import_result
    with atomic_folder(out, overwrite=overwrite, what="output folder", inputs=[obj]) as tmp:
        interruption_point("output-folder")
        t0 = time.perf_counter()
        _, root = _build_scene(obj, rig, object_name, settings)
        cov = _predict_coverage(root, {method: values})
        for line in _fitted_lines(rig, fitted) + [coverage_line(method, cov[method])]:
            if notes:
                notes(line)
        cap_dir = os.path.join(tmp, "capture")
        head = 0.95 if options is None else 0.8 / options["views"]  # share of view 0
        capture_rig(root, cap_dir, progress=subrange(progress, 0.0, 0.6 * head),
                    cancelled=cancelled, meta={"fitted": fitted, "coverage": cov})
        t_capture = time.perf_counter() - t0
        cap = Capture.load(cap_dir)
        summary = run_and_save(cap, m, values, tmp, subrange(progress, 0.6 * head, head),
                               cancelled, {"capture_s": round(t_capture, 3)})
        import_result(summary["result"], f"{method} scan", capture=cap)
        if options is not None:
            views = [(cap, summary)] + capture_more_views(
                root, tmp, m, values, options, subrange(progress, head, 0.8), cancelled)
            fuse_and_save(tmp, summary, views, options, subrange(progress, 0.8, 0.95),
                          cancelled)
            label = f"{method} {options['fuse']} fused" if options["fuse"] else \
                f"{method} textured"
            import_result(summary["fused"]["mesh"], label, texture=summary["fused"]["texture"],
                          metadata={"scanlab_views": options["views"]})
        if save_blend:
            write_blend(os.path.join(tmp, "scene.blend"))
            summary["files"].append("scene.blend")
    out = os.path.abspath(out)
    summary.update(out=out, capture=os.path.join(out, "capture"),
                   blend=os.path.join(out, "scene.blend") if save_blend else None)
    return summary


def _fitted_lines(rig, fitted):
    lines = []
    if fitted["settings"]:
        lines.append(f"rig {rig} fitted for {fitted['method']}: " + ", ".join(
            f"{k}={v}" for k, v in fitted["settings"].items()) +
            (f" ({fitted['why']})" if fitted["why"] else ""))
    lines += [f"warning: {w}" for w in fitted["warnings"]]
    if fitted["limit"]:
        lines.append(f"note: {fitted['limit']}")
    return lines


def write_blend(path):
    """Save the current Blender file as a copy at ``path`` (no ``.blend1`` backup left)."""
    import bpy
    from ..addon.capture import blender_log_hidden
    from ..core.signals import deferred
    with deferred("save-blend"), blender_log_hidden():
        bpy.ops.wm.save_as_mainfile(filepath=path, check_existing=False, copy=True)
    for extra in (path + "1",):
        if os.path.exists(extra):
            os.remove(extra)
