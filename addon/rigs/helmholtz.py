"""Helmholtz rig: reciprocal pairs of cameras, each with a radius-0 point light at its centre.

``2 * pairs`` cameras look at the target's bounding-box centre from the same distance: the
reference camera (the first, ``ref``; it gets the ground truth) from the front (-Y) and
:data:`ELEVATION_DEG` above, like the light dome's camera, and the others evenly around a cone
of half-angle ``spread_deg`` about the reference viewing axis. Every camera has a point light
``light_<camera>`` (``shadow_soft_size`` 0, invisible to camera rays) at its centre, whose
power gives an irradiance of :data:`IRRADIANCE` W/m^2 at the target's centre.

Reciprocal pairs (what ``core/photometric/helmholtz.py`` expects,
:func:`core.photometric.helmholtz.pair_layout`): cameras ``(2p, 2p + 1)`` and every camera
with the reference.
For each pair ``(a, b)`` two frames: camera ``a`` lit only by the light at ``b`` (``keys =
{"light": index of b's light}``, name ``<a>_lit_by_<b>``), and the reverse. The lights'
world positions in ``capture.json`` coincide with the camera centres, which is how
:func:`core.photometric.helmholtz.reciprocal_pairs` pairs them.

The capture renders direct light only (no bounces: interreflections are not reciprocal pairs'
model) under a black world (ambient light would add a term reciprocity does not cancel), and
with the ``material`` override on the target; all of it is restored afterwards.
"""

import json
import math

import bpy
import numpy as np
from mathutils import Matrix

from . import (DERIVED_PROP, INDEX_PROP, NAME_PROP, SENSOR_MM, fit_distance, look_matrix,
               new_camera, new_light, rig_cameras, rig_lights, rig_target, target_bounds,
               target_points)
from ...core.photometric.helmholtz import pair_layout
from ..convert import fov_half_angles
from ..materials import apply_material_override
from ..scene import uniform_world

#: Height of the reference viewpoint above the target centre, as an angle (degrees).
ELEVATION_DEG = 30.0
#: Irradiance of each point light at the target's centre (W/m^2).
IRRADIANCE = 3.0
#: World used while capturing: no light but the rig's.
BLACK_WORLD = "ScanLab Black World"


def camera_names(settings):
    """Names of the ``2 * pairs`` cameras in order (the reference first)."""
    return ["ref"] + [f"c{i}" for i in range(1, 2 * settings["pairs"])]


def _view_directions(n, spread_deg):
    """(n, 3) unit vectors from the centre toward the cameras, in rig axes: the reference axis
    first, then ``n - 1`` evenly around the cone of half-angle ``spread_deg`` about it."""
    el = math.radians(ELEVATION_DEG)
    axis = np.array([0.0, -math.cos(el), math.sin(el)])
    right = np.cross(-axis, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, -axis)
    s = math.radians(spread_deg)
    out = [axis]
    for i in range(n - 1):
        az = 2.0 * math.pi * i / (n - 1)
        out.append(math.cos(s) * axis + math.sin(s) * (math.cos(az) * right + math.sin(az) * up))
    return np.array(out)


def build(root, target, settings):
    """Place the root at the target centre; add the cameras and their co-located lights."""
    lo, hi = target_bounds(target)
    centre = (lo + hi) / 2.0
    points = target_points(target) - centre
    radius = max(float(np.linalg.norm(points, axis=1).max()), 1e-3) * settings["margin"]
    hx, hy = fov_half_angles(settings["focal_mm"], SENSOR_MM, settings["resolution_x"],
                             settings["resolution_y"])
    d = fit_distance(radius, min(hx, hy))
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = radius * 0.25
    names = camera_names(settings)
    power = IRRADIANCE * 4.0 * math.pi * d ** 2
    for i, (name, v) in enumerate(zip(names, _view_directions(len(names),
                                                              settings["spread_deg"]))):
        m = look_matrix(v * d, [0.0, 0.0, 0.0])
        new_camera(root, name, i, m, settings["focal_mm"], clip_end=max(100.0, 20.0 * d),
                   clip_start=min(0.1, d / 100.0))
        new_light(root, f"light_{name}", i, "POINT", m, power, shadow_soft_size=0.0)
    # what the builder derived; capture stores these in rig_params over the settings
    root[DERIVED_PROP] = {"distance": float(d), "reciprocal_pairs": json.dumps(
        [[names[a], names[b]] for a, b in pair_layout(len(names))])}


def frames(root):
    """Two frames per reciprocal pair: each camera lit only by the other's light."""
    cams = rig_cameras(root)
    lights = rig_lights(root)
    out = []
    for a, b in pair_layout(len(cams)):
        for c, li in ((a, b), (b, a)):
            out.append({"camera": cams[c], "lights": [lights[li]], "object_matrix": None,
                        "keys": {"light": int(lights[li][INDEX_PROP])},
                        "name": f"{cams[c][NAME_PROP]}_lit_by_{cams[li][NAME_PROP]}"})
    return out


def _black_world():
    world = bpy.data.worlds.get(BLACK_WORLD)
    if world is None:
        world = uniform_world(BLACK_WORLD, 0.0, 0.0)
    return world


def prepare(root, scene, state, settings):
    """Direct light only, a black world, the ``material`` override (restored afterwards)."""
    state.set(scene.cycles, "max_bounces", 0)
    state.set(scene.cycles, "light_sampling_threshold", 0.0)
    # a pixel is the radiance at its centre, what bilinear sampling of the other views assumes
    state.set(scene.cycles, "filter_width", 0.01)
    state.set(scene, "world", _black_world())
    apply_material_override([rig_target(root)], settings["material"], state)
