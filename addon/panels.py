"""The N-panel "ScanLab" in the 3D view: Rig, Capture, Reconstruct, Results."""

import json
import os

import bpy

from ..core import registry
from . import convert, rigs


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ScanLab"


class SCANLAB_PT_main(_Panel, bpy.types.Panel):
    bl_label = "ScanLab"
    bl_idname = "SCANLAB_PT_main"

    def draw(self, context):
        s = context.scene.scanlab
        if s.status:
            self.layout.label(text=s.status, icon="INFO")


PRESETS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                           "assets", "presets", "add_rig")
#: Where users' own rig presets go (Blender's preset folders), beside the bundled ones.
PRESET_SUBDIR = "scanlab/add_rig"


class SCANLAB_MT_rig_presets(bpy.types.Menu):
    """Rig presets: each runs scanlab.add_rig with its kind and settings."""

    bl_label = "Rig Presets"
    bl_idname = "SCANLAB_MT_rig_presets"
    preset_subdir = PRESET_SUBDIR
    preset_operator = "script.execute_preset"

    def draw(self, context):
        self.path_menu([PRESETS_DIR, *bpy.utils.preset_paths(PRESET_SUBDIR)],
                       self.preset_operator, props_default={"menu_idname": self.bl_idname},
                       filter_ext=lambda ext: ext.lower() == ".py")


class SCANLAB_PT_rig(_Panel, bpy.types.Panel):
    bl_label = "Rig"
    bl_parent_id = "SCANLAB_PT_main"

    def draw(self, context):
        layout = self.layout
        s = context.scene.scanlab
        row = layout.row(align=True)
        row.prop(s, "rig_kind", text="")
        op = row.operator("scanlab.add_rig", text="Add", icon="ADD")
        op.kind = s.rig_kind
        layout.menu("SCANLAB_MT_rig_presets", icon="PRESET")
        root = rigs.find_rig(context.scene)
        if root is None:
            layout.label(text="Select the object to scan, then Add")
            return
        kind = root["scanlab_rig"]
        box = layout.box()
        box.label(text=root.name, icon="OUTLINER_OB_EMPTY")
        target = root.get("scanlab_target")
        box.label(text=f"Target: {getattr(target, 'name', '(missing)')}")
        try:
            params = registry.rig(kind)["params"]
        except Exception:  # noqa: BLE001 - a rig whose kind is gone: show what is left
            params = ()
        for p in params:
            if p.name in root.keys():
                box.prop(root, f'["{p.name}"]', text=p.name.replace("_", " "))
        box.prop(root, '["scanlab_ground_truth"]', text="ground truth")
        if kind == "stereo":
            _depth_resolution(box, root)
        row = box.row(align=True)
        row.operator("scanlab.update_rig", icon="FILE_REFRESH")
        row.operator("scanlab.remove_rig", text="", icon="X")


def stereo_depth_resolution(root):
    """(Z, dZ) of a stereo rig: its distance to the object (metres) and the depth step of one
    pixel of disparity there, dZ = Z^2 / (b f) (the error model of core.stereo.rectify)."""
    from ..core.stereo.rectify import depth_resolution
    derived = rigs.rig_derived(root)
    cams = rigs.rig_cameras(root)
    if "distance" not in derived or "baseline" not in derived or not cams:
        return None
    z, b = float(derived["distance"]), float(derived["baseline"])
    f = convert.camera_from_blender(cams[0], bpy.context.scene).K[0, 0]
    return z, float(depth_resolution(z, f, b, 1.0))


def _depth_resolution(layout, root):
    zd = stereo_depth_resolution(root)
    if zd is not None:
        layout.label(text=f"Depth step at {zd[0]:.2f} m: {zd[1] * 1000:.1f} mm per px of "
                          f"disparity", icon="DRIVER_DISTANCE")


def _grid_memory(layout, context, method, s):
    """The voxel grid the method would allocate around the rig's target, and whether it fits."""
    from ..core.memory import limit_bytes
    from ..core.multiview.grid import grid_estimate
    root = rigs.find_rig(context.scene)
    target = root.get("scanlab_target") if root is not None else None
    if target is None:
        return
    res = getattr(s.params, f"{method.name}__resolution", 128)
    margin = getattr(s.params, f"{method.name}__margin", 0.05)
    lo, hi = rigs.target_bounds(target)
    dims, vs, need = grid_estimate(lo, hi, method.name, res, margin)
    fits = need <= limit_bytes()
    layout.label(text=f"Grid {dims[0]}x{dims[1]}x{dims[2]}, {vs * 1000:.1f} mm voxels, "
                      f"{need / 1024 ** 2:.0f} MB", icon="CHECKMARK" if fits else "ERROR")
    if not fits:
        layout.label(text="Over the memory limit: lower the resolution")


# The panels share the Panel shape (labels, a draw of scene.scanlab); what they draw differs.
class SCANLAB_PT_capture(_Panel, bpy.types.Panel):
    bl_label = "Capture"
    bl_parent_id = "SCANLAB_PT_main"

    def draw(self, context):
        layout = self.layout
        s = context.scene.scanlab
        layout.prop(s, "capture_dir", text="")
        layout.prop(s, "overwrite")
        layout.operator("scanlab.capture", icon="RENDER_STILL")
        _coverage(layout, context, s)


def _coverage(layout, context, s):
    """The share of the surface the panel's method can recover with the rig (predicted at the
    last capture), and the hint."""
    root = rigs.find_rig(context.scene)
    raw = root.get(rigs.COVERAGE_PROP) if root is not None else None
    if not raw:
        return
    cov = json.loads(raw).get(s.method)
    if cov is None:
        return
    layout.label(text=f"Coverage of {s.method}: {cov['share'] * 100:.0f} % of the surface",
                 icon="HIDE_OFF")
    if cov["hint"]:
        layout.label(text=cov["hint"].split(":", 1)[-1].strip())


class SCANLAB_PT_reconstruct(_Panel, bpy.types.Panel):
    bl_label = "Reconstruct"
    bl_parent_id = "SCANLAB_PT_main"

    def draw(self, context):
        layout = self.layout
        s = context.scene.scanlab
        layout.prop(s, "method", text="")
        try:
            method = registry.get(s.method)
        except Exception:  # noqa: BLE001 - no methods registered
            layout.label(text="No reconstruction method is registered")
            return
        layout.label(text=method.summary)
        col = layout.column(align=True)
        for p in method.params:
            key = f"{method.name}__{p.name}"
            if hasattr(s.params, key):
                col.prop(s.params, key)
        if method.result == "voxels":
            _grid_memory(layout, context, method, s)
        layout.prop(s, "result_dir", text="")
        layout.prop(s, "overwrite_result")
        if method.result == "depth":
            layout.prop(s, "import_as", expand=True)
        if method.result in ("depth", "points", "voxels", "mesh"):
            row = layout.row(align=True)
            row.prop(s, "fuse", text="")
            row.prop(s, "texture", toggle=True)
        op = layout.operator("scanlab.reconstruct", icon="PLAY")
        op.method = s.method
        op.import_as = s.import_as
        op.fuse = s.fuse
        op.texture = s.texture


class SCANLAB_UL_results(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_prop, index=0):
        layout.label(text=item.object_name, icon="MESH_DATA")
        layout.label(text=item.summary)


class SCANLAB_PT_results(_Panel, bpy.types.Panel):
    bl_label = "Results"
    bl_parent_id = "SCANLAB_PT_main"

    def draw(self, context):
        layout = self.layout
        s = context.scene.scanlab
        layout.template_list("SCANLAB_UL_results", "", s, "results", s, "results_index", rows=3)
        layout.operator("scanlab.import_result", icon="IMPORT")
        layout.operator("scanlab.align_merge", icon="AUTOMERGE_ON")
        if 0 <= s.results_index < len(s.results):
            item = s.results[s.results_index]
            obj = bpy.data.objects.get(item.object_name)
            if obj is not None and "scanlab_metrics" in obj.keys():
                try:
                    metrics = json.loads(obj["scanlab_metrics"])
                except (TypeError, ValueError):
                    metrics = {}
                col = layout.column(align=True)
                flat = {f"{group} {k}": v for group, d in metrics.items() if isinstance(d, dict)
                        for k, v in d.items()}
                for k, v in flat.items():
                    col.label(text=f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
            row = layout.row(align=True)
            for fmt in ("PLY", "OBJ", "GLB"):
                op = row.operator("scanlab.export_result", text=f"Export {fmt}")
                op.format, op.object = fmt, item.object_name
                op.filepath = bpy.path.native_pathsep(
                    f"{item.folder or '//'}/{item.object_name}".replace(" ", "_"))
            if item.folder:
                for fname in ("disparity.pfm", "depth.pfm", "normals.exr"):
                    op = layout.operator("scanlab.open_image", text=f"Open {fname}")
                    op.filepath = bpy.path.native_pathsep(f"{item.folder}/{fname}")


CLASSES = (SCANLAB_MT_rig_presets, SCANLAB_PT_main, SCANLAB_PT_rig, SCANLAB_PT_capture, SCANLAB_PT_reconstruct,
           SCANLAB_UL_results, SCANLAB_PT_results)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
