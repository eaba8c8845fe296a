"""Stereo-array rig: ``cameras`` parallel cameras on a horizontal line, equal baselines
(multi-baseline stereo after Okutomi and Kanade).

The line is centred on the target and looks at it from the front (-Y) and
:data:`.stereo.ELEVATION_DEG` above, like the stereo rig; every camera looks along the same
direction. The first camera ``cam_00`` (leftmost) is the reference: the baselines to it are
``b, 2 b, ..., (N - 1) b``, and it alone gets ground truth unless the rig is given a list.
``baseline = 0`` means 1/16 of the camera distance. The distance is the smallest at which the
object's vertices, scaled by ``margin`` about its bounding-box centre, lie inside every image.
"""

import math

import numpy as np
from mathutils import Matrix

from . import DERIVED_PROP, add_key_light, look_matrix, new_camera, rig_cameras, target_bounds, \
    target_points
from .stereo import ELEVATION_DEG, framing_distance

NAME_FORMAT = "cam_{:02d}"


def _poses(d, b, n):
    """Camera-to-rig matrices of ``n`` parallel cameras at distance ``d``, spacing ``b``."""
    el = math.radians(ELEVATION_DEG)
    back = np.array([0.0, -math.cos(el), math.sin(el)])  # from the centre towards the cameras
    right = np.array([1.0, 0.0, 0.0])
    return [look_matrix(d * back + (i - (n - 1) / 2.0) * b * right,
                        d * back + (i - (n - 1) / 2.0) * b * right - back) for i in range(n)]


def layout(points, settings):
    """(distance, baseline) at which ``points`` (N, 3) relative to the object centre (scaled
    by the margin) lie inside every image (bisection on the distance)."""
    def baseline(d):
        return settings["baseline"] or d / 16.0

    d = framing_distance(points, lambda d: _poses(d, baseline(d), settings["cameras"]),
                         settings, "the object cannot be framed by the stereo array: reduce "
                         "the baseline or the number of cameras, or use a shorter focal length")
    return d, baseline(d)


def build(root, target, settings):
    """Place the root at the target centre and add the cameras and a key light."""
    lo, hi = target_bounds(target)
    centre = (lo + hi) / 2.0
    points = (target_points(target) - centre) * settings["margin"]
    d, b = layout(points, settings)
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = float(np.maximum(hi - lo, 1e-3).max()) * 0.25
    for i, m in enumerate(_poses(d, b, settings["cameras"])):
        new_camera(root, NAME_FORMAT.format(i), i, m, settings["focal_mm"],
                   clip_end=max(100.0, 20.0 * d), clip_start=min(0.1, d / 100.0),
                   display_size=0.15 * d)
    root[DERIVED_PROP] = {"baseline": b, "distance": d, "baseline_auto": not settings["baseline"]}
    add_key_light(root, d, direction=(-0.5, -0.6, 1.0))


def frames(root):
    """One frame per camera, left to right."""
    return [{"camera": cam, "lights": None, "object_matrix": None, "keys": {},
             "name": cam["scanlab_name"]} for cam in rig_cameras(root)]
