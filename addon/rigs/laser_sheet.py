"""Laser-sheet rig: one camera and a laser sheet swept across the object.

The laser is a point light whose light node tree emits only near its local ``x = 0`` plane (a
Gaussian of ``x / -z`` of standard deviation ``sheet_width_px`` camera pixels at the object,
BLENDER-NOTES); it stands ``laser_angle_deg`` to the right of the camera at the same distance.
Each step rotates the sheet about the laser's local Y axis (``sweep = rotate``) or moves it
along its normal (``translate``) over ``sweep_fraction`` of the object's width. A desk under
the object and a wall behind it are the reference planes of the calibrate mode; the framing
is widened (x 1.5) so that the top of the image sees the wall and the bottom the desk.
Frame keys: ``step``, ``plane`` (world [a, b, c, d], unit normal) and ``laser_origin``.
After the sweep, one flood frame (``pattern = flood``, ``laser_origin``): the same point light
with its sheet opened to the whole half-space in front of it (the laser without its line
optics), i.e. albedo times the laser's shading at every pixel, which the method divides the
stripe by so that surface texture does not pull the stripe centres.
With ``positions`` > 1 the sweep and its flood frame are repeated at each turntable position
(the object turned about the vertical axis through its centre, the desk and wall staying),
with the keys ``position``, ``turntable_deg`` and ``object_transform`` (4x4, rest pose to this
pose).

The frames are point-sampled (``pixel_filter`` 0.01 px by default, like the ground truth):
the only light that changes between frames is a radius-0 point light, whose direct light is
then the same at every sample, so ``samples = 1`` renders the stripe exactly (the room
light's ambient stays noisy, but with Cycles' fixed seed it is the same noise in every frame
and the method subtracts it). Blender's default 1.5 px Blackman-Harris filter at 16 samples
gives each pixel a fixed pattern of sub-pixel sample positions, which moves the stripe centres
(90 % of the points within 0.12 % of the diagonal against 0.05 % at 160x120, 40 steps).
"""

import math

import numpy as np
from mathutils import Matrix

from ...core.errors import InputError
from . import (DERIVED_PROP, look_matrix, new_camera, new_light, rig_cameras, rig_lights,
               rig_target)
from . import _active

FRAME_WIDEN = 1.5
FLOOD_NODE = "scanlab_flood"  # the Maximum node that opens the sheet for the flood frame


def build(root, target, settings):
    widen = FRAME_WIDEN if settings["reference_planes"] else 1.0
    centre, d, lo, hi = _active.frame_target(target, settings, widen)
    radius = float(np.max(hi - lo)) / 2.0
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = d * 0.05
    new_camera(root, "camera", 0, look_matrix(_active.view_dir() * d, [0.0, 0.0, 0.0]),
               settings["focal_mm"], clip_end=max(100.0, 20.0 * d), clip_start=min(0.1, d / 100))
    ldir = _active.view_dir(azimuth_deg=settings["laser_angle_deg"])
    laser = new_light(root, "laser", 0, "POINT", look_matrix(ldir * d, [0.0, 0.0, 0.0]),
                      settings["laser_strength"])
    sigma_tan = settings["sheet_width_px"] / _active.focal_px(settings)
    _active.sheet_light(laser, sigma_tan)
    _add_flood_switch(laser)
    _active.sheet_helper(root, laser, 1.5 * radius, 1.2 * d)
    derived = {"distance": d, "radius": radius, "sheet_sigma_rad": sigma_tan}
    if settings["reference_planes"]:
        planes = _active.add_desk_and_wall(root, centre, lo, hi, radius)
        derived["reference_planes"] = _active.reference_planes_json(planes)
    root[DERIVED_PROP] = derived


def _add_flood_switch(laser):
    """Put ``max(sheet, flood)`` in front of the emission strength: ``flood`` (input 1 of the
    node, 0 for the sweep) set to 1 lights the whole half-space the sheet lights."""
    nt = laser.data.node_tree
    emit = next(n for n in nt.nodes if n.type == "EMISSION")
    link = emit.inputs["Strength"].links[0]
    node = nt.nodes.new("ShaderNodeMath")
    node.operation = "MAXIMUM"
    node.name = FLOOD_NODE
    node.inputs[1].default_value = 0.0
    # the sheet's Gaussian times "in front" (z < 0): open the Gaussian, keep the front
    gauss_times_front = link.from_node
    gauss = gauss_times_front.inputs[0].links[0].from_socket
    nt.links.new(gauss, node.inputs[0])
    nt.links.new(node.outputs[0], gauss_times_front.inputs[0])


def _step_matrices(root):
    """Local (rig-frame) matrices of the laser at each step."""
    laser = rig_lights(root)[0]
    base = laser.matrix_basis.copy()
    n = int(root["steps"])
    half = float(root["sweep_fraction"]) * float(root[DERIVED_PROP]["radius"])
    d = float(root[DERIVED_PROP]["distance"])
    out = []
    for i in range(n):
        f = (i / (n - 1) - 0.5) if n > 1 else 0.0
        if root["sweep"] == "rotate":
            out.append(base @ Matrix.Rotation(2.0 * f * math.atan(half / d), 4, "Y"))
        else:
            out.append(base @ Matrix.Translation((2.0 * f * half, 0.0, 0.0)))
    return out


def _apply(laser, matrix, flood=False):
    def apply(scene, state):
        state.set(laser, "matrix_basis", matrix)
        node = laser.data.node_tree.nodes.get(FLOOD_NODE)
        if node is None:
            if flood:
                raise InputError(f"the laser {laser.name!r} has no flood switch; rebuild the "
                                 "rig (scanlab.add_rig)")
            return
        state.set(node.inputs[1], "default_value", 1.0 if flood else 0.0)
    return apply


def turntable(root, position):
    """(4, 4) world transform of turntable ``position``: a turn by ``360 * position /
    positions`` degrees about the vertical axis through the rig's centre (the object's)."""
    n = max(1, int(root.get("positions", 1)))
    c = np.array(root.matrix_world.translation, dtype=np.float64)
    a = 2.0 * math.pi * position / n
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[:3, 3] = c - T[:3, :3] @ c
    return T


def frames(root):
    cam = rig_cameras(root)[0]
    laser = rig_lights(root)[0]
    target = rig_target(root)
    rest = np.array(target.matrix_world, dtype=np.float64)
    R0 = np.array(root.matrix_world, dtype=np.float64)
    n_pos = max(1, int(root.get("positions", 1)))
    out = []
    for p in range(n_pos):
        T = turntable(root, p)
        keys_p = {} if n_pos == 1 else {
            "position": p, "turntable_deg": 360.0 * p / n_pos, "object_transform": T.tolist()}
        obj_m = None if n_pos == 1 else Matrix((T @ rest).tolist())
        prefix = "" if n_pos == 1 else f"p{p:02d}_"
        for i, m in enumerate(_step_matrices(root)):
            W = R0 @ np.array(m, dtype=np.float64)
            o = W[:3, 3]
            nrm = W[:3, 0] / np.linalg.norm(W[:3, 0])
            plane = [*nrm.tolist(), float(-nrm @ o)]
            out.append({"camera": cam, "lights": [laser], "object_matrix": obj_m,
                        "keys": dict(keys_p, step=i, plane=plane, laser_origin=o.tolist()),
                        "name": f"{prefix}step_{i:04d}", "apply": _apply(laser, m)})
        # the flood from the laser's rest pose (the sweep's middle)
        o = (R0 @ np.array(laser.matrix_basis, dtype=np.float64))[:3, 3]
        out.append({"camera": cam, "lights": [laser], "object_matrix": obj_m,
                    "keys": dict(keys_p, pattern="flood", laser_origin=o.tolist()),
                    "name": f"{prefix}flood", "apply": _apply(laser, laser.matrix_basis.copy(),
                                                              flood=True)})
    return out


def prepare(root, scene, state, settings):
    _active.dim_world(scene, state)
    _active.direct_only(scene, state)
    state.set(scene.cycles, "filter_width", float(settings["pixel_filter"]))
    # two lights (the laser, the dim world): the light tree only costs time (15 % of a 1-sample
    # frame); without it Cycles drops light samples under light_sampling_threshold at random,
    # which zeroes the stripe's dim flanks on dark texture: 0 keeps them (no slower)
    if hasattr(scene.cycles, "use_light_tree"):
        state.set(scene.cycles, "use_light_tree", False)
    state.set(scene.cycles, "light_sampling_threshold", 0.0)
