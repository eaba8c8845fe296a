"""Shadow-scanning rig after Bouguet and Perona: one camera, a point lamp, a stick.

The camera looks at the target from the front, :data:`ELEVATION_DEG` above, framed wider
(x :data:`FRAME_WIDEN`) so that the bottom of the image sees the desk and the top the back
wall (the reference bands of the method). The lamp stands to the left at
:data:`LAMP_ELEVATION_DEG`, :data:`LAMP_DISTANCE` object radii away, with radius
``lamp_radius`` x its distance (a soft shadow edge the method interpolates in time). The stick
is a thin horizontal cylinder along Y at :data:`STICK_HEIGHT` of the lamp's height above the
desk, invisible to the camera but casting its shadow; each frame moves it along X so that the
leading shadow edge sweeps the desk and the wall from left to right. Frame keys ``step`` and
``stick_x`` (world, ground truth only). The desk and wall planes go to
``rig_params.reference_planes``.
"""

import math

import bpy
import numpy as np
from mathutils import Matrix

from . import DERIVED_PROP, NAME_PROP, look_matrix, new_camera, new_light, rig_cameras
from . import _active

ELEVATION_DEG = 30.0
FRAME_WIDEN = 1.6
LAMP_ELEVATION_DEG = 60.0
LAMP_AZIMUTH_DEG = -75.0
LAMP_DISTANCE = 6.0
STICK_HEIGHT = 0.55
STICK_WIDTH = 0.25  # of the object radius


def _stick(root, length, width):
    me = bpy.data.meshes.new("ScanLab shadow stick")
    import bmesh
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=True, segments=16, radius1=width / 2, radius2=width / 2,
                          depth=length)
    bm.to_mesh(me)
    bm.free()
    obj = bpy.data.objects.new("ScanLab shadow stick", me)
    root.users_collection[0].objects.link(obj)
    obj.parent = root
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0)  # along Y
    obj.visible_camera = False
    obj[NAME_PROP] = "stick"
    obj.pass_index = 0
    return obj


def build(root, target, settings):
    centre, d, lo, hi = _active.frame_target(target, settings, FRAME_WIDEN)
    radius = float(np.max(hi - lo)) / 2.0
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = d * 0.05
    new_camera(root, "camera", 0, look_matrix(_active.view_dir(ELEVATION_DEG) * d, [0, 0, 0]),
               settings["focal_mm"], clip_end=max(100.0, 20.0 * d), clip_start=min(0.1, d / 100))
    planes = _active.add_desk_and_wall(root, centre, lo, hi, radius)
    ldist = LAMP_DISTANCE * radius
    lamp_local = _active.view_dir(LAMP_ELEVATION_DEG, LAMP_AZIMUTH_DEG) * ldist
    z0 = float(lo[2]) - centre[2]
    lamp_local[2] = max(lamp_local[2], z0 + 2.5 * radius)
    new_light(root, "lamp", 0, "POINT", Matrix.Translation(lamp_local.tolist()),
              settings["lamp_strength"], shadow_soft_size=settings["lamp_radius"] * ldist)
    h = z0 + STICK_HEIGHT * (lamp_local[2] - z0)
    w = STICK_WIDTH * radius
    _stick(root, 30.0 * radius, w)
    # stick x (rig frame) whose leading edge shadows points x_t on the desk / the wall top
    L = lamp_local
    xs = []
    wall_y = planes.get("wall", [0, -1, 0, 0])[3] - centre[1]
    zw = min(z0 + 2.0 * radius, h - 0.3 * radius)
    for X in (np.array([-2.5 * radius, 0.0, z0]), np.array([2.5 * radius, 0.0, z0]),
              np.array([-2.5 * radius, wall_y, zw]), np.array([2.5 * radius, wall_y, zw])):
        s = (L[2] - h) / (L[2] - X[2])
        xs.append(L[0] + s * (X[0] - L[0]) - w / 2)
    root[DERIVED_PROP] = {"distance": d, "radius": radius, "stick_height": float(h),
                          "stick_width": float(w), "stick_x0": float(min(xs)),
                          "stick_x1": float(max(xs)),
                          "reference_planes": _active.reference_planes_json(planes)}


def _apply(stick, loc):
    def apply(scene, state):
        state.set(stick, "location", loc)
    return apply


def frames(root):
    cam = rig_cameras(root)[0]
    stick = next(o for o in root.children if o.get(NAME_PROP) == "stick")
    dv = root[DERIVED_PROP]
    n = int(root["steps"])
    c = np.array(root.matrix_world.translation)
    out = []
    for i in range(n):
        x = dv["stick_x0"] + (dv["stick_x1"] - dv["stick_x0"]) * i / max(1, n - 1)
        loc = (float(x), 0.0, float(dv["stick_height"]))
        out.append({"camera": cam, "lights": None, "object_matrix": None,
                    "keys": {"step": i, "stick_x": float(x + c[0])}, "name": f"step_{i:04d}",
                    "apply": _apply(stick, loc)})
    return out


def prepare(root, scene, state, settings):
    _active.dim_world(scene, state)
