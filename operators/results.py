"""SCANLAB_OT_import_result and SCANLAB_OT_open_image."""

import os

import bpy
import numpy as np

from ..addon import importers
from ..core import results as R
from ..core.capture import Capture
from ..core.errors import ScanLabError
from ..core.io.pfm import read_pfm
from .common import abspath, report_error


def load_result(path, capture_dir=""):
    """Read a saved result: .ply (mesh or points), .npz (voxel grid), .pfm depth (needs the
    capture for its camera: the reference camera)."""
    ext = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise ScanLabError(f"result file {path} does not exist")
    if ext == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                return R.VoxelGrid(z["occupancy"], z["origin"], float(z["voxel_size"]),
                                   z["colors"] if "colors" in z else None)
        except (KeyError, ValueError, OSError) as err:
            raise ScanLabError(f"{path} is not a ScanLab voxel grid: {err}") from None
    if ext == ".pfm":
        if not capture_dir:
            raise ScanLabError(f"{path}: a depth map needs its capture (capture_dir=...) "
                               "for the camera")
        cap = Capture.load(capture_dir)
        return R.DepthMap(read_pfm(path), cap.camera()), cap
    raise ScanLabError(f"{path}: cannot import {ext or 'a file without extension'}; "
                       "ScanLab imports .ply, .npz (voxels) and .pfm (depth, with capture_dir)")


class SCANLAB_OT_import_result(bpy.types.Operator):
    """Import a saved ScanLab result (.ply, .npz voxels, .pfm depth with its capture)"""

    bl_idname = "scanlab.import_result"
    bl_label = "Import Result"
    bl_options = {"REGISTER", "UNDO"}

    filepath: bpy.props.StringProperty(name="File", subtype="FILE_PATH")
    capture_dir: bpy.props.StringProperty(name="Capture", subtype="DIR_PATH",
                                          description="Capture of a .pfm depth map")
    filter_glob: bpy.props.StringProperty(default="*.ply;*.npz;*.pfm", options={"HIDDEN"})

    def execute(self, context):
        path = abspath(self.filepath)
        name = os.path.splitext(os.path.basename(path))[0]
        try:
            if path.lower().endswith(".ply"):
                obj = importers.import_ply(path, name=name)
            else:
                loaded = load_result(path, abspath(self.capture_dir) if self.capture_dir else "")
                capture = None
                if isinstance(loaded, tuple):
                    loaded, capture = loaded
                obj = importers.import_result(loaded, name, capture=capture,
                                              metadata={"scanlab_source": path})
        except ScanLabError as err:
            return report_error(self, err)
        s = context.scene.scanlab
        item = s.results.add()
        item.object_name, item.folder, item.summary = obj.name, os.path.dirname(path), "imported"
        self.report({"INFO"}, f"imported {obj.name!r}")
        return {"FINISHED"}

    def invoke(self, context, event):
        if self.filepath:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


class SCANLAB_OT_open_image(bpy.types.Operator):
    """Open an image (disparity, error or normal map) in an Image Editor"""

    bl_idname = "scanlab.open_image"
    bl_label = "Open Image"

    filepath: bpy.props.StringProperty(name="File", subtype="FILE_PATH")

    def execute(self, context):
        path = abspath(self.filepath)
        try:
            if path.lower().endswith(".pfm"):
                img = importers.import_image(read_pfm(path), os.path.basename(path))
            else:
                if not os.path.isfile(path):
                    raise ScanLabError(f"image {path} does not exist")
                img = bpy.data.images.load(path, check_existing=True)
        except (ScanLabError, RuntimeError) as err:
            return report_error(self, err)
        screen = getattr(context, "screen", None)
        for area in (screen.areas if screen else []):
            if area.type == "IMAGE_EDITOR":
                area.spaces.active.image = img
                break
        self.report({"INFO"}, f"opened {img.name!r}")
        return {"FINISHED"}


_EXPORT_EXT = {"PLY": ".ply", "OBJ": ".obj", "GLB": ".glb"}


def _result_object(context, name):
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise ScanLabError(f"there is no object {name!r} to export")
        return obj
    s = context.scene.scanlab
    if 0 <= s.results_index < len(s.results):
        obj = bpy.data.objects.get(s.results[s.results_index].object_name)
        if obj is not None:
            return obj
    obj = context.active_object
    if obj is None or obj.type != "MESH":
        raise ScanLabError("select a result to export (or pass object=NAME)")
    return obj


class SCANLAB_OT_export_result(bpy.types.Operator):
    """Export a result object with Blender's own exporter (PLY, OBJ or glTF binary)"""

    bl_idname = "scanlab.export_result"
    bl_label = "Export Result"

    filepath: bpy.props.StringProperty(name="File", subtype="FILE_PATH")
    format: bpy.props.EnumProperty(name="Format", items=[
        ("PLY", "PLY", "Stanford PLY with vertex colours"),
        ("OBJ", "OBJ", "Wavefront OBJ"),
        ("GLB", "glTF", "glTF 2.0 binary")], default="PLY")
    object: bpy.props.StringProperty(name="Object", description="Result object ('' = the "
                                     "selected result)")

    def execute(self, context):
        try:
            obj = _result_object(context, self.object)
            if not self.filepath:
                raise ScanLabError("choose a file to export to (filepath=...)")
            path = abspath(self.filepath)
            if os.path.splitext(path)[1].lower() != _EXPORT_EXT[self.format]:
                path += _EXPORT_EXT[self.format]
            os.makedirs(os.path.dirname(path), exist_ok=True)
            # voxels are cubes only through their modifier; points are the mesh itself
            modifiers = "voxel_size" in obj.keys()
            with context.temp_override(active_object=obj, object=obj, selected_objects=[obj],
                                       selected_editable_objects=[obj]):
                selected = [o for o in context.view_layer.objects if o.select_get()]
                for o in selected:
                    o.select_set(False)
                obj.select_set(True)
                try:
                    if self.format == "PLY":
                        bpy.ops.wm.ply_export(filepath=path, export_selected_objects=True,
                                              apply_modifiers=modifiers, export_colors="LINEAR",
                                              check_existing=False)
                    elif self.format == "OBJ":
                        bpy.ops.wm.obj_export(filepath=path, export_selected_objects=True,
                                              apply_modifiers=modifiers, check_existing=False)
                    else:
                        bpy.ops.export_scene.gltf(filepath=path, use_selection=True,
                                                  export_apply=modifiers, export_format="GLB")
                finally:
                    obj.select_set(False)
                    for o in selected:
                        o.select_set(True)
        except ScanLabError as err:
            return report_error(self, err)
        self.report({"INFO"}, f"exported {obj.name!r} to {path}")
        return {"FINISHED"}


CLASSES = (SCANLAB_OT_import_result, SCANLAB_OT_open_image, SCANLAB_OT_export_result)
