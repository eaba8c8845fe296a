"""Point clouds -> a vertex mesh with a Geometry Nodes modifier (points, or discs facing the
normals)."""

import numpy as np

from .nodes import oriented_points_node_group, points_node_group
from .objects import NORMAL_ATTRIBUTE, RESULTS_COLLECTION, _object, mesh_from_arrays


def _point_radius(points):
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return 0.005
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    # about the spacing of N points on a surface of that size
    return max(1e-4, 0.5 * diag / np.sqrt(len(pts)))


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


def _import_points(result, name, collection, meta, capture, texture):
    return import_points(result.points, name, result.colors, result.normals, collection,
                         metadata=meta)
