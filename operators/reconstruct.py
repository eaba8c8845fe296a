"""SCANLAB_OT_reconstruct: run a registered method on a capture and import the result.

The operator class is made at register time from ``core.registry``: besides ``method``, it has
one property per parameter name that all methods use with the same type (so headless scripts can
write ``bpy.ops.scanlab.reconstruct(method="ssd", window=7)``), and ``params`` ("NAME=VALUE ...")
for anything else. Values come from the panel (``scene.scanlab.params``), then the properties
that were set explicitly, then ``params``.
The result is saved atomically into ``<result folder>/<method>/``; an existing one is kept
(the new result goes to ``<method>_2``, ``_3`` ...) unless ``overwrite`` is on.
Headless it blocks; from the UI the method runs in a worker thread (its numba kernels release
the GIL) while a modal timer shows progress; Esc cancels. Blender data is touched only on the
main thread (loading the capture, importing the result).
"""

import json
import os
import threading
import time

import bpy

from ..addon import importers, preferences, properties
from ..core import registry
from ..core.capture import Capture
from ..core.errors import CancelledError, ScanLabError
from .common import (abspath, claim_long_job, parse_assignments, refused_while_busy,
                     release_long_job, report_error, status)

_FIXED = ("method", "capture_dir", "result_dir", "overwrite", "params", "use_panel_params",
          "import_result", "import_as", "fuse", "texture", "texture_size", "fuse_params")


def shared_params():
    """Parameter name -> Param for names every method that has them uses with one type."""
    seen, clash = {}, set()
    for m in registry.methods():
        for p in m.params:
            if p.name in _FIXED:
                clash.add(p.name)
            elif p.name in seen and (seen[p.name].type is not p.type or
                                     seen[p.name].choices != p.choices):
                clash.add(p.name)
            else:
                seen.setdefault(p.name, p)
    return {k: v for k, v in seen.items() if k not in clash}


def save_result(result, folder):
    """Write ``result`` into ``folder`` as the command line does; returns the main file."""
    from ..jobs.api import save_result as _save
    os.makedirs(folder, exist_ok=True)
    files = _save(result, folder)
    main = "result.ply" if "result.ply" in files or \
        os.path.isfile(os.path.join(folder, "result.ply")) else (files[0] if files else "")
    return os.path.join(folder, main) if main else folder


def result_folder(root, method_name, overwrite=False):
    """The folder a reconstruction by ``method_name`` is saved to under ``root``.

    Parameters
    ----------
    root : str
        The result folder (absolute path).
    method_name : str
        Registry name of the method.
    overwrite : bool
        Replace ``root/<method>`` if it exists.

    Returns
    -------
    folder : str
        ``root/<method>``, or, when that exists and ``overwrite`` is off, the first free
        ``root/<method>_2``, ``_3``, ... (an earlier result is never lost).
    taken : str or None
        The existing ``root/<method>`` that was kept, None when ``folder`` is that one.
    """
    first = os.path.join(root, method_name)
    if overwrite or not os.path.lexists(first):
        return first, None
    n = 2
    while os.path.lexists(f"{first}_{n}"):
        n += 1
    return f"{first}_{n}", first


def save_atomically(result, folder, fused=None, overwrite=False):
    """Write ``result`` (and the fused / textured mesh) into ``folder`` in one step.

    The files go to a temporary folder beside ``folder`` that replaces it at the end
    (``core.io.atomic.atomic_folder``), so an exception or Ctrl-C while writing leaves any
    earlier ``folder`` as it was and no partial folder behind.

    Returns
    -------
    str
        The main file written (``folder/result.ply`` for most results).
    """
    from ..core.io.atomic import atomic_folder
    try:
        with atomic_folder(folder, overwrite=overwrite, what="result folder") as tmp:
            main = save_result(result, tmp)
            if fused is not None:
                from ..core.surface import write_textured
                write_textured(tmp, fused[0], fused[1])
    except OSError as err:  # a read-only or full disk is the user's to fix, not a crash
        raise ScanLabError(f"cannot save the result into {folder}: {err}; choose another "
                           "result folder (or '' in the panel not to save)") from err
    return os.path.normpath(os.path.join(folder, os.path.relpath(main, tmp)))


def _metrics(result, capture):
    """The command line's metrics (``surface``: accuracy / completeness, ``depth`` ...)."""
    try:
        from ..jobs.api import evaluate_result
        return evaluate_result(result, capture)
    except ScanLabError:
        return {}


def _plain(o):
    return o.item() if hasattr(o, "item") else str(o)


def compute(method, capture, params, fuse="NONE", texture=False, texture_size=1024,
            fuse_params="", progress=None, cancelled=None):
    """The method's result and, with ``fuse`` or ``texture``, the fused / textured mesh.

    Pure computation (no Blender data), so the modal operator runs it in its worker thread.
    ``fuse_params`` ("depth=6", "resolution=96") are checked as ``scanlab scan --fuse-set``.

    Returns
    -------
    result
        The method's result.
    fused : tuple (Mesh, texture or None, metrics dict) or None
    """
    from ..core.progress import subrange
    from ..jobs.fused_scan import resolve_options
    options = resolve_options(capture.rig, None if fuse == "NONE" else fuse.lower(), texture,
                              1, texture_size, parse_assignments(fuse_params, "fuse_params"))
    if options is None:
        return method.run(capture, params, progress=progress, cancelled=cancelled), None
    from ..core.surface import fuse_scans
    result = method.run(capture, params, progress=subrange(progress, 0.0, 0.6),
                        cancelled=cancelled)
    fused = fuse_scans([result], [capture], method=options["fuse"], texture=options["texture"],
                       texture_size=options["texture_size"],
                       progress=subrange(progress, 0.6, 1.0), cancelled=cancelled,
                       **options["params"])
    return result, fused


class _Base:
    """Behaviour of the generated operator class."""

    bl_idname = "scanlab.reconstruct"
    bl_label = "Reconstruct"
    bl_description = "Reconstruct the capture with the chosen method and import the result"
    bl_options = {"REGISTER", "UNDO"}

    def _setup(self, context):
        s = context.scene.scanlab
        method = registry.get(self.method)
        folder = abspath(self.capture_dir or s.capture_dir)
        capture = Capture.load(folder)
        method.check_rig(capture.rig)
        overrides = properties.method_overrides(context.scene, method) \
            if self.use_panel_params else {}
        names = {p.name for p in method.params}
        for key in shared_params():
            if key in names and self.properties.is_property_set(key):
                overrides[key] = getattr(self, key)
        overrides.update(parse_assignments(self.params))
        params = method.resolve(overrides)
        return method, capture, params, folder

    def _compute(self, method, capture, params, progress=None, cancelled=None):
        return compute(method, capture, params, self.fuse, self.texture, self.texture_size,
                       self.fuse_params, progress, cancelled)

    def _finish_import(self, context, method, capture, params, result, seconds, fused=None):
        s = context.scene.scanlab
        out = self.result_dir if self.result_dir else s.result_dir
        # as the capture operator: the panel's Overwrite goes with the panel's folder
        overwrite = self.overwrite or (not self.result_dir and s.overwrite_result)
        saved, folder, kept = "", "", None
        if out and out != "NONE":
            folder, kept = result_folder(abspath(out), method.name, overwrite)
            saved = save_atomically(result, folder, fused, overwrite)
        metrics = _metrics(result, capture)
        meta = {"scanlab_method": method.name, "scanlab_capture": capture.root or "",
                "scanlab_params": json.dumps(params, default=str),
                "scanlab_seconds": round(seconds, 3),
                "scanlab_metrics": json.dumps(metrics, default=_plain)}
        obj = None
        if self.import_result:
            shown = result.to_points() if result.kind == "depth" and \
                self.import_as == "POINTS" else result
            if fused is not None:  # the fused / textured mesh stands for the result
                mesh, tex, fused_metrics = fused
                meta["scanlab_fused"] = json.dumps(fused_metrics, default=_plain)
                obj = importers.import_result(mesh, f"{method.name} mesh", capture=capture,
                                              metadata=meta, texture=tex)
            else:
                obj = importers.import_result(shown, f"{method.name} result", capture=capture,
                                              metadata=meta)
            item = s.results.add()
            item.object_name, item.method, item.folder = obj.name, method.name, folder
            surf = metrics.get("surface", {})
            item.summary = (f"acc {surf['accuracy_rel'] * 100:.2f} % diag, "
                            f"{surf['within_1pct'] * 100:.0f} % within 1 %"
                            if "accuracy_rel" in surf else f"{seconds:.1f} s")
            s.results_index = len(s.results) - 1
        s.status = f"{method.name}: {seconds:.1f} s"
        self.report({"INFO"}, f"{method.name} finished in {seconds:.1f} s"
                    + (f", imported {obj.name!r}" if obj else "")
                    + (f", saved {saved}" if saved else "")
                    + (f" ({kept} holds an earlier result and stays; turn on Overwrite to "
                       "replace it)" if kept else ""))
        return {"FINISHED"}

    def execute(self, context):
        if refused_while_busy(self):
            return {"CANCELLED"}
        try:
            method, capture, params, _folder = self._setup(context)
            t0 = time.perf_counter()
            with preferences.applied(context):
                result, fused = self._compute(method, capture, params)
            return self._finish_import(context, method, capture, params, result,
                                       time.perf_counter() - t0, fused)
        except ScanLabError as err:
            return report_error(self, err)

    # --- modal: the method in a worker thread ---------------------------------------------
    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            method, capture, params, _folder = self._setup(context)
        except ScanLabError as err:
            return report_error(self, err)
        if not claim_long_job(self, f"a {method.name} reconstruction"):
            return {"CANCELLED"}
        self._job = {"method": method, "capture": capture, "params": params,
                     "fraction": 0.0, "message": "starting", "result": None, "error": None,
                     "t0": time.perf_counter()}
        self._cancel = threading.Event()
        job = self._job

        def progress(fraction, message=""):
            job["fraction"], job["message"] = fraction, message

        def work():
            try:
                job["result"], job["fused"] = self._compute(
                    method, capture, params, progress=progress, cancelled=self._cancel.is_set)
            except BaseException as err:  # noqa: BLE001 - handed to the main thread
                job["error"] = err

        self._thread = threading.Thread(target=work, name="scanlab-reconstruct", daemon=True)
        self._thread.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _end(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        status(context, None)
        release_long_job()

    def cancel(self, context):
        """Blender ends the modal run (file load, window closed): stop as Esc would."""
        self._cancel.set()
        self._thread.join()
        self._end(context)

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC":
            self._cancel.set()
            self._thread.join()
            self._end(context)
            self.report({"WARNING"}, f"{job['method'].name} cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if self._thread.is_alive():
            context.window_manager.progress_update(int(100 * job["fraction"]))
            status(context, f"ScanLab {job['method'].name}: {job['message']} "
                            f"({100 * job['fraction']:.0f} %) - Esc to cancel")
            return {"RUNNING_MODAL"}
        self._end(context)
        err = job["error"]
        if isinstance(err, CancelledError):
            self.report({"WARNING"}, f"{job['method'].name} cancelled")
            return {"CANCELLED"}
        if isinstance(err, ScanLabError):
            return report_error(self, err)
        if err is not None:
            raise err
        try:
            return self._finish_import(context, job["method"], job["capture"], job["params"],
                                       job["result"], time.perf_counter() - job["t0"],
                                       job.get("fused"))
        except ScanLabError as err2:
            return report_error(self, err2)


def make_operator():
    """The SCANLAB_OT_reconstruct class with properties generated from the registry."""
    ann = {
        "method": bpy.props.EnumProperty(name="Method", items=properties.method_items),
        "capture_dir": bpy.props.StringProperty(
            name="Capture", subtype="DIR_PATH", description="Capture folder ('' = the panel's)"),
        "result_dir": bpy.props.StringProperty(
            name="Result folder", subtype="DIR_PATH",
            description="Where to save the result, in a sub-folder named after the method "
                        "('' = the panel's, NONE = do not save)"),
        "overwrite": bpy.props.BoolProperty(
            name="Overwrite", default=False,
            description="Replace the method's existing result folder; off, the result goes "
                        "to the next free <method>_2, _3 ... beside it"),
        "params": bpy.props.StringProperty(
            name="Parameters", description="Method parameters as NAME=VALUE pairs"),
        "use_panel_params": bpy.props.BoolProperty(
            name="Panel values", default=True,
            description="Start from the parameter values shown in the panel"),
        "import_result": bpy.props.BoolProperty(
            name="Import", default=True, description="Import the result into the scene"),
        "import_as": bpy.props.EnumProperty(
            name="Import as", default="SURFACE",
            items=(("SURFACE", "Surface", "depth maps as a mesh without bridges over depth jumps"),
                   ("POINTS", "Points", "depth maps as a coloured point cloud")),
            description="How a depth-map result is imported"),
        "fuse": bpy.props.EnumProperty(
            name="Fuse", default="NONE",
            items=(("NONE", "None", "import the method's own result"),
                   ("TSDF", "TSDF", "a watertight mesh by volumetric (signed-distance) fusion"),
                   ("POISSON", "Poisson", "a watertight mesh by screened Poisson "
                                          "reconstruction")),
            description="Turn the result into one watertight mesh"),
        "texture": bpy.props.BoolProperty(
            name="Texture", default=False,
            description="UV-unwrap the mesh (xatlas) and bake a texture from the captured "
                        "images"),
        "fuse_params": bpy.props.StringProperty(
            name="Fusion parameters", description="NAME=VALUE pairs: depth, screening, trim "
                                                  "(Poisson); resolution, voxel_size, "
                                                  "truncation (TSDF)"),
        "texture_size": bpy.props.IntProperty(
            name="Texture size", default=1024, min=64, max=8192,
            description="Edge of the baked texture (texels)"),
    }
    for name, p in shared_params().items():
        ann[name] = properties.param_property(p)
    return type("SCANLAB_OT_reconstruct", (_Base, bpy.types.Operator),
                {"__annotations__": ann, "__doc__": _Base.bl_description})
