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
from . import compat
from .materials import node_material

COLOR_ATTRIBUTE = "Col"
RESULTS_COLLECTION = "ScanLab Results"
#: Point attribute holding the normals of oriented points (read by the disc instancing).
NORMAL_ATTRIBUTE = "scanlab_normal"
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
            attr = me.attributes.new(NORMAL_ATTRIBUTE, "FLOAT_VECTOR", "POINT")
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


def _instancing_group(name, instance, rotation=None):
    """Geometry Nodes: each vertex -> a copy of ``instance`` (a node with a ``Mesh`` output),
    turned by ``rotation`` (a node with a ``Rotation`` output) when given; realized, so the
    vertex colour ``Col`` carries over; with the colour material."""
    ng, gin, gout = _io_group(name)
    to_points = ng.nodes.new("GeometryNodeMeshToPoints")
    inst = ng.nodes.new("GeometryNodeInstanceOnPoints")
    realize = ng.nodes.new("GeometryNodeRealizeInstances")
    setmat = ng.nodes.new("GeometryNodeSetMaterial")
    setmat.inputs["Material"].default_value = color_material()
    ng.links.new(gin.outputs[0], to_points.inputs["Mesh"])
    ng.links.new(to_points.outputs["Points"], inst.inputs["Points"])
    ng.links.new(instance(ng).outputs["Mesh"], inst.inputs["Instance"])
    if rotation is not None:
        ng.links.new(rotation(ng).outputs["Rotation"], inst.inputs["Rotation"])
    ng.links.new(inst.outputs["Instances"], realize.inputs["Geometry"])
    ng.links.new(realize.outputs["Geometry"], setmat.inputs["Geometry"])
    ng.links.new(setmat.outputs["Geometry"], gout.inputs[0])
    return ng


def voxels_node_group(size):
    """Geometry Nodes: vertices -> cubes of edge ``size`` (realized, so ``Col`` carries over)."""
    def cube(ng):
        node = ng.nodes.new("GeometryNodeMeshCube")
        node.inputs["Size"].default_value = (size, size, size)
        return node
    return _instancing_group("ScanLab Voxels", cube)



def oriented_points_node_group(radius):
    """Geometry Nodes: vertices -> discs of ``radius`` facing the ``scanlab_normal`` attribute
    (oriented points such as PMVS patches; realized, so ``Col`` carries over)."""
    def disc(ng):
        node = ng.nodes.new("GeometryNodeMeshCircle")
        node.fill_type = "NGON"
        node.inputs["Vertices"].default_value = 8
        node.inputs["Radius"].default_value = radius
        return node

    def facing_normal(ng):
        normal = ng.nodes.new("GeometryNodeInputNamedAttribute")
        normal.data_type = "FLOAT_VECTOR"
        normal.inputs["Name"].default_value = NORMAL_ATTRIBUTE
        align = ng.nodes.new("FunctionNodeAlignRotationToVector")
        align.axis = "Z"  # the disc's own normal
        ng.links.new(normal.outputs["Attribute"], align.inputs["Vector"])
        return align
    return _instancing_group("ScanLab Oriented Points", disc, facing_normal)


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
    """A point cloud object: vertex-only mesh + Geometry Nodes points (shown and rendered);
    with normals, oriented discs facing them (``oriented_points_node_group``)."""
    me = mesh_from_arrays(name, points, colors=colors, normals=normals)
    obj = _object(name, me, collection, metadata)
    mod = obj.modifiers.new("ScanLab Points", "NODES")
    radius = radius or _point_radius(points)
    oriented = normals is not None and NORMAL_ATTRIBUTE in me.attributes
    mod.node_group = oriented_points_node_group(radius) if oriented else points_node_group(radius)
    return obj


def import_result(result, name, collection=RESULTS_COLLECTION, capture=None, metadata=None,
                  texture=None):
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
    texture : (T_h, T_w, 3) float array, optional
        Linear colour of a UV-mapped mesh (attributes ``s``, ``t``): a material showing it.

    Returns
    -------
    bpy.types.Object
        A mesh object (depth maps become a mesh without triangles across depth jumps;
        point clouds and voxels a vertex mesh with a Geometry Nodes modifier; normal maps a
        relief mesh of the integrated depth with UVs and a material showing the normal map and
        albedo (Image Texture > Normal Map > BSDF) when depth is known, else an empty mesh;
        either way the images are named in ``normal_image``, ``tangent_normal_image`` and
        ``albedo_image``, see :func:`normal_map_images`).
    """
    meta = {"scanlab_result": getattr(result, "kind", type(result).__name__)}
    meta.update(metadata or {})
    importer = next((_IMPORTERS[c] for c in type(result).__mro__ if c in _IMPORTERS), None)
    if importer is None:
        raise InputError(f"cannot import a {type(result).__name__}; ScanLab imports "
                         f"{', '.join(c.__name__ for c in _IMPORTERS)}")
    return importer(result, name, collection, meta, capture, texture)


def _import_depth(result, name, collection, meta, capture, texture):
    """A mesh of the depth map without triangles across depth jumps, coloured by the capture's
    reference image when the result has no colours."""
    colors = _capture_colors(result, capture)
    if colors is not None and colors is not result.colors:
        result = R.DepthMap(result.depth, result.camera, result.disparity, colors,
                            result.mask, result.extras)
    m = result.to_mesh()
    return _object(name, mesh_from_arrays(name, m.vertices, m.faces, m.colors), collection, meta)


def _import_mesh(result, name, collection, meta, capture, texture):
    return _mesh_object(result, name, collection, meta, texture)


def _import_points(result, name, collection, meta, capture, texture):
    return import_points(result.points, name, result.colors, result.normals, collection,
                         metadata=meta)


def _import_voxels(result, name, collection, meta, capture, texture):
    """The surface voxels as cubes (Geometry Nodes); the coloured marching-cubes surface, when
    the method made one, as a second object parented to it."""
    sp = result.surface_points()
    meta["voxel_size"] = float(result.voxel_size)
    me = mesh_from_arrays(name, sp.points, colors=sp.colors)
    obj = _object(name, me, collection, meta)
    mod = obj.modifiers.new("ScanLab Voxels", "NODES")
    mod.node_group = voxels_node_group(float(result.voxel_size))
    mesh = result.extras.get("mesh")
    if isinstance(mesh, R.Mesh):
        child = _mesh_object(mesh, f"{name} mesh", collection,
                             dict(meta, scanlab_result="mesh"), None)
        child.parent = obj
        obj["scanlab_mesh_object"] = child.name
    return obj


def _import_normals(result, name, collection, meta, capture, texture):
    """A relief mesh of the integrated depth with the normal-map material, or an empty mesh
    holding the images' names when there is no depth."""
    images = normal_map_images(result, name)
    meta.update({f"{k}_image": img.name for k, img in images.items()})
    if result.depth is not None:
        return _relief_object(result, name, images, collection, meta)
    valid = np.ones(result.normals.shape[:2], bool) if result.mask is None else result.mask
    obj = _object(name, mesh_from_arrays(name, np.zeros((0, 3))), collection, meta)
    obj["scanlab_pixels"] = int(valid.sum())
    return obj


def _import_cameras(result, name, collection, meta, capture, texture):
    """The sparse points, a camera object per pose parented to them, and the camera paths."""
    obj = import_points(result.points.points, name, result.points.colors,
                        collection=collection, metadata=meta)
    # photographs: each recovered camera shows its photo as background image
    images_dir = result.extras.get("images_dir")
    for cam in result.cameras:
        photo = os.path.join(images_dir, cam.name) if images_dir else None
        import_camera(cam, collection=collection, parent=obj,
                      background=photo if photo and os.path.isfile(photo) else None)
    _camera_set_paths(result, name, obj, collection, capture)
    return obj


#: Result type -> its importer ``(result, name, collection, meta, capture, texture) -> Object``
#: (the most derived type that is listed wins).
_IMPORTERS = {R.DepthMap: _import_depth, R.Mesh: _import_mesh, R.PointCloud: _import_points,
              R.VoxelGrid: _import_voxels, R.NormalMap: _import_normals,
              R.CameraSet: _import_cameras}


def _camera_set_paths(result, name, obj, collection, capture):
    """Beside a CameraSet's points ``obj``: the animated camera and the camera paths.

    The recovered path always; the true path when ``capture`` holds the true poses of the
    same cameras (by name). Their names are stored on ``obj`` (``scanlab_animated_camera``,
    ``scanlab_recovered_path``, ``scanlab_true_path``)."""
    anim = import_animated_camera(result.cameras, f"{name} camera", collection, parent=obj)
    obj["scanlab_animated_camera"] = anim.name
    centres = np.array([c.center for c in result.cameras])
    rec = import_polyline(centres, f"{name} recovered path", collection, parent=obj)
    obj["scanlab_recovered_path"] = rec.name
    if capture is not None and capture.meta.get("true_poses", True):
        names = {c.name for c in capture.cameras}
        if all(c.name in names for c in result.cameras):
            true = np.array([capture.camera(c.name).center for c in result.cameras])
            path = import_polyline(true, f"{name} true path", collection, parent=obj)
            obj["scanlab_true_path"] = path.name


def import_polyline(points, name, collection=RESULTS_COLLECTION, parent=None):
    """An open polyline (a mesh of N vertices and N - 1 edges) through ``points``.

    Parameters
    ----------
    points : (N, 3) float
        World coordinates (metres), in path order.
    """
    v = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        raise InputError(f"{name}: path points contain NaN or inf")
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
    if len(v) > 1:
        me.edges.add(len(v) - 1)
        idx = np.arange(len(v), dtype=np.int32)
        me.edges.foreach_set("vertices", np.stack([idx[:-1], idx[1:]], axis=1).ravel())
    me.update()
    obj = _object(name, me, collection, {"scanlab_result": "path"})
    if parent is not None:
        obj.parent = parent
        obj.matrix_parent_inverse = parent.matrix_world.inverted()
    return obj


def import_animated_camera(cameras, name, collection=RESULTS_COLLECTION, parent=None):
    """One camera object moving through ``cameras``: a pose keyframe per view.

    View i is keyframed at scene frame ``frame_start + i`` (stored as ``scanlab_frame_start``);
    the scene's frame range is extended to cover the views. Lens and shifts are those of the
    first camera. Rotations are quaternions kept on one hemisphere, so that the motion between
    keys is the short way round.
    """
    from mathutils import Quaternion

    from .convert import camera_to_blender

    scene = bpy.context.scene
    obj = import_camera(cameras[0], collection=collection, parent=parent)
    obj.name = name
    obj.rotation_mode = "QUATERNION"
    start = scene.frame_start
    r = scene.render
    saved = (r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x,
             r.pixel_aspect_y)
    prev = None
    try:
        for i, cam in enumerate(cameras):                 # loop over views
            camera_to_blender(cam, obj, scene)
            q = Quaternion(obj.rotation_quaternion)
            if prev is not None and q.dot(prev) < 0:
                obj.rotation_quaternion = -q
            prev = Quaternion(obj.rotation_quaternion)
            obj.keyframe_insert("location", frame=start + i)
            obj.keyframe_insert("rotation_quaternion", frame=start + i)
        camera_to_blender(cameras[0], obj, scene)         # the lens of the first view
    finally:
        (r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x,
         r.pixel_aspect_y) = saved
    scene.frame_end = max(scene.frame_end, start + len(cameras) - 1)
    obj["scanlab_frame_start"] = start
    obj["scanlab_result"] = "animated_camera"
    return obj


def import_camera(camera, collection=RESULTS_COLLECTION, parent=None, background=None):
    """A Blender camera object that renders ``camera`` (the scene's resolution is kept).

    ``background``: an image file shown behind the camera's view (its photograph)."""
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
    if background is not None:
        bg = data.background_images.new()
        bg.image = bpy.data.images.load(os.fspath(background), check_existing=True)
        bg.frame_method = "FIT"
        data.show_background_images = True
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


def import_ply(path, name=None, collection=RESULTS_COLLECTION):
    """Import a PLY (from ScanLab or elsewhere) with :func:`core.io.ply.read_ply`.

    Faces make a mesh; without faces it is a point cloud. Colours become the ``Col`` attribute;
    ``s``, ``t`` the UV map, with ``<stem>_texture.png`` beside the file on a material.
    """
    data = read_ply(path)
    name = name or os.path.splitext(os.path.basename(os.fspath(path)))[0]
    meta = {"scanlab_source": os.path.abspath(os.fspath(path))}
    if "faces" in data and len(data["faces"]):
        attrs = {k: data[k] for k in ("s", "t") + MESH_SCALARS if k in data}
        texture = _texture_beside(path) if "s" in attrs and "t" in attrs else None
        return import_result(R.Mesh(data["points"], data["faces"], data.get("colors"),
                                    data.get("normals"), attrs), name, collection,
                             metadata=meta, texture=texture)
    return import_result(R.PointCloud(data["points"], data.get("colors"), data.get("normals")),
                         name, collection, metadata=meta)


# --- normal maps ----------------------------------------------------------------------------
def normal_map_images(result, name):
    """The images of a :class:`~scanlab.core.results.NormalMap`, packed into the .blend.

    Returns
    -------
    dict of str -> bpy.types.Image
        ``normal``: world normals as ``0.5 + 0.5 n`` (Non-Color, black outside the object);
        ``tangent_normal``: the tangent space of the image plane
        (:func:`core.photometric.normal_maps.tangent_space_normals`, flat outside), for a plane
        facing the camera (:func:`import_normal_plane`) or any UV-mapped surface whose tangent
        frame follows image right / up; ``albedo`` (linear colour) when the result has one.
        Rows are stored bottom-up, so UV (0, 0) is the image's bottom-left corner.
    """
    from ..core.photometric.normal_maps import encode_normals, tangent_space_normals
    images = {"normal": import_normal_image(result.normals, f"{name} normals", result.mask)}
    ts = tangent_space_normals(result.normals, result.camera, result.mask)
    images["tangent_normal"] = import_image(encode_normals(ts), f"{name} tangent normals")
    if result.albedo is not None:
        images["albedo"] = import_image(result.albedo, f"{name} albedo", is_data=False)
    for img in images.values():
        img.pack()  # generated images are not saved with the .blend otherwise
    return images


def _empty_node_material(name):
    """A new material (a new name even if ``name`` exists) with an empty node tree."""
    mat = bpy.data.materials.new(name)
    compat.node_tree(mat).nodes.clear()
    return mat, mat.node_tree


def normal_map_material(name, normal_image, albedo_image=None, space="OBJECT", uv_map=None):
    """A material: UV > Image Texture (normals, Non-Color) > Normal Map (``space``) > Diffuse
    BSDF, whose colour is the albedo image (UV) or 0.8 grey.

    ``space`` is ``OBJECT`` for the world-normal image on the relief mesh (its vertices are in
    world coordinates, so object space is world space until it is moved, and moving it carries
    the normals along), ``TANGENT`` for the tangent-space image on a plane or UV-mapped mesh.
    The Diffuse BSDF makes a photometric-stereo result render as the dome saw the object.
    ``uv_map`` names the UV map the images and tangents follow (default :data:`UV_MAP`).
    """
    uv_map = uv_map or UV_MAP
    mat, nt = _empty_node_material(name)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Roughness"].default_value = 0.0
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = uv_map
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = normal_image
    tex.extension = "EXTEND"
    nmap = nt.nodes.new("ShaderNodeNormalMap")
    nmap.space = space
    nmap.uv_map = uv_map
    nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], nmap.inputs["Color"])
    nt.links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    if albedo_image is not None:
        alb = nt.nodes.new("ShaderNodeTexImage")
        alb.image = albedo_image
        alb.extension = "EXTEND"
        nt.links.new(uv.outputs["UV"], alb.inputs["Vector"])
        nt.links.new(alb.outputs["Color"], bsdf.inputs["Color"])
    else:
        bsdf.inputs["Color"].default_value = (0.8, 0.8, 0.8, 1.0)
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


#: UV map of imported normal-map meshes: pixel centres of the reference camera's image.
UV_MAP = "UVMap"


def _set_uvs(me, loop_uvs):
    layer = me.uv_layers.new(name=UV_MAP)
    layer.data.foreach_set("uv", np.asarray(loop_uvs, np.float32).ravel())
    return layer


def _relief_object(result, name, images, collection, meta):
    """The integrated depth as a mesh with a UV per pixel centre and the normal-map material."""
    dm = R.DepthMap(result.depth, result.camera, mask=result.mask,
                    colors=0.5 + 0.5 * np.nan_to_num(result.normals))
    m = dm.to_mesh()
    me = mesh_from_arrays(name, m.vertices, m.faces, m.colors)
    h, w = result.depth.shape
    rows, cols = np.nonzero(dm.valid())  # the vertex order of DepthMap.to_mesh
    uv = np.stack([(cols + 0.5) / w, 1.0 - (rows + 0.5) / h], axis=1)
    if len(m.faces):
        _set_uvs(me, uv[np.asarray(m.faces).ravel()])
    me.materials[0] = normal_map_material(f"{name} normal map", images["normal"],
                                          images.get("albedo"), space="OBJECT")
    return _object(name, me, collection, meta)


def import_normal_plane(result, name, collection=RESULTS_COLLECTION, distance=None):
    """A plane facing the result's camera that shades like the relief: the tangent-space map.

    The plane spans the camera's image at ``distance`` (default: the median depth of the
    result, else 1 m) along the optical axis, so seen from the camera it covers the image
    exactly; its UVs run along image right and up, the tangent frame
    :func:`core.photometric.normal_maps.tangent_space_normals` encodes. Copy its material
    (or the ``tangent_normal`` image with a Normal Map node in Tangent space) onto any
    UV-mapped surface.

    Returns
    -------
    bpy.types.Object
        A 4-vertex mesh in world coordinates with the material
        ``<name> tangent normal map``.
    """
    from ..core.photometric.normal_maps import camera_plane_frame
    cam = result.camera
    if distance is None:
        ok = np.isfinite(result.depth) if result.depth is not None else None
        distance = float(np.median(result.depth[ok])) if ok is not None and ok.any() else 1.0
    if not distance > 0:
        raise InputError(f"the plane distance must be positive, got {distance}")
    images = normal_map_images(result, name)
    w, h = cam.width, cam.height
    corners = np.array([[-0.5, h - 0.5], [w - 0.5, h - 0.5], [w - 0.5, -0.5], [-0.5, -0.5]])
    o, d = cam.pixel_rays(corners)
    axis = np.asarray(cam.R, np.float64)[2]
    verts = o + d * (distance / (d @ axis))[:, None]  # on the plane at camera z = distance
    me = mesh_from_arrays(name, verts, np.array([[0, 1, 2], [0, 2, 3]]))
    _set_uvs(me, np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]]))
    me.materials[0] = normal_map_material(f"{name} tangent normal map",
                                          images["tangent_normal"], images.get("albedo"),
                                          space="TANGENT")
    obj = _object(name, me, collection, {"scanlab_result": "normal_plane",
                                         **{f"{k}_image": i.name for k, i in images.items()}})
    frame = camera_plane_frame(cam)
    obj["scanlab_tangent_frame"] = json.dumps(frame.tolist())
    return obj


# --- meshes: UVs, per-vertex scalars, baked texture -----------------------------------------
#: Per-vertex scalars of fused meshes stored as float point attributes for inspection: the
#: TSDF's accumulated weight (its certainty) and the Poisson sampling density.
MESH_SCALARS = ("weight", "density")


def _mesh_object(result, name, collection, meta, texture=None):
    """A mesh result as an object: smooth shaded, ``s``/``t`` attributes as the UV map,
    ``weight``/``density`` as point attributes, the baked ``texture`` on a material."""
    me = mesh_from_arrays(name, result.vertices, result.faces, result.colors, result.normals)
    attrs = result.attributes or {}
    n = len(me.vertices)
    if "s" in attrs and "t" in attrs and len(me.loops):
        st = np.stack([np.asarray(attrs["s"]), np.asarray(attrs["t"])], axis=1)
        _set_uvs(me, st[np.asarray(result.faces, np.int64).ravel()])  # loops follow the faces
    for key in MESH_SCALARS:
        if key in attrs and np.shape(attrs[key]) == (n,):
            attr = me.attributes.new(key, "FLOAT", "POINT")
            attr.data.foreach_set("value", np.nan_to_num(np.asarray(attrs[key], np.float32)))
    if len(me.polygons):
        me.shade_smooth()
    if texture is not None:
        if not me.uv_layers:
            raise InputError(f"{name}: a texture needs texture coordinates (s, t) on the mesh")
        image = import_image(texture, f"{name} texture", is_data=False)
        image.pack()  # generated images are not saved with the .blend otherwise
        me.materials[0] = texture_material(f"{name} texture", image)
        meta = dict(meta, texture_image=image.name)
    return _object(name, me, collection, meta)


def _texture_beside(path):
    """The linear colour of ``<stem>_texture.png`` next to a mesh file (as
    :func:`core.surface.write_textured` names it), or None."""
    from ..core.io.images import read_image, srgb_to_linear
    png = os.path.splitext(os.fspath(path))[0] + "_texture.png"
    if not os.path.isfile(png):
        return None
    img = read_image(png)
    return srgb_to_linear(img if img.ndim == 3 else np.repeat(img[:, :, None], 3, axis=2))[..., :3]


def texture_material(name, image):
    """A material: UV map > Image Texture (linear colour) > Principled BSDF base colour."""
    mat, nt = _empty_node_material(name)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Roughness"].default_value = 1.0
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = UV_MAP  # the map _mesh_object makes from the s, t attributes
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = image
    nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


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
    from ..core.photometric.normal_maps import bake_to_uvs, encode_normals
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
