"""Shadow-scanning rig after Bouguet and Perona: one camera, a point lamp, a stick.

The camera looks at the target from the front, :data:`ELEVATION_DEG` above, framed wider
(x :data:`FRAME_WIDEN`) so that the bottom of the image sees the desk and the top the back
wall (the reference bands of the method). The lamp stands to the left at
:data:`LAMP_ELEVATION_DEG`, :data:`LAMP_DISTANCE` object radii away, with radius
``lamp_radius`` x its distance (a soft shadow edge the method interpolates in time). The stick
is a thin horizontal cylinder at :data:`STICK_HEIGHT` of the lamp's height above the desk,
invisible to the camera but casting its shadow. Its axis is turned :data:`STICK_AZIMUTH_DEG`
from the viewing direction: a shadow plane contains the stick's axis, and with the stick
along the line of sight the camera rays would meet the planes at 10-15 degrees (every error
of a plane or a shadow time magnified 4-5 times in depth); turned by 45 degrees they meet at
45-55. Each frame moves the stick across its axis so that the leading shadow edge sweeps the
object, from before its shadow plane reaches the first vertex to after it leaves the last
(:data:`SWEEP_MARGIN` of that travel either side), the edge crossing the desk and the wall
meanwhile. Frame keys ``step`` and ``stick_location`` (world, ground truth only; the axis
is ``rig_params.stick_axis``). The desk and wall planes go to ``rig_params.reference_planes``.
"""

import math

import bpy
import numpy as np
from mathutils import Matrix

from . import (DERIVED_PROP, NAME_PROP, look_matrix, new_camera, new_light, rig_cameras,
               target_points)
from . import _active

ELEVATION_DEG = 30.0
FRAME_WIDEN = 1.6
LAMP_ELEVATION_DEG = 60.0
LAMP_AZIMUTH_DEG = -75.0
LAMP_DISTANCE = 6.0
STICK_HEIGHT = 0.55
STICK_WIDTH = 0.25  # of the object radius
SWEEP_MARGIN = 0.08  # of the stick's travel over the object, before and after it
STICK_AZIMUTH_DEG = -45.0  # the stick's axis, turned about +Z from +Y (the line of sight)


def _stick(root, length, width, azimuth):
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
    obj.rotation_euler = (math.pi / 2, 0.0, azimuth)  # along Y, then turned about Z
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
    beta = math.radians(STICK_AZIMUTH_DEG)
    _stick(root, 30.0 * radius, w, beta)
    axis = np.array([-math.sin(beta), math.cos(beta), 0.0])
    across = np.array([math.cos(beta), math.sin(beta), 0.0])  # the stick's travel
    # the sweep spends its frames on the object: the stick's offset (along ``across``, rig
    # frame) whose leading edge's shadow plane passes through each of the object's vertices,
    # plus a margin; frames outside that range would only cut the time resolution
    L = lamp_local
    X = target_points(target) - centre
    X = X[X[:, 2] < h - 1e-6 * radius]
    k = (L[2] - h) / (L[2] - X[:, 2])
    offsets = L @ across + k * ((X - L) @ across) - w / 2
    span = float(offsets.max() - offsets.min())
    s0, s1 = offsets.min() - SWEEP_MARGIN * span, offsets.max() + SWEEP_MARGIN * span
    root[DERIVED_PROP] = {"distance": d, "radius": radius, "stick_height": float(h),
                          "stick_width": float(w), "stick_offset0": float(s0),
                          "stick_offset1": float(s1), "stick_axis": axis.tolist(),
                          "stick_across": across.tolist(),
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
    across = np.array(list(dv["stick_across"]), dtype=np.float64)
    for i in range(n):
        off = dv["stick_offset0"] + (dv["stick_offset1"] - dv["stick_offset0"]) * i / max(1, n - 1)
        loc = off * across + np.array([0.0, 0.0, float(dv["stick_height"])])
        out.append({"camera": cam, "lights": None, "object_matrix": None,
                    "keys": {"step": i, "stick_location": (loc + c).tolist()},
                    "name": f"step_{i:04d}", "apply": _apply(stick, tuple(map(float, loc)))})
    return out


def prepare(root, scene, state, settings):
    _active.dim_world(scene, state)
