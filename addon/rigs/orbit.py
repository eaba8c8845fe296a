"""Orbit rig: one camera moving around the object, one image per frame (structure from motion).

The camera object is moved to its pose for each frame (``camera_matrix``); every pose becomes
its own camera ``frame_NNNN`` in capture.json, so the capture keeps the true poses, which the
SfM methods use only as ground truth. Paths:

- ``orbit``: a circle at ``elevation_deg`` around the object's bounding-box centre;
- ``turntable``: the cameras equivalent to a turntable, equal angular steps about the vertical
  axis through the centre (lights stay fixed relative to the object);
- ``handheld``: an orbit whose height and distance wander smoothly, plus random jitter of each
  position (``jitter``, default 0.02 of the distance) and a small wobble of the view direction.

The distance is the smallest at which the object (scaled by ``margin``) fits in every view.
"""

import math

import numpy as np
from mathutils import Matrix

from . import DERIVED_PROP, add_key_light, SENSOR_MM, framing_sphere, look_matrix, new_camera, \
    rig_cameras
from ..convert import fov_half_angles

NAME_FORMAT = "frame_{:04d}"


def _path(n, settings, radius_fit, seed=0):
    """(n, 3) camera centres relative to the object centre and (n, 3) look-at offsets."""
    arc = math.radians(settings["arc_deg"])
    full = settings["arc_deg"] >= 360.0
    steps = np.arange(n) * (arc / n if full else arc / max(n - 1, 1))
    el = np.full(n, math.radians(settings["elevation_deg"]))
    dist = np.full(n, radius_fit)
    look = np.zeros((n, 3))
    rng = np.random.default_rng(seed)
    jitter = settings["jitter"]
    if settings["path"] == "handheld":
        phase = steps * 3.0
        el = el + math.radians(8.0) * np.sin(phase)
        dist = dist * (1.0 + 0.08 * (1.0 + np.sin(0.5 * phase + 1.0)))  # never closer than the fit
        jitter = jitter or 0.02
        look = rng.normal(scale=0.01 * radius_fit, size=(n, 3))
    eyes = np.stack([dist * np.cos(el) * np.sin(steps), -dist * np.cos(el) * np.cos(steps),
                     dist * np.sin(el)], axis=1)
    if jitter:
        eyes = eyes + rng.normal(scale=jitter * radius_fit, size=eyes.shape)
    return eyes, look


def build(root, target, settings):
    """One camera (moved per frame) and a key light fixed relative to the object."""
    centre, radius = framing_sphere(target, settings["margin"], "orbit around")
    hx, hy = fov_half_angles(settings["focal_mm"], SENSOR_MM, settings["resolution_x"],
                             settings["resolution_y"])
    half = min(hx, hy)
    if settings["path"] == "handheld":
        half *= 0.85  # leave room for the wobble of the view direction
    distance = radius / math.sin(half) if not settings["orthographic"] else 3.0 * radius
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = radius * 0.25
    eyes, looks = _path(settings["frames"], settings, distance)
    cam = new_camera(root, "orbit", 0, look_matrix(eyes[0], looks[0]), settings["focal_mm"],
                     clip_end=max(100.0, 20.0 * distance), clip_start=min(0.1, distance / 100.0))
    if settings["orthographic"]:
        cam.data.type = "ORTHO"
        cam.data.ortho_scale = 2.0 * radius * settings["resolution_x"] / \
            min(settings["resolution_x"], settings["resolution_y"])
    root[DERIVED_PROP] = {"distance": distance, "radius": radius, "centre": centre.tolist()}
    root["scanlab_path"] = np.concatenate([eyes, looks], axis=1).ravel().tolist()
    add_key_light(root, distance)


def frames(root):
    """One frame per pose along the path; each pose is its own camera in the capture."""
    cams = rig_cameras(root)
    path = np.asarray(root["scanlab_path"], dtype=np.float64).reshape(-1, 6)
    R = np.array(root.matrix_world, dtype=np.float64)
    out = []
    for i, row in enumerate(path):
        local = look_matrix(row[:3], row[3:])
        out.append({"camera": cams[0], "lights": None, "object_matrix": None,
                    "camera_matrix": Matrix(R.tolist()) @ local,
                    "camera_name": NAME_FORMAT.format(i), "name": NAME_FORMAT.format(i),
                    "keys": {"index": i}})
    return out
