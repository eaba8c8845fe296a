"""A normal map baked with Cycles' MikkTSpace tangents onto an object's own UV map."""

import bpy
import numpy as np

from ...core.errors import InputError
from ..materials import normal_map_material
from .objects import import_image


def bake_normal_map(result, obj, size=512, uv_map=None, depth_tolerance=0.01):
    """The result's normals as a tangent-space normal map on ``obj``'s own UV map.

    For texture artists: the normals the reference camera saw, baked into the object's UV
    layout in the tangent frame Blender renders it with (MikkTSpace tangents of the
    evaluated mesh), :func:`core.photometric.normal_maps.bake_to_uvs`. Texels the camera
    does not see (hidden, facing away, outside the result's mask, or more than
    ``depth_tolerance`` off its depth) stay flat. The object and its materials are not
    changed: plug the returned material (or the image, with a Normal Map node in Tangent
    space on ``uv_map``) in where wanted.

    Parameters
    ----------
    result : NormalMap
        World-frame normals of one camera (its ``depth`` is used for occlusion when present).
    obj : bpy.types.Object
        A mesh object with a UV map, in the result's world frame (where it was scanned).
    size : int
        Image side (texels).
    uv_map : str, optional
        UV map name (default: the active one).

    Returns
    -------
    image : bpy.types.Image
        ``<object> baked normals``, Non-Color, packed.
    material : bpy.types.Material
        UV > Image Texture > Normal Map (Tangent) > Diffuse BSDF.
    seen : (size, size) bool
        Texels filled from the camera (row 0 at the image's top).
    """
    from ...core.photometric.normal_maps import bake_to_uvs, encode_normals
    if obj is None or obj.type != "MESH":
        raise InputError(f"{getattr(obj, 'name', obj)!r} is not a mesh object; bake the normal "
                         "map onto a mesh with a UV map")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        if not me.uv_layers:
            raise InputError(f"object {obj.name!r} has no UV map; unwrap it first (UV > Smart "
                             "UV Project)")
        layer = me.uv_layers.get(uv_map) if uv_map else me.uv_layers.active
        if layer is None:
            raise InputError(f"object {obj.name!r} has no UV map {uv_map!r}; it has "
                             f"{', '.join(u.name for u in me.uv_layers)}")
        uv_map = layer.name
        if any(p.loop_total > 4 for p in me.polygons):
            raise InputError(f"object {obj.name!r} has faces of more than 4 corners, which have "
                             "no MikkTSpace tangents; triangulate them first")
        me.calc_tangents(uvmap=uv_map)
        me.calc_loop_triangles()
        nl = len(me.loops)

        def loops(attr, k):
            a = np.empty(nl * k, np.float32)
            me.loops.foreach_get(attr, a)
            return a.reshape(nl, k).astype(np.float64) if k > 1 else a.astype(np.float64)
        vidx = np.empty(nl, np.int32)
        me.loops.foreach_get("vertex_index", vidx)
        co = np.empty(len(me.vertices) * 3, np.float32)
        me.vertices.foreach_get("co", co)
        uv = np.empty(nl * 2, np.float32)
        # the UV map as its corner attribute: reading layer.data after calc_tangents leaks
        # (bpy 5.0.1, "Not freed memory blocks" at exit)
        me.attributes[uv_map].data.foreach_get("vector", uv)
        tri = np.empty(len(me.loop_triangles) * 3, np.int32)
        me.loop_triangles.foreach_get("loops", tri)
        normals, tangents, signs = loops("normal", 3), loops("tangent", 3), \
            loops("bitangent_sign", 1)
    finally:
        ev.to_mesh_clear()
    M = np.array(obj.matrix_world, np.float64)
    pos = co.reshape(-1, 3).astype(np.float64)[vidx] @ M[:3, :3].T + M[:3, 3]
    nrm = normals @ np.linalg.inv(M[:3, :3])  # normals transform by the inverse transpose
    tan = tangents @ M[:3, :3].T
    for a in (nrm, tan):
        a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    if np.linalg.det(M[:3, :3]) < 0:  # a mirrored object flips the bitangent
        signs = -signs
    img, seen = bake_to_uvs(result.normals, result.camera, uv.reshape(-1, 2), tri.reshape(-1, 3),
                            pos, nrm, tan, signs, size=size, depth=result.depth,
                            mask=result.mask, depth_tolerance=depth_tolerance)
    image = import_image(encode_normals(img), f"{obj.name} baked normals")
    image.pack()
    material = normal_map_material(f"{obj.name} baked normal map", image, space="TANGENT",
                                   uv_map=uv_map)
    return image, material, seen
