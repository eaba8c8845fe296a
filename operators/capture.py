"""SCANLAB_OT_capture: render the rig into a capture folder.

Headless (``EXEC_DEFAULT`` or ``--background``) it blocks; invoked from the UI it renders one
frame per timer tick, shows progress in the status bar and stops cleanly on Esc (no folder
left, scene restored).
"""

import json
import os

import bpy

from ..addon import capture as cap_mod, preferences, rigs
from ..core import registry
from ..core.errors import CancelledError, ScanLabError
from .common import (abspath, claim_long_job, end_modal, refused_while_busy, release_long_job,
                     report_error, start_modal, status)


class SCANLAB_OT_capture(bpy.types.Operator):
    """Render the rig into a capture folder (images, calibration, ground truth)"""

    bl_idname = "scanlab.capture"
    bl_label = "Capture"
    bl_options = {"REGISTER"}

    directory: bpy.props.StringProperty(name="Folder", subtype="DIR_PATH",
                                        description="Capture folder ('' = the panel's)")
    overwrite: bpy.props.BoolProperty(name="Overwrite", default=False,
                                      description="Replace an existing capture folder")

    _steps = None
    _timer = None
    _folder = ""
    _meta = None

    def _prepare(self, context):
        root = rigs.find_rig(context.scene)
        if root is None:
            raise ScanLabError("the scene has no ScanLab rig; add one (scanlab.add_rig) first")
        s = context.scene.scanlab
        prefs = preferences.get(context)
        folder = self.directory or s.capture_dir or \
            (os.path.join(prefs.capture_root, "capture") if prefs and prefs.capture_root else "")
        if not folder:
            raise ScanLabError("choose a capture folder (directory=... or the panel's folder)")
        folder = abspath(folder)
        overwrite = self.overwrite or (not self.directory and s.overwrite)
        # coverage before the work: recorded in capture.json and shown by the capture panel
        kind = rigs.rig_kind(root)
        self._meta = {"coverage": rigs.predict_coverage(
            root, {m.name: None for m in registry.methods(rig=kind)})}
        root[rigs.COVERAGE_PROP] = json.dumps(
            {k: {"share": v["share"], "hint": v["hint"]} for k, v in self._meta["coverage"].items()})
        return root, folder, overwrite

    def _done(self, context, folder):
        context.scene.scanlab.capture_dir = folder
        context.scene.scanlab.status = f"captured {folder}"
        self.report({"INFO"}, f"capture written to {folder}")

    def execute(self, context):
        if refused_while_busy(self):
            return {"CANCELLED"}
        try:
            root, folder, overwrite = self._prepare(context)
            with preferences.applied(context):
                folder = cap_mod.capture_rig(root, folder, overwrite=overwrite, meta=self._meta)
        except ScanLabError as err:
            return report_error(self, err)
        self._done(context, folder)
        return {"FINISHED"}

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            root, folder, overwrite = self._prepare(context)
            self._steps = cap_mod.capture_steps(root, folder, overwrite=overwrite,
                                                meta=self._meta)
            if not claim_long_job(self, "a capture"):
                return {"CANCELLED"}
            try:
                next(self._steps)  # checks (existing folder, rig) happen now, before any render
            except BaseException:
                release_long_job()
                raise
        except ScanLabError as err:
            return report_error(self, err)
        return start_modal(self, context, 0.05)

    def _finish(self, context):
        end_modal(self, context)

    def cancel(self, context):
        """Blender ends the modal run (file load, window closed): stop as Esc would."""
        if self._steps is not None:
            self._steps.close()
        self._finish(context)

    def modal(self, context, event):
        if event.type == "ESC":
            self._steps.close()  # the generator's finally restores the scene, no folder stays
            self._finish(context)
            self.report({"WARNING"}, "capture cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            fraction, message = next(self._steps)
        except StopIteration as stop:
            self._finish(context)
            self._done(context, stop.value)
            return {"FINISHED"}
        except (ScanLabError, CancelledError) as err:
            self._finish(context)
            return report_error(self, err)
        context.window_manager.progress_update(int(100 * fraction))
        context.scene.scanlab.progress = fraction
        status(context, f"ScanLab: {message} ({100 * fraction:.0f} %) - Esc to cancel")
        return {"RUNNING_MODAL"}


CLASSES = (SCANLAB_OT_capture,)
