"""The building blocks of every importer: the results collection, meshes from arrays (through
``vertices.add`` + ``foreach_set``, never per-vertex Python), objects with metadata, UV maps and
float images."""

import json

import bpy
import numpy as np

from ...core.errors import InputError
from ..materials import COLOR_ATTRIBUTE, UV_MAP, color_material

RESULTS_COLLECTION = "ScanLab Results"
#: Point attribute holding the normals of oriented points (read by the disc instancing).
NORMAL_ATTRIBUTE = "scanlab_normal"


def results_collection(name=RESULTS_COLLECTION, scene=None):
    """The collection results go into, created and linked to the scene when missing."""
    scene = scene or bpy.context.scene
    coll = bpy.data.collections.get(name)
    if coll is None:
        coll = bpy.data.collections.new(name)
    if coll.name not in scene.collection.children and coll != scene.collection:
        scene.collection.children.link(coll)
    return coll


def _rgba(colors, n):
    c = np.asarray(colors, dtype=np.float32).reshape(-1, 3)
    if len(c) != n:
        raise InputError(f"{len(c)} colours for {n} points")
    out = np.ones((n, 4), dtype=np.float32)
    out[:, :3] = np.clip(np.nan_to_num(c), 0.0, None)
    return out


def vertex_mesh(name, points, what="vertices"):
    """``(mesh, points)``: a new ``bpy.types.Mesh`` holding only the vertices ``points``
    ((N, 3) float, metres, checked finite: ``what`` names them in the error) and the points
    as an (N, 3) float32 array."""
    v = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        raise InputError(f"{name}: {what} contain NaN or inf")
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
    return me, v


def mesh_from_arrays(name, vertices, faces=None, colors=None, normals=None):
    """A new ``bpy.types.Mesh`` from arrays.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (M, 3) int, optional
        Triangles; none gives a vertex-only mesh (a point cloud).
    colors : (N, 3) float in [0, 1], optional
        Stored as the FLOAT_COLOR point attribute ``Col`` (active and render colour).
    normals : (N, 3) float, optional
        Stored as the FLOAT_VECTOR point attribute ``scanlab_normal``.
    """
    me, v = vertex_mesh(name, vertices)
    if faces is not None and len(faces):
        f = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
        if f.min() < 0 or f.max() >= len(v):
            raise InputError(f"{name}: faces index vertices that do not exist")
        me.loops.add(f.size)
        me.loops.foreach_set("vertex_index", f.ravel())
        me.polygons.add(len(f))
        me.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
    me.update(calc_edges=True)
    if colors is not None and len(v):
        attr = me.color_attributes.new(COLOR_ATTRIBUTE, "FLOAT_COLOR", "POINT")
        attr.data.foreach_set("color", _rgba(colors, len(v)).ravel())
        me.color_attributes.active_color = attr
        me.color_attributes.render_color_index = me.color_attributes.active_color_index
    if normals is not None and len(v):
        nrm = np.asarray(normals, dtype=np.float32).reshape(-1, 3)
        if len(nrm) == len(v):
            attr = me.attributes.new(NORMAL_ATTRIBUTE, "FLOAT_VECTOR", "POINT")
            attr.data.foreach_set("vector", np.nan_to_num(nrm).ravel())
    me.materials.append(color_material())
    return me


def _object(name, data, collection, metadata):
    obj = bpy.data.objects.new(name, data)
    results_collection(collection).objects.link(obj)
    for k, v in (metadata or {}).items():
        obj[k] = v if isinstance(v, (int, float, str)) else json.dumps(v)
    return obj


def _set_uvs(me, loop_uvs):
    layer = me.uv_layers.new(name=UV_MAP)
    layer.data.foreach_set("uv", np.asarray(loop_uvs, np.float32).ravel())
    return layer


def import_normal_image(normals, name, mask=None):
    """A float, non-colour image of world normals mapped to [0, 1] (for the Image Editor)."""
    n = np.nan_to_num(np.asarray(normals, dtype=np.float32))
    h, w = n.shape[:2]
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[:, :, :3] = 0.5 + 0.5 * n
    if mask is not None:
        rgba[~np.asarray(mask, bool), :3] = 0.0
    img = bpy.data.images.new(name, w, h, float_buffer=True, alpha=True)
    img.colorspace_settings.is_data = True
    img.pixels.foreach_set(rgba[::-1].ravel())  # Blender images are stored bottom row first
    img.update()
    return img


def import_image(array, name, is_data=True):
    """A float image datablock of an (H, W) or (H, W, 3) array (e.g. a disparity or error map);
    ``is_data=False`` for a colour (linear) such as an albedo."""
    a = np.nan_to_num(np.asarray(array, dtype=np.float32))
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    h, w = a.shape[:2]
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[:, :, :3] = a[:, :, :3]
    img = bpy.data.images.new(name, w, h, float_buffer=True, alpha=True)
    img.colorspace_settings.is_data = is_data  # before the pixels: a change reloads them
    img.pixels.foreach_set(rgba[::-1].ravel())
    img.update()
    return img
