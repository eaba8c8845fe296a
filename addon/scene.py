"""Scene set-up: an empty Cycles scene, and the object to scan from a file, a .blend or an asset."""

import os

import bpy

from ..core.errors import InputError
from .signals import defer_sigint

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
    with defer_sigint():  # a Ctrl-C while Blender loads its scripts would print a traceback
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
    if world.node_tree is None:  # Blender < 5 starts without nodes
        world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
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
        if ext == ".obj":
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
    except RuntimeError as err:
        raise InputError(f"Blender could not import {spec}: {str(err).strip()}") from None
    meshes = [o for o in _new_objects(before) if o.type == "MESH"]
    if not meshes:
        raise InputError(f"{spec} contains no mesh")
    obj = meshes[0] if len(meshes) == 1 else _join_meshes(meshes)
    bpy.context.view_layer.update()
    return obj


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
    return obj
