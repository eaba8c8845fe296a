"""Scene set-up: an empty Cycles scene, and the object to scan from a file, a .blend or an asset."""

import os

import bpy
import numpy as np

from ..core.errors import InputError
from . import compat
from .signals import deferred

#: Mesh file types and the Blender importer used for each (default axes, as the importer has them).
MESH_EXTENSIONS = (".obj", ".ply", ".stl", ".glb", ".gltf")


def reset_scene():
    """Replace the open file by an empty factory scene set up for Cycles on the CPU.

    Preferences and registered add-ons are kept (``read_homefile``, not ``read_factory_settings``).
    A neutral grey world gives the soft fill light every rig relies on for texture in shadows.

    Returns
    -------
    bpy.types.Scene
    """
    with deferred("reset-scene"):  # a Ctrl-C while Blender loads its scripts: a traceback
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.use_denoising = False
    scene.world = uniform_world("ScanLab World", 0.3, 1.0)
    return scene


def uniform_world(name, grey, strength):
    """A new world of one uniform grey, for Cycles (Background node) and the viewport alike.

    Parameters
    ----------
    name : str
    grey : float
        Linear value of each of R, G and B.
    strength : float
        Background strength (0: a black world that lights nothing).

    Returns
    -------
    bpy.types.World
    """
    world = bpy.data.worlds.new(name)
    bg = compat.node_tree(world).nodes.get("Background")
    if bg is not None:
        bg.inputs["Color"].default_value = (grey, grey, grey, 1.0)
        bg.inputs["Strength"].default_value = strength
    world.color = (grey, grey, grey)
    return world


def _new_objects(before):
    return [o for o in bpy.data.objects if o.name not in before]


def _join_meshes(meshes):
    """Join several imported mesh objects into the first, keeping their world positions."""
    target = meshes[0]
    with bpy.context.temp_override(active_object=target, object=target,
                                   selected_objects=meshes, selected_editable_objects=meshes):
        bpy.ops.object.join()
    return target


def load_object(spec, object_name=None):
    """Bring the object to scan into the current scene.

    Parameters
    ----------
    spec : str
        A mesh file (.obj, .ply, .stl, .glb, .gltf), imported with Blender's own importer and its
        default axes; a .blend file (then ``object_name`` is required); or the name of a built-in
        asset (:data:`scanlab.addon.assets.ASSETS`).
    object_name : str, optional
        The object to append from a .blend file.

    Returns
    -------
    bpy.types.Object
        The object, where the file put it (several meshes in one file are joined into one).

    Raises
    ------
    InputError
        Missing file, unknown extension, unknown asset or object name; the message lists what
        exists.
    """
    from . import assets

    spec = os.fspath(spec)
    ext = os.path.splitext(spec)[1].lower()
    if not ext and not os.path.exists(spec):
        if spec in assets.ASSETS:
            return assets.build_asset(spec)
        raise InputError(f"{spec!r} is neither a file nor a built-in asset; assets are "
                         f"{', '.join(assets.ASSETS)}; files may be "
                         f"{', '.join(MESH_EXTENSIONS)} or .blend")
    if ext not in MESH_EXTENSIONS + (".blend",):
        raise InputError(f"{spec}: unsupported file type {ext or '(none)'!r}; use one of "
                         f"{', '.join(MESH_EXTENSIONS)}, .blend, or an asset name "
                         f"({', '.join(assets.ASSETS)})")
    if not os.path.isfile(spec):
        raise InputError(f"file {spec} does not exist")
    path = os.path.abspath(spec)
    if ext == ".blend":
        return _append_from_blend(path, object_name)
    if object_name is not None:
        raise InputError(f"object_name={object_name!r} only applies to .blend files, not {ext}")
    before = set(o.name for o in bpy.data.objects)
    try:
        with deferred("load-object"):  # an importer interrupted halfway prints a traceback
            _import_mesh(path, ext)
    except RuntimeError as err:
        raise InputError(f"Blender could not import {spec}: {str(err).strip()}") from None
    meshes = [o for o in _new_objects(before) if o.type == "MESH"]
    if not meshes:
        raise InputError(f"{spec} contains no mesh")
    obj = meshes[0] if len(meshes) == 1 else _join_meshes(meshes)
    bpy.context.view_layer.update()
    check_geometry(obj, spec)
    return obj


def evaluated_triangles(obj, what=None):
    """The evaluated mesh of ``obj`` (with its modifiers, as the capture renders and samples
    it), in object coordinates.

    Returns
    -------
    vertices : (N, 3) float64
    triangles : (M, 3) int32
        Vertex indices of the loop triangles.

    Raises
    ------
    InputError
        The mesh has no vertices (``what``, when given, starts the message).
    RuntimeError
        ``obj`` has no mesh to evaluate (from ``Object.to_mesh``).
    """
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        n = len(me.vertices)
        if n == 0:
            raise InputError(f"{what + ': ' if what else ''}object {obj.name!r} has no vertices")
        co = np.empty(n * 3, np.float32)
        me.vertices.foreach_get("co", co)
        me.calc_loop_triangles()
        tri = np.empty(len(me.loop_triangles) * 3, np.int32)
        me.loop_triangles.foreach_get("vertices", tri)
    finally:
        ev.to_mesh_clear()
    return co.reshape(-1, 3).astype(np.float64), tri.reshape(-1, 3)


def check_geometry(obj, what):
    """Refuse a mesh object a capture cannot use: no vertices, NaN or infinite coordinates
    (the bounds would be NaN), or no triangle of positive area (nothing to render or sample).

    Raises
    ------
    InputError
        Naming ``what`` (the file or object) and the defect.
    """
    try:
        co, tri = evaluated_triangles(obj, what)
    except RuntimeError:
        return  # not something with a surface to check here; the capture reports it
    M = np.array(obj.matrix_world, dtype=np.float64)
    bad = int((~np.isfinite(co).all(axis=1)).sum())
    if bad:
        raise InputError(f"{what}: object {obj.name!r} has {bad} vertices with NaN or "
                         "infinite coordinates")
    if not np.isfinite(M).all():
        raise InputError(f"{what}: object {obj.name!r} has a non-finite transform")
    co = co @ M[:3, :3].T + M[:3, 3]
    if len(tri):
        a, b, c = co[tri[:, 0]], co[tri[:, 1]], co[tri[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        diag = float(np.linalg.norm(co.max(axis=0) - co.min(axis=0)))
        total = float(area.sum())
    else:
        total, diag = 0.0, 0.0
    if not (total > 1e-12 * max(diag, 1e-300) ** 2) or not np.isfinite(total):
        raise InputError(f"{what}: mesh {obj.name!r} has no triangle of positive area "
                         f"({len(tri)} triangles, all degenerate or none): nothing to scan")


def _import_mesh(path, ext):
    """Blender's importer for ``ext``, after the checks of what would crash it."""
    if ext == ".obj":
        from ..core.io.obj import check_obj
        check_obj(path)  # warns of NaN / inf vertices, which the importer drops silently
        bpy.ops.wm.obj_import(filepath=path)
    elif ext == ".ply":
        # Blender's importer aborts the process on some headers (a count beyond int32)
        from ..core.io.ply import read_ply_header
        read_ply_header(path)  # FileFormatError naming the file and the header line
        bpy.ops.wm.ply_import(filepath=path)
    elif ext == ".stl":
        bpy.ops.wm.stl_import(filepath=path)
    else:
        from ..core.io.gltf import check_gltf
        check_gltf(path)  # Blender's importer crashes on some degenerate primitives
        bpy.ops.import_scene.gltf(filepath=path)


def _append_from_blend(path, object_name):
    try:
        with bpy.data.libraries.load(path, link=False) as (src, _dst):
            available = list(src.objects)
    except OSError as err:  # not a .blend, truncated, or from a newer Blender
        raise InputError(f"Blender cannot read {path}: {str(err).strip()}; save it again "
                         "from Blender") from None
    if object_name is None:
        raise InputError(f"{path} is a .blend file: name the object to scan (--object NAME); "
                         f"it has {', '.join(available) or 'no objects'}")
    if object_name not in available:
        raise InputError(f"{path} has no object {object_name!r}; it has "
                         f"{', '.join(available) or 'no objects'}")
    with bpy.data.libraries.load(path, link=False) as (_src, dst):
        dst.objects = [object_name]
    obj = dst.objects[0]
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.update()
    check_geometry(obj, f"{path} object {object_name!r}")
    return obj
