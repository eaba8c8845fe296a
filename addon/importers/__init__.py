"""Result types -> Blender objects, in a "ScanLab Results" collection.

One module per result kind (``depth``, ``mesh``, ``points``, ``voxels``, ``normals``,
``cameras``), the Geometry Nodes groups in ``nodes``, the building blocks (meshes from arrays,
objects, images) in ``objects``, the Cycles normal-map bake in ``bake``; the materials live in
``addon/materials.py``. :func:`import_result` picks the importer from :data:`_IMPORTERS`.

Geometry goes in through ``vertices.add`` + ``foreach_set`` (never per-vertex Python). Colours
are a FLOAT_COLOR point attribute ``Col`` shown by a shared material. Point clouds and voxel
grids get a Geometry Nodes modifier so that they show (and render) as points / cubes.
"""

import os

from ...core import results as R
from ...core.errors import InputError
from ...core.io.ply import read_ply
from ..materials import (COLOR_ATTRIBUTE, UV_MAP, color_material, normal_map_material,
                         texture_material)
from .bake import bake_normal_map
from .cameras import _import_cameras, import_animated_camera, import_camera, import_polyline
from .depth import _import_depth
from .mesh import MESH_SCALARS, _import_mesh, _texture_beside
from .nodes import oriented_points_node_group, points_node_group, voxels_node_group
from .normals import _import_normals, import_normal_plane, normal_map_images
from .objects import (NORMAL_ATTRIBUTE, RESULTS_COLLECTION, import_image, import_normal_image,
                      mesh_from_arrays, results_collection)
from .points import _import_points, import_points
from .voxels import _import_voxels

__all__ = ["COLOR_ATTRIBUTE", "MESH_SCALARS", "NORMAL_ATTRIBUTE", "RESULTS_COLLECTION", "UV_MAP",
           "bake_normal_map", "color_material", "import_animated_camera", "import_camera",
           "import_image", "import_normal_image", "import_normal_plane", "import_ply",
           "import_points", "import_polyline", "import_result", "mesh_from_arrays",
           "normal_map_images", "normal_map_material", "oriented_points_node_group",
           "points_node_group", "results_collection", "texture_material", "voxels_node_group"]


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


#: Result type -> its importer ``(result, name, collection, meta, capture, texture) -> Object``
#: (the most derived type that is listed wins).
_IMPORTERS = {R.DepthMap: _import_depth, R.Mesh: _import_mesh, R.PointCloud: _import_points,
              R.VoxelGrid: _import_voxels, R.NormalMap: _import_normals,
              R.CameraSet: _import_cameras}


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
