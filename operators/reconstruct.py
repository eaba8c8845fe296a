"""SCANLAB_OT_reconstruct: run a registered method on a capture and import the result.

The operator class is made at register time from ``core.registry``: besides ``method``, it has
one property per parameter name that all methods use with the same type (so headless scripts can
write ``bpy.ops.scanlab.reconstruct(method="ssd", window=7)``), and ``params`` ("NAME=VALUE ...")
for anything else. Values come from the panel (``scene.scanlab.params``), then the properties
that were set explicitly, then ``params``.
The job is the one the command line and ``scanlab.reconstruct`` run (:mod:`scanlab.jobs.runner`):
the result, its pictures and ``metrics.json`` are saved atomically into
``<result folder>/<method>/``; an existing one is kept (the new result goes to ``<method>_2``,
``_3`` ...) unless ``overwrite`` is on. This module keeps only Blender's part: the properties,
the modal timer and the import. Headless it blocks; from the UI the job runs in a worker thread
(its numba kernels release the GIL) while a modal timer shows progress; Esc cancels. Blender
data is touched only on the main thread (loading the capture, importing the result).
"""

import json
import os

import bpy

from ..addon import importers, preferences, properties
from ..core import registry
from ..core.capture import Capture
from ..core.errors import ScanLabError
from ..jobs import runner
from ..jobs.fused_scan import resolve_options
from .common import WorkerJob, abspath, parse_assignments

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


def fusion_options(capture, fuse="NONE", texture=False, texture_size=1024, fuse_params=""):
    """The operator's fusion properties as :func:`jobs.fused_scan.resolve_options` checks them
    for ``scanlab reconstruct --fuse``; ``fuse_params`` ("depth=6") as ``--fuse-set``."""
    return resolve_options(capture.rig, None if fuse == "NONE" else fuse.lower(), texture, 1,
                           texture_size, parse_assignments(fuse_params, "fuse_params"))


def run_job(method, capture, params, folder, options=None, overwrite=False, progress=None,
            cancelled=None):
    """The reconstruction as the command line and ``scanlab.reconstruct`` run it
    (:func:`jobs.runner.reconstruct_capture`): pure computation and files, no Blender data, so
    the modal operator runs it in its worker thread.

    Parameters
    ----------
    folder : str or None
        The result folder (written atomically), None not to save.

    Returns
    -------
    dict
        :func:`jobs.runner.reconstruct_capture`'s summary.
    """
    try:
        return runner.reconstruct_capture(capture, method, params, folder, options, overwrite,
                                          progress, cancelled, what="result folder")
    except OSError as err:  # a read-only or full disk is the user's to fix, not a crash
        raise ScanLabError(f"cannot save the result into {folder}: {err}; choose another "
                           "result folder (or '' in the panel not to save)") from err


#: metrics.json keys that are not accuracy figures (the panel lists the accuracy groups).
_NOT_SHOWN = ("method", "rig", "params", "timings", "fused")


class _Base(WorkerJob):
    """Behaviour of the generated operator class."""

    bl_idname = "scanlab.reconstruct"
    bl_label = "Reconstruct"
    bl_description = "Reconstruct the capture with the chosen method and import the result"
    bl_options = {"REGISTER", "UNDO"}

    def _setup(self, context):
        """The job of this call: method, capture, parameters, fusion, result folder."""
        s = context.scene.scanlab
        method = registry.get(self.method)
        capture = Capture.load(abspath(self.capture_dir or s.capture_dir))
        method.check_rig(capture.rig)
        overrides = properties.method_overrides(context.scene, method) \
            if self.use_panel_params else {}
        names = {p.name for p in method.params}
        for key in shared_params():
            if key in names and self.properties.is_property_set(key):
                overrides[key] = getattr(self, key)
        overrides.update(parse_assignments(self.params))
        params = method.resolve(overrides)
        options = fusion_options(capture, self.fuse, self.texture, self.texture_size,
                                 self.fuse_params)
        out = self.result_dir if self.result_dir else s.result_dir
        # as the capture operator: the panel's Overwrite goes with the panel's folder
        overwrite = self.overwrite or (not self.result_dir and s.overwrite_result)
        folder, kept = None, None
        if out and out != "NONE":
            folder, kept = result_folder(abspath(out), method.name, overwrite)
        return {"method": method, "capture": capture, "params": params, "options": options,
                "folder": folder, "kept": kept, "overwrite": overwrite}

    def _run(self, job, progress=None, cancelled=None):
        return run_job(job["method"], job["capture"], job["params"], job["folder"],
                       job["options"], job["overwrite"], progress, cancelled)

    def _finish(self, context, job, summary, seconds):
        s = context.scene.scanlab
        method, capture, result = job["method"], job["capture"], summary["result"]
        folder, kept = job["folder"] or "", job["kept"]
        saved = ""
        if folder:
            saved = os.path.join(folder, "result.ply" if "result.ply" in summary["files"]
                                 else summary["files"][0])
        metrics = {k: v for k, v in summary["metrics"].items() if k not in _NOT_SHOWN}
        meta = {"scanlab_method": method.name, "scanlab_capture": capture.root or "",
                "scanlab_params": json.dumps(job["params"], default=str),
                "scanlab_seconds": round(seconds, 3),
                "scanlab_metrics": json.dumps(metrics, default=runner.json_default)}
        obj = None
        if self.import_result:
            if "fused" in summary:  # the fused / textured mesh stands for the result
                meta["scanlab_fused"] = json.dumps(summary["metrics"]["fused"],
                                                   default=runner.json_default)
                obj = importers.import_result(summary["fused"]["mesh"], f"{method.name} mesh",
                                              capture=capture, metadata=meta,
                                              texture=summary["fused"]["texture"])
            else:
                shown = result.to_points() if result.kind == "depth" and \
                    self.import_as == "POINTS" else result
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

    def _run_context(self, context):
        return preferences.applied(context)

    @staticmethod
    def _label(job):
        return job["method"].name

    @staticmethod
    def _busy(job):
        return f"a {job['method'].name} reconstruction"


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
            name="Fusion parameters", description="NAME=VALUE pairs: " + "; ".join(
                f"{', '.join(p.name for p in st.params)} ({st.name})"
                for st in registry.steps("fusion"))),
        "texture_size": bpy.props.IntProperty(
            name="Texture size", default=1024, min=64, max=8192,
            description="Edge of the baked texture (texels)"),
    }
    for name, p in shared_params().items():
        ann[name] = properties.param_property(p)
    return type("SCANLAB_OT_reconstruct", (_Base, bpy.types.Operator),
                {"__annotations__": ann, "__doc__": _Base.bl_description})
