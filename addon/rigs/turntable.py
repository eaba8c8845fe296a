"""Turntable rig: the object turned through ``views`` equal angles in front of one camera.

The capture records the equivalent cameras: one camera object moved, for each frame, to the
pose the fixed camera has relative to the turned object (``camera_matrix``), each pose its own
camera ``view_NNN`` in capture.json (and ``view_2NNN`` for the optional second ring at
``second_elevation_deg``). Angle ``a`` of the table is the camera at azimuth ``-a`` about the
vertical axis through the object's bounding-box centre (:func:`core.multiview.layout.
turntable_eyes`). With ``lights_turn_with_object`` (the default) the key and fill lights
stay where they are, fixed relative to the object, as in a light box on the table or with lights
mounted on it: every view sees a surface point under the same shading. Without it the lights
stand beside the camera while the table turns, so in the object's frame each frame turns them
with the camera (by the same rotation about the vertical axis through the centre); the
capture's ``lights`` are their rest poses (angle 0) and each frame records
``lights_azimuth_deg``, the turn of the lights about that axis for it. Cameras, ground truth and
masks are the same either way. The distance is ``distance``, or the smallest at which the
object (scaled by ``margin``) fits in every view. Every view gets ground truth (object masks for the
silhouettes) unless the rig is given its own list.
"""

import math

import numpy as np
from mathutils import Matrix

from . import DERIVED_PROP, add_key_light, GT_PROP, SENSOR_MM, look_matrix, new_camera, \
    framing_sphere, new_light, rig_cameras, rig_lights
from ...core.errors import InputError
from ...core.multiview.layout import turntable_eyes
from ..convert import fov_half_angles

NAME_FORMAT = "view_{:03d}"


def _fit(target, settings):
    centre, radius = framing_sphere(target, settings["margin"], "turn")
    hx, hy = fov_half_angles(settings["focal_mm"], SENSOR_MM, settings["resolution_x"],
                             settings["resolution_y"])
    distance = settings["distance"] or radius / math.sin(min(hx, hy))
    if distance <= radius:
        raise InputError(f"distance {distance:.3g} m puts the camera inside the object "
                         f"(radius {radius:.3g} m with the margin); increase it or set 0")
    return centre, radius, distance


#: Directions towards the key and the fill light (rig axes): equal suns from opposite
#: azimuths at 57 degrees elevation.
KEY = (-0.4, -0.5, 1.0)
FILL = (0.4, 0.5, 1.0)


def add_lights(root, distance):
    """A key light and a fill light of the same strength from the opposite side.

    Inside a concave object (a cup) the key alone leaves walls in deep shadow, lit only by
    the grey world, where a few render samples leave mostly noise for the colour tests of the
    volumetric methods; with the fill every wall that faces up or sideways is lit directly.
    Both are children of the rig root, fixed relative to the object unless the rig's
    ``lights_turn_with_object`` is false (see :func:`frames`).
    """
    add_key_light(root, distance, direction=KEY)
    d = np.asarray(FILL, dtype=np.float64)
    d = d / np.linalg.norm(d)
    new_light(root, "fill", 1, "SUN", look_matrix(d * distance, [0.0, 0.0, 0.0]), 3.0,
              angle=math.radians(2.0))


def build(root, target, settings):
    """One camera (moved per frame), a key and a fill light (:func:`add_lights`)."""
    centre, radius, distance = _fit(target, settings)
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = radius * 0.25
    eyes, angles = turntable_eyes(settings["views"], settings["elevation_deg"], distance,
                                  (0.0, 0.0, 0.0), settings["second_ring"],
                                  settings["second_elevation_deg"])
    new_camera(root, "turntable", 0, look_matrix(eyes[0], (0.0, 0.0, 0.0)), settings["focal_mm"],
               clip_end=max(100.0, 20.0 * distance), clip_start=min(0.1, distance / 100.0),
               display_size=0.15 * distance)
    root[DERIVED_PROP] = {"distance": distance, "radius": radius, "centre": centre.tolist()}
    root["scanlab_path"] = np.concatenate([eyes, angles[:, None]], axis=1).ravel().tolist()
    if not str(root.get(GT_PROP, "")).strip():
        root[GT_PROP] = "all"  # the silhouette methods need every view's object mask
    add_lights(root, distance)


def _turn_lights(lights, poses):
    """Frame hook: put each light at its world matrix in ``poses`` (restored after the capture)."""
    def apply(scene, state):
        for light, pose in zip(lights, poses):
            state.set(light, "matrix_world", pose)
    return apply


def frames(root):
    """One frame per table angle (and ring); each pose is its own camera in the capture.

    Table angle ``a`` is the camera turned by ``-a`` about the vertical axis through the
    object's centre (the rig root). Lights that do not turn with the object are turned by the
    same rotation, so they keep their pose relative to the camera (as in the lab) in every frame.
    """
    cams = rig_cameras(root)
    path = np.asarray(root["scanlab_path"], dtype=np.float64).reshape(-1, 4)
    M = Matrix(np.array(root.matrix_world, dtype=np.float64).tolist())
    M_inv = M.inverted()
    n = len(path)
    per_ring = int(root.get("views", n)) or n
    fixed_lights = not bool(root.get("lights_turn_with_object", True))
    lights = rig_lights(root)
    rest = [light.matrix_world.copy() for light in lights]
    out = []
    for i, row in enumerate(path):
        ring, k = divmod(i, per_ring)
        name = NAME_FORMAT.format(k + 2000 * ring) if ring else NAME_FORMAT.format(k)
        frame = {"camera": cams[0], "lights": None, "object_matrix": None,
                 "camera_matrix": M @ look_matrix(row[:3], (0.0, 0.0, 0.0)),
                 "camera_name": name, "name": name,
                 "keys": {"angle": float(row[3]), "ring": ring}}
        if fixed_lights:
            turn = M @ Matrix.Rotation(-math.radians(row[3]), 4, "Z") @ M_inv
            frame["apply"] = _turn_lights(lights, [turn @ m for m in rest])
            frame["keys"]["lights_azimuth_deg"] = -float(row[3])
        out.append(frame)
    return out
