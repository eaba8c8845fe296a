"""Result types -> Blender objects, in a "ScanLab Results" collection.

Geometry goes in through ``vertices.add`` + ``foreach_set`` (never per-vertex Python). Colours
are a FLOAT_COLOR point attribute ``Col`` shown by a shared material. Point clouds and voxel
grids get a Geometry Nodes modifier so that they show (and render) as points / cubes.
"""

import json
import os

import bpy
import numpy as np

from ..core import results as R
from ..core.errors import InputError
from ..core.io.ply import read_ply
from .materials import node_material

COLOR_ATTRIBUTE = "Col"
RESULTS_COLLECTION = "ScanLab Results"
_MATERIAL = "ScanLab Result Color"


def results_collection(name=RESULTS_COLLECTION, scene=None):
    """The collection results go into, created and linked to the scene when missing."""
    scene = scene or bpy.context.scene
    coll = bpy.data.collections.get(name)
    if coll is None:
        coll = bpy.data.collections.new(name)
    if coll.name not in scene.collection.children and coll != scene.collection:
        scene.collection.children.link(coll)
    return coll


def color_material(name=_MATERIAL):
    """A material whose base colour is the ``Col`` attribute (geometry or instancer)."""
    mat, created = node_material(name)
    if not created:
        return mat
    nt = mat.node_tree
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Roughness"].default_value = 1.0
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_type = "GEOMETRY"
    attr.attribute_name = COLOR_ATTRIBUTE
    nt.links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def _rgba(colors, n):
    c = np.asarray(colors, dtype=np.float32).reshape(-1, 3)
    if len(c) != n:
        raise InputError(f"{len(c)} colours for {n} points")
    out = np.ones((n, 4), dtype=np.float32)
    out[:, :3] = np.clip(np.nan_to_num(c), 0.0, None)
    return out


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
    v = np.asarray(vertices, dtype=np.float32).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        raise InputError(f"{name}: vertices contain NaN or inf")
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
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
            attr = me.attributes.new("scanlab_normal", "FLOAT_VECTOR", "POINT")
            attr.data.foreach_set("vector", np.nan_to_num(nrm).ravel())
    me.materials.append(color_material())
    return me


def _io_group(name):
    ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
    ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin = ng.nodes.new("NodeGroupInput")
    gout = ng.nodes.new("NodeGroupOutput")
    return ng, gin, gout


def points_node_group(radius):
    """Geometry Nodes: vertices -> points of ``radius`` with the colour material."""
    ng, gin, gout = _io_group("ScanLab Points")
    to_points = ng.nodes.new("GeometryNodeMeshToPoints")
    to_points.inputs["Radius"].default_value = radius
    setmat = ng.nodes.new("GeometryNodeSetMaterial")
    setmat.inputs["Material"].default_value = color_material()
    ng.links.new(gin.outputs[0], to_points.inputs["Mesh"])
    ng.links.new(to_points.outputs["Points"], setmat.inputs["Geometry"])
    ng.links.new(setmat.outputs["Geometry"], gout.inputs[0])
    return ng


def voxels_node_group(size):
    """Geometry Nodes: vertices -> cubes of edge ``size`` (realized, so ``Col`` carries over)."""
    ng, gin, gout = _io_group("ScanLab Voxels")
    to_points = ng.nodes.new("GeometryNodeMeshToPoints")
    cube = ng.nodes.new("GeometryNodeMeshCube")
    cube.inputs["Size"].default_value = (size, size, size)
    inst = ng.nodes.new("GeometryNodeInstanceOnPoints")
    realize = ng.nodes.new("GeometryNodeRealizeInstances")
    setmat = ng.nodes.new("GeometryNodeSetMaterial")
    setmat.inputs["Material"].default_value = color_material()
    ng.links.new(gin.outputs[0], to_points.inputs["Mesh"])
    ng.links.new(to_points.outputs["Points"], inst.inputs["Points"])
    ng.links.new(cube.outputs["Mesh"], inst.inputs["Instance"])
    ng.links.new(inst.outputs["Instances"], realize.inputs["Geometry"])
    ng.links.new(realize.outputs["Geometry"], setmat.inputs["Geometry"])
    ng.links.new(setmat.outputs["Geometry"], gout.inputs[0])
    return ng


def _object(name, data, collection, metadata):
    obj = bpy.data.objects.new(name, data)
    results_collection(collection).objects.link(obj)
    for k, v in (metadata or {}).items():
        obj[k] = v if isinstance(v, (int, float, str)) else json.dumps(v)
    return obj


def _point_radius(points):
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return 0.005
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    # about the spacing of N points on a surface of that size
    return max(1e-4, 0.5 * diag / np.sqrt(len(pts)))


def _capture_colors(result, capture):
    """Colours of the reference image for a depth map without colours, when sizes match."""
    if capture is None or result.colors is not None:
        return result.colors
    try:
        frames = capture.frames_of(result.camera.name)
        if frames:
            img = capture.image(frames[0])
            if img.shape[:2] == result.depth.shape:
                return img
    except Exception:  # noqa: BLE001 - colours are optional; the geometry still imports
        return None
    return None


def import_points(points, name, colors=None, normals=None, collection=RESULTS_COLLECTION,
                  radius=None, metadata=None):
    """A point cloud object: vertex-only mesh + Geometry Nodes points (shown and rendered)."""
    me = mesh_from_arrays(name, points, colors=colors, normals=normals)
    obj = _object(name, me, collection, metadata)
    mod = obj.modifiers.new("ScanLab Points", "NODES")
    mod.node_group = points_node_group(radius or _point_radius(points))
    return obj


def import_result(result, name, collection=RESULTS_COLLECTION, capture=None, metadata=None):
    """Turn a result from ``core/results.py`` into a Blender object.

    Parameters
    ----------
    result : DepthMap, PointCloud, Mesh, VoxelGrid, NormalMap or CameraSet
    name : str
        Object name (Blender adds a suffix if it is taken).
    collection : str
        Collection to put the object in (created and linked to the scene if needed).
    capture : core.capture.Capture, optional
        Supplies colours (the reference image) for a depth map that has none.
    metadata : dict, optional
        Stored as custom properties on the object (non-scalars as JSON strings).

    Returns
    -------
    bpy.types.Object
        A mesh object (depth maps become a mesh without triangles across depth jumps;
        point clouds and voxels a vertex mesh with a Geometry Nodes modifier; normal maps a
        mesh of the integrated depth coloured by the normals when depth is known, else an empty
        mesh; either way the normals also become an image named in ``normal_image``).
    """
    meta = {"scanlab_result": getattr(result, "kind", type(result).__name__)}
    meta.update(metadata or {})
    if isinstance(result, R.DepthMap):
        colors = _capture_colors(result, capture)
        if colors is not None and colors is not result.colors:
            result = R.DepthMap(result.depth, result.camera, result.disparity, colors,
                                result.mask, result.extras)
        m = result.to_mesh()
        return _object(name, mesh_from_arrays(name, m.vertices, m.faces, m.colors), collection,
                       meta)
    if isinstance(result, R.Mesh):
        return _object(name, mesh_from_arrays(name, result.vertices, result.faces, result.colors,
                                              result.normals), collection, meta)
    if isinstance(result, R.PointCloud):
        return import_points(result.points, name, result.colors, result.normals, collection,
                             metadata=meta)
    if isinstance(result, R.VoxelGrid):
        sp = result.surface_points()
        meta["voxel_size"] = float(result.voxel_size)
        me = mesh_from_arrays(name, sp.points, colors=sp.colors)
        obj = _object(name, me, collection, meta)
        mod = obj.modifiers.new("ScanLab Voxels", "NODES")
        mod.node_group = voxels_node_group(float(result.voxel_size))
        return obj
    if isinstance(result, R.NormalMap):
        image = import_normal_image(result.normals, f"{name} normals", result.mask)
        meta["normal_image"] = image.name
        if result.depth is not None:
            dm = R.DepthMap(result.depth, result.camera, mask=result.mask,
                            colors=0.5 + 0.5 * np.nan_to_num(result.normals))
            m = dm.to_mesh()
            return _object(name, mesh_from_arrays(name, m.vertices, m.faces, m.colors),
                           collection, meta)
        valid = np.ones(result.normals.shape[:2], bool) if result.mask is None else result.mask
        pts = np.zeros((0, 3))
        obj = _object(name, mesh_from_arrays(name, pts), collection, meta)
        obj["scanlab_pixels"] = int(valid.sum())
        return obj
    if isinstance(result, R.CameraSet):
        obj = import_points(result.points.points, name, result.points.colors,
                            collection=collection, metadata=meta)
        for cam in result.cameras:
            import_camera(cam, collection=collection, parent=obj)
        return obj
    raise InputError(f"cannot import a {type(result).__name__}; ScanLab imports DepthMap, "
                     "PointCloud, Mesh, VoxelGrid, NormalMap and CameraSet")


def import_camera(camera, collection=RESULTS_COLLECTION, parent=None):
    """A Blender camera object that renders ``camera`` (the scene's resolution is kept)."""
    from .convert import camera_to_blender

    scene = bpy.context.scene
    r = scene.render
    saved = (r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x,
             r.pixel_aspect_y)
    data = bpy.data.cameras.new(camera.name)
    obj = bpy.data.objects.new(camera.name, data)
    results_collection(collection).objects.link(obj)
    try:
        camera_to_blender(camera, obj, scene)
    finally:
        (r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x,
         r.pixel_aspect_y) = saved
    if parent is not None:
        mw = obj.matrix_world.copy()
        obj.parent = parent
        obj.matrix_parent_inverse = parent.matrix_world.inverted()
        obj.matrix_world = mw
    return obj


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


def import_image(array, name):
    """A float image datablock of an (H, W) or (H, W, 3) array (e.g. a disparity or error map)."""
    a = np.nan_to_num(np.asarray(array, dtype=np.float32))
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    h, w = a.shape[:2]
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[:, :, :3] = a[:, :, :3]
    img = bpy.data.images.new(name, w, h, float_buffer=True, alpha=True)
    img.colorspace_settings.is_data = True
    img.pixels.foreach_set(rgba[::-1].ravel())
    img.update()
    return img


def import_ply(path, name=None, collection=RESULTS_COLLECTION):
    """Import a PLY (from ScanLab or elsewhere) with :func:`core.io.ply.read_ply`.

    Faces make a mesh; without faces it is a point cloud. Colours become the ``Col`` attribute.
    """
    data = read_ply(path)
    name = name or os.path.splitext(os.path.basename(os.fspath(path)))[0]
    meta = {"scanlab_source": os.path.abspath(os.fspath(path))}
    if "faces" in data and len(data["faces"]):
        return import_result(R.Mesh(data["points"], data["faces"], data.get("colors"),
                                    data.get("normals")), name, collection, metadata=meta)
    return import_result(R.PointCloud(data["points"], data.get("colors"), data.get("normals")),
                         name, collection, metadata=meta)


def remove_result(obj):
    """Delete an imported result object and its mesh."""
    me = obj.data if obj.type == "MESH" else None
    bpy.data.objects.remove(obj, do_unlink=True)
    if me is not None and me.users == 0:
        bpy.data.meshes.remove(me)

