"""Render a rig into a capture folder: linear float images, calibration, ground truth.

Images: Cycles on the CPU, denoising off, single-layer 32-bit EXR read back as float32.
Ground truth of the chosen cameras: a separate 1-sample render with a 0.01 px pixel filter
(depth, position and object index come from the first sample only; see BLENDER-NOTES) into one
multilayer EXR, read with the OpenImageIO that ships inside Blender (what differs between Blender
versions is in :mod:`.compat`).
Everything the capture changes in the scene is recorded and restored in a ``finally``; the
folder is written through :class:`~scanlab.core.capture.CaptureWriter`, so a cancelled or failed
capture leaves nothing.
"""

import contextlib
import ctypes
import os
import sys
import time

import bpy
import numpy as np
from mathutils import Color, Euler, Matrix, Quaternion, Vector

from ..core.capture import CaptureWriter
from ..core.errors import FileFormatError, InputError
from ..core.io.atomic import remove_scratch_folder, scratch_folder
from ..core.progress import check_cancelled, report
from . import compat, preferences, rigs
from .convert import camera_from_blender, light_to_dict
from .scene import evaluated_triangles
from .signals import deferred

#: Points sampled on the true surface for accuracy / completeness metrics.
SURFACE_POINTS = 100_000
_BACKGROUND_DEPTH = 1e9  # Cycles writes 1e10 where a ray hits nothing


# --- scene state ------------------------------------------------------------------------------
class SceneState:
    """Remembers attributes before they are changed and puts them back in reverse order."""

    def __init__(self):
        self._saved = []
        self._seen = set()

    def set(self, owner, attr, value):
        key = (owner.as_pointer(), attr)
        if key not in self._seen:
            self._seen.add(key)
            old = getattr(owner, attr)
            if isinstance(old, (Matrix, Vector, Euler, Quaternion, Color)):
                old = old.copy()  # mathutils values read from RNA are live views
            self._saved.append((owner, attr, old))
        setattr(owner, attr, value)

    def call_on_restore(self, undo, key=None):
        """Call ``undo()`` on restore, in reverse order with the attribute changes (for a change
        that is not an attribute, e.g. a material slot added for the capture). With a ``key``,
        only the first call for that key is recorded."""
        if key is not None:
            if key in self._seen:
                return
            self._seen.add(key)
        self._saved.append((None, undo, None))

    def restore(self):
        errors = []
        for owner, attr, value in reversed(self._saved):
            try:
                if owner is None:
                    attr()
                else:
                    setattr(owner, attr, value)
            except (ReferenceError, AttributeError, TypeError, RuntimeError) as err:
                # data deleted meanwhile
                errors.append(f"{getattr(attr, '__name__', attr)}: {err}")
        self._saved.clear()
        self._seen.clear()
        return errors


def read_exr_layers(path):
    """Every pass of a (multilayer) EXR as float32 arrays by name ("Combined", "Depth", "Normal",
    "Object Index", "Position"), whichever way the Blender version laid out its parts.

    Returns
    -------
    dict of str -> (H, W, C) float32
        Row 0 at the top.
    """
    oiio = compat.openimageio()
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise FileFormatError(f"cannot open render {path}: {oiio.geterror()}")
    parts = []
    try:
        i = 0
        while inp.seek_subimage(i, 0):
            spec = inp.spec()
            # the subimage index must be passed, otherwise every read returns part 0
            px = inp.read_image(i, 0, 0, spec.nchannels, oiio.FLOAT)
            parts.append((spec.getattribute("name"), list(spec.channelnames),
                          np.asarray(px, dtype=np.float32).reshape(spec.height, spec.width,
                                                                   spec.nchannels)))
            i += 1
    finally:
        inp.close()
    return compat.exr_passes(parts)


def read_exr_rgb(path):
    """(H, W, 3) float32 RGB of a single-layer EXR render."""
    layers = read_exr_layers(path)
    img = next(iter(layers.values()))
    if img.shape[2] >= 3:
        return np.ascontiguousarray(img[:, :, :3])
    return np.ascontiguousarray(np.repeat(img[:, :, :1], 3, axis=2))


def render_log_shown():
    """Whether Blender's render log reaches stdout: SCANLAB_RENDER_LOG=1 (or 0) decides, else
    the add-on preference "Show render log"; off by default."""
    env = os.environ.get("SCANLAB_RENDER_LOG", "").strip().lower()
    if env:
        return env not in ("0", "false", "no", "off")
    try:
        prefs = preferences.get()
    except (AttributeError, RuntimeError):  # no preferences in this context
        prefs = None
    return bool(prefs is not None and prefs.show_render_log)


@contextlib.contextmanager
def blender_log_hidden():
    """Blender's C code logs every render and save ("Fra: ...", "Saved: ...", 26 lines for the
    README's script) on file descriptor 1, below Python's sys.stdout; a script's own output and
    the command line's progress stay readable without it. See :func:`render_log_shown`."""
    if render_log_shown():
        yield
        return
    try:
        libc = ctypes.CDLL(None)  # POSIX; on Windows the C runtime flushes on its own
    except (OSError, TypeError):
        libc = None
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        if libc is not None:
            libc.fflush(None)  # what C stdio still buffers goes to /dev/null, not after restore
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _render(scene, path):
    scene.render.filepath = path
    with deferred("render"), blender_log_hidden():
        bpy.ops.render.render(write_still=True, scene=scene.name)
    if not os.path.isfile(path):
        import shutil
        try:  # the usual cause: the temporary folder's disk is full
            free = shutil.disk_usage(os.path.dirname(path)).free
        except OSError:
            free = None
        why = f" (its disk has {free / 1024 ** 2:.0f} MB free)" if free is not None and \
            free < 256 * 1024 ** 2 else ""
        raise FileFormatError(f"Cycles did not write {path}{why}")


# --- render set-up ----------------------------------------------------------------------------
# One state.set per setting (same shape as the fault patches of tests/core/test_fs_faults.py only).
def _setup_common(scene, state, settings):
    r, cy = scene.render, scene.cycles
    state.set(r, "engine", "CYCLES")
    state.set(cy, "device", "CPU")
    state.set(cy, "use_denoising", False)
    state.set(cy, "use_adaptive_sampling", False)
    state.set(r, "use_persistent_data", True)
    state.set(r, "use_compositing", False)
    state.set(r, "use_sequencer", False)
    state.set(r, "use_single_layer", True)
    state.set(r, "use_file_extension", False)
    state.set(r, "resolution_percentage", 100)
    state.set(r, "pixel_aspect_x", 1.0)
    state.set(r, "pixel_aspect_y", 1.0)
    if "resolution_x" in settings:
        state.set(r, "resolution_x", settings["resolution_x"])
        state.set(r, "resolution_y", settings["resolution_y"])
    vs = scene.view_settings
    state.set(vs, "view_transform", "Standard")
    state.set(vs, "look", "None")
    state.set(vs, "exposure", 0.0)
    state.set(vs, "gamma", 1.0)
    compat.use_exr(state, r.image_settings)
    state.set(r, "filepath", r.filepath)
    state.set(scene, "camera", scene.camera)


def _setup_images(scene, state, settings):
    state.set(scene.cycles, "samples", int(settings.get("samples", 16)))
    state.set(scene.render, "film_transparent", False)
    compat.use_exr(state, scene.render.image_settings)


def _setup_ground_truth(scene, state):
    view_layer = bpy.context.view_layer
    state.set(scene.cycles, "samples", 1)
    state.set(scene.cycles, "filter_width", 0.01)
    state.set(scene.render, "film_transparent", True)
    for p in ("use_pass_z", "use_pass_normal", "use_pass_object_index", "use_pass_position"):
        state.set(view_layer, p, True)
    compat.use_exr(state, scene.render.image_settings, multilayer=True)


def _apply_frame(scene, state, root, frame, target):
    cam = frame["camera"]
    state.set(scene, "camera", cam)
    on = frame.get("lights")
    for light in rigs.rig_lights(root):
        state.set(light, "hide_render", not (on is None or light in on))
    if frame.get("object_matrix") is not None:
        state.set(target, "matrix_world", frame["object_matrix"])
    if frame.get("camera_matrix") is not None:
        state.set(cam, "matrix_world", frame["camera_matrix"])
    if frame.get("apply") is not None:  # rig hook: e.g. load this frame's projector pattern
        frame["apply"](scene, state)
    bpy.context.view_layer.update()


# --- object ground truth ----------------------------------------------------------------------
def surface_samples(obj, n=SURFACE_POINTS, seed=0):
    """Points uniformly distributed over the evaluated surface of ``obj``, world coordinates.

    Returns
    -------
    points : (n, 3) float64
    bounds : ((3,), (3,))
        World axis-aligned bounds of the evaluated mesh vertices.
    normals : (n, 3) float64
        World unit normal of the triangle each point lies on (the metrics measure distances
        to the surface through them, not only to the nearest sample).
    """
    co, tri = evaluated_triangles(obj)
    M = np.array(obj.matrix_world, dtype=np.float64)
    co = co @ M[:3, :3].T + M[:3, 3]
    bounds = (co.min(axis=0), co.max(axis=0))
    if len(tri) == 0:
        return co[:0], bounds, co[:0]
    a, b, c = co[tri[:, 0]], co[tri[:, 1]], co[tri[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(tri), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0  # fold the unit square onto the triangle: uniform barycentrics
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    pts = a[pick] + u[:, None] * (b[pick] - a[pick]) + v[:, None] * (c[pick] - a[pick])
    # world-space face normals (vertices are already transformed, so the cross product is)
    nrm = np.cross(b - a, c - a)[pick]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    return pts, bounds, nrm


def _ground_truth(layers, pass_index):
    missing = [p for p in ("Depth", "Normal", "Object Index") if p not in layers]
    if missing:
        raise FileFormatError(f"the ground-truth render has no {', '.join(missing)} pass "
                              f"(it has {', '.join(sorted(layers)) or 'none'})")
    depth = layers["Depth"][:, :, 0].copy()
    combined = layers.get("Combined")
    alpha = combined[:, :, 3] if combined is not None and combined.shape[2] > 3 \
        else np.ones_like(depth)
    background = (depth > _BACKGROUND_DEPTH) | (alpha <= 0.0)
    depth[background] = np.nan
    normals = layers["Normal"][:, :, :3].copy()
    normals[background] = 0.0
    mask = np.rint(layers["Object Index"][:, :, 0]) == pass_index
    return depth, normals, mask


# --- capture ----------------------------------------------------------------------------------
def capture_steps(root, out, overwrite=False, cancelled=None, image_format="exr", meta=None):
    """Generator form of :func:`capture_rig`: yields ``(fraction, message)`` before each render,
    returns the capture folder (``StopIteration.value``). Closing it midway cancels cleanly.

    The object's bounds and surface samples are taken in its rest position (before any frame's
    ``object_matrix``). ``meta`` (dict) is added to capture.json's ``meta`` (e.g. the coverage
    predicted for the methods and what the rig was fitted with)."""
    scene = bpy.context.scene
    kind = rigs.rig_kind(root)
    if root.name not in scene.objects:
        raise InputError(f"rig {root.name!r} is not in the current scene {scene.name!r}")
    module = rigs.rig_module(kind)
    settings = rigs.rig_settings(root)
    target = rigs.rig_target(root)
    cameras = rigs.rig_cameras(root)
    if not cameras:
        raise InputError(f"rig {root.name!r} has no cameras; rebuild it (scanlab.add_rig)")
    frames = module.frames(root)
    if not frames:
        raise InputError(f"rig {root.name!r} describes no frames to render")
    cam_names = rigs.capture_camera_names(root, frames)
    gt_names = rigs.ground_truth_cameras(root, cam_names)
    if out is None or not str(out):
        raise InputError("capture needs an output folder")
    meta = {"source": "blender", "blender": bpy.app.version_string, "renderer": "CYCLES",
            "device": "CPU", "samples": int(settings.get("samples", 16)), "denoising": False,
            "ground_truth_samples": 1, "ground_truth_filter_width": 0.01,
            "scene": scene.name, "rig_object": root.name, **(meta or {})}
    writer = CaptureWriter(out, rig=kind, overwrite=overwrite, image_format=image_format,
                           rig_params=dict(settings, **rigs.rig_derived(root),
                                           ground_truth=gt_names), meta=meta)
    total = len(frames) + len(gt_names)
    state = SceneState()
    tmpdir = None
    t0 = time.perf_counter()
    try:
        tmpdir = scratch_folder("scanlab-render")
        with writer as w:
            _setup_common(scene, state, settings)
            bpy.context.view_layer.update()
            points, bounds, point_normals = surface_samples(target)
            if hasattr(module, "prepare"):
                module.prepare(root, scene, state, settings)
            static = {c["scanlab_name"]: c for c in cameras}
            for cam_name in cam_names:  # moving cameras are added at their frames
                if cam_name in static:
                    w.add_camera(camera_from_blender(static[cam_name], scene, cam_name))
            w.lights = [light_to_dict(light) for light in rigs.rig_lights(root)]
            if hasattr(module, "projector"):  # rig hook: projector calibration (Camera form)
                w.projector = module.projector(root, scene)
            _setup_images(scene, state, settings)
            cy = scene.cycles
            w.meta.update(resolution=[scene.render.resolution_x, scene.render.resolution_y],
                          filter_width=round(float(cy.filter_width), 4),
                          max_bounces=int(cy.max_bounces), adaptive_sampling=False,
                          view_transform="Standard", image_format=image_format)
            t_img = time.perf_counter()
            for i, fr in enumerate(frames):
                check_cancelled(cancelled)
                name = rigs.frame_camera_name(fr)
                yield i / total, f"rendering {fr.get('name', name)} ({i + 1}/{len(frames)})"
                check_cancelled(cancelled)
                _apply_frame(scene, state, root, fr, target)
                if fr.get("camera_matrix") is not None and \
                        not any(c.name == name for c in w.cameras):
                    w.add_camera(camera_from_blender(fr["camera"], scene, name))
                path = os.path.join(tmpdir, f"frame{i:04d}.exr")
                _render(scene, path)
                w.add_frame(name, read_exr_rgb(path), name=fr.get("name"), **fr.get("keys", {}))
            t_gt = time.perf_counter()
            _setup_ground_truth(scene, state)
            # the mask is "object index == target's", so nothing else may share the index
            state.set(target, "pass_index", 1)
            for obj in scene.objects:
                if obj != target and obj.pass_index == 1:
                    state.set(obj, "pass_index", 0)
            for j, cam_name in enumerate(gt_names):
                check_cancelled(cancelled)
                yield (len(frames) + j) / total, f"ground truth of {cam_name}"
                check_cancelled(cancelled)
                fr = next((f for f in frames if rigs.frame_camera_name(f) == cam_name), None) \
                    or {"camera": static[cam_name]}
                _apply_frame(scene, state, root, fr, target)
                path = os.path.join(tmpdir, f"gt_{j}.exr")
                _render(scene, path)
                depth, normals, mask = _ground_truth(read_exr_layers(path), 1)
                w.add_ground_truth(cam_name, depth=depth, normals=normals, mask=mask)
            t_end = time.perf_counter()
            w.set_object(target.name, bounds[0], bounds[1], surface_points=points,
                         surface_normals=point_normals)
            w.meta["timings"] = {"images_s": round(t_gt - t_img, 3),
                                 "ground_truth_s": round(t_end - t_gt, 3),
                                 "total_s": round(t_end - t0, 3)}
            w.meta["frames"] = len(frames)
    finally:
        state.restore()
        bpy.context.view_layer.update()
        remove_scratch_folder(tmpdir)
    return writer.folder


def capture_rig(root, out, overwrite=False, progress=None, cancelled=None, meta=None):
    """Render every frame of the rig at ``root`` into the capture folder ``out``.

    Parameters
    ----------
    root : bpy.types.Object
        A rig root (:func:`scanlab.addon.rigs.add_rig`).
    out : str
        The capture folder to create.
    overwrite : bool
        Replace an existing folder (otherwise it is an error, raised before any render).
    progress : callable(fraction, message), optional
        Called before each render.
    cancelled : callable() -> bool, optional
        Polled between renders; True stops with :class:`~scanlab.core.errors.CancelledError`
        and leaves no folder.
    meta : dict, optional
        Added to capture.json's ``meta``.

    Returns
    -------
    str
        The absolute path of the capture folder.
    """
    steps = capture_steps(root, out, overwrite=overwrite, cancelled=cancelled, meta=meta)
    try:
        while True:
            fraction, message = next(steps)
            report(progress, fraction, message)
    except StopIteration as stop:
        report(progress, 1.0, "capture written")
        return stop.value
