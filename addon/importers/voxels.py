"""Voxel grids -> the surface voxels as cubes, with the marching-cubes surface as a child."""

from ...core import results as R
from .mesh import _mesh_object
from .nodes import voxels_node_group
from .objects import _object, mesh_from_arrays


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
