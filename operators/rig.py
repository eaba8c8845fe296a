"""SCANLAB_OT_add_rig, SCANLAB_OT_update_rig, SCANLAB_OT_remove_rig."""

import bpy

from ..addon import preferences, properties, rigs
from ..core import registry
from ..core.errors import ScanLabError
from .common import parse_assignments, report_error


def _target(context, name):
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            meshes = [o.name for o in context.scene.objects if o.type == "MESH"]
            raise ScanLabError(f"there is no object {name!r}; mesh objects in the scene: "
                               f"{', '.join(meshes) or 'none'}")
        return obj
    obj = context.active_object
    root = obj
    while root is not None and not rigs.is_rig_root(root):
        root = root.parent
    if root is not None:  # a rig (or part of one) is active: rebuild around its target
        return rigs.rig_target(root)
    if obj is None or obj.type != "MESH":
        sel = [o for o in context.selected_objects if o.type == "MESH"]
        obj = sel[0] if sel else None
    if obj is None:
        raise ScanLabError("select the object to scan (or pass target=NAME)")
    return obj


class SCANLAB_OT_add_rig(bpy.types.Operator):
    """Add a capture rig around the selected object (replaces a rig of the same kind)"""

    bl_idname = "scanlab.add_rig"
    bl_label = "Add Rig"
    bl_options = {"REGISTER", "UNDO", "PRESET"}  # Blender's operator presets in the redo panel

    kind: bpy.props.EnumProperty(name="Kind", items=properties.rig_items)
    target: bpy.props.StringProperty(name="Target", description="Object to scan ('' = the "
                                     "active object)")
    settings: bpy.props.StringProperty(name="Settings", description="Rig settings as NAME=VALUE "
                                       "pairs, e.g. 'baseline=0.3 focal_mm=35'")
    ground_truth: bpy.props.StringProperty(name="Ground truth", description="Cameras that get "
                                           "ground truth, comma-separated ('' = the first)")

    def execute(self, context):
        try:
            settings = parse_assignments(self.settings, "settings")
            prefs = preferences.get(context)
            if prefs is not None and "samples" not in settings and \
                    any(p.name == "samples" for p in registry.rig(self.kind)["params"]):
                settings["samples"] = prefs.default_samples
            root = rigs.add_rig(self.kind, _target(context, self.target),
                                ground_truth=self.ground_truth, scene=context.scene, **settings)
        except ScanLabError as err:
            return report_error(self, err)
        for o in context.view_layer.objects:
            o.select_set(False)
        root.select_set(True)
        context.view_layer.objects.active = root
        self.report({"INFO"}, f"added {self.kind} rig {root.name!r}")
        return {"FINISHED"}


# update_rig and remove_rig share Blender's Operator shape; only the call on the rig differs.
class SCANLAB_OT_update_rig(bpy.types.Operator):
    """Rebuild the rig's cameras and lights from its (edited) settings"""

    bl_idname = "scanlab.update_rig"
    bl_label = "Update Rig"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        root = rigs.find_rig(context.scene)
        if root is None:
            return report_error(self, "the scene has no ScanLab rig; add one first")
        try:
            rigs.update_rig(root)
        except ScanLabError as err:
            return report_error(self, err)
        return {"FINISHED"}


class SCANLAB_OT_remove_rig(bpy.types.Operator):
    """Delete the rig (its cameras, lights and collection)"""

    bl_idname = "scanlab.remove_rig"
    bl_label = "Remove Rig"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        root = rigs.find_rig(context.scene)
        if root is None:
            return report_error(self, "the scene has no ScanLab rig")
        rigs.remove_rig(root)
        return {"FINISHED"}


CLASSES = (SCANLAB_OT_add_rig, SCANLAB_OT_update_rig, SCANLAB_OT_remove_rig)
