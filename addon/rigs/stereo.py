"""Stereo rig: two cameras side by side (parallel, or each turned inward by ``toe_in_deg``;
``right_rise``, ``right_pitch_deg`` and ``right_roll_deg`` give the right camera a general
relative pose).

The pair looks at the target's bounding-box centre from the front (-Y) and :data:`ELEVATION_DEG`
above; the distance is the smallest at which the object's vertices, scaled by ``margin`` about
its bounding-box centre, lie inside both images.
``baseline = 0`` means 1/8 of the camera distance. A sun light above and to the left of the
cameras lights the object; the scene's world gives the fill.
"""

import math

import numpy as np
from mathutils import Matrix

from . import (DERIVED_PROP, SENSOR_MM, add_key_light, look_matrix, new_camera, rig_cameras,
               target_bounds, target_points)
from ...core.errors import InputError
from ..convert import fov_half_angles

#: Height of the viewpoint above the target centre, as an angle (degrees).
ELEVATION_DEG = 20.0
NAMES = ("left", "right")


def _poses(d, b, toe, settings=None):
    """Camera-to-rig matrices (4, 4) of both cameras at distance d with baseline b; the right
    one then displaced and turned by the rig's general-pose settings (``right_*``)."""
    el = math.radians(ELEVATION_DEG)
    back = np.array([0.0, -math.cos(el), math.sin(el)])  # from the centre towards the cameras
    right = np.array([1.0, 0.0, 0.0])
    s = settings or {}
    out = []
    for side in (-1.0, 1.0):
        eye = d * back + side * b / 2.0 * right
        # toe-in: turn about the camera's own up axis towards the centre line
        m = look_matrix(eye, eye - back) @ Matrix.Rotation(side * toe, 4, "Y")
        if side > 0:
            m = m @ Matrix.Translation((0.0, s.get("right_rise", 0.0) * b, 0.0)) \
                @ Matrix.Rotation(math.radians(s.get("right_pitch_deg", 0.0)), 4, "X") \
                @ Matrix.Rotation(math.radians(s.get("right_roll_deg", 0.0)), 4, "Z")
        out.append(m)
    return out


def _fits(corners, poses, tx, ty):
    for m in poses:
        M = np.array(m)
        Xc = (corners - M[:3, 3]) @ M[:3, :3]  # rig -> Blender camera axes (x right, y up, -z fwd)
        z = -Xc[:, 2]
        if np.any(z <= 0) or np.any(np.abs(Xc[:, 0]) > tx * z) or np.any(np.abs(Xc[:, 1]) > ty * z):
            return False
    return True


def framing_distance(points, poses_at, settings, failure):
    """Smallest camera distance (metres) at which ``points`` (N, 3), relative to the object's
    centre, lie inside every image of the cameras ``poses_at(distance)`` (camera-to-rig
    matrices): the distance is doubled from a thousandth of the points' radius until they fit,
    then bisected 60 times. ``failure`` is the message of the :class:`InputError` raised when
    no distance up to 2**60 radii fits (what the user can change)."""
    hx, hy = fov_half_angles(settings["focal_mm"], SENSOR_MM,
                             settings["resolution_x"], settings["resolution_y"])
    tx, ty = math.tan(hx), math.tan(hy)
    radius = float(np.linalg.norm(points, axis=1).max())
    lo, hi = 1e-3 * radius, radius
    for _ in range(60):
        if _fits(points, poses_at(hi), tx, ty):
            break
        lo, hi = hi, hi * 2.0
    else:
        raise InputError(failure)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _fits(points, poses_at(mid), tx, ty):
            hi = mid
        else:
            lo = mid
    return hi


def layout(corners, settings):
    """(distance, baseline) at which the points ``corners`` (N, 3), relative to the object's
    centre and scaled by the margin, appear inside both images (bisection on the distance)."""
    toe = math.radians(settings["toe_in_deg"])

    def baseline(d):
        return settings["baseline"] or d / 8.0

    d = framing_distance(corners, lambda d: _poses(d, baseline(d), toe, settings), settings,
                         "the object cannot be framed by the stereo pair: reduce the baseline "
                         "or toe-in, or use a shorter focal length")
    return d, baseline(d)


def build(root, target, settings):
    """Place the root at the target centre and add the two cameras and a key light."""
    lo, hi = target_bounds(target)
    centre = (lo + hi) / 2.0
    size = np.maximum(hi - lo, 1e-3)
    # frame the vertices (not the box corners, which would leave the object small in view)
    points = (target_points(target) - centre) * settings["margin"]
    d, b = layout(points, settings)
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = float(size.max()) * 0.25
    toe = math.radians(settings["toe_in_deg"])
    clip_end = max(100.0, 20.0 * d)
    for i, (name, m) in enumerate(zip(NAMES, _poses(d, b, toe, settings))):
        new_camera(root, name, i, m, settings["focal_mm"], clip_end=clip_end,
                   clip_start=min(0.1, d / 100.0), display_size=0.15 * d)
    # what "auto" resolved to; capture stores these in rig_params over the settings
    root[DERIVED_PROP] = {"baseline": b, "distance": d, "baseline_auto": not settings["baseline"]}
    add_key_light(root, d, direction=(-0.5, -0.6, 1.0))


def frames(root):
    """Left then right, each with the rig's light on."""
    return [{"camera": cam, "lights": None, "object_matrix": None, "keys": {},
             "name": cam["scanlab_name"]} for cam in rig_cameras(root)]
