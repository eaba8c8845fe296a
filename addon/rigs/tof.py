"""Time-of-flight rig: one camera with a co-located point emitter (radius 0).

The only render is the amplitude image under the emitter (the world is switched off); the
method takes the true ranges from the ground-truth depth and adds the sensor's noise
(:mod:`scanlab.core.active.tof`), so nothing else is rendered.
"""

from mathutils import Matrix

from . import DERIVED_PROP, look_matrix, new_camera, new_light, rig_cameras, rig_lights
from . import _active


def build(root, target, settings):
    centre, d, lo, hi = _active.frame_target(target, settings)
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = d * 0.05
    m = look_matrix(_active.view_dir() * d, [0.0, 0.0, 0.0])
    new_camera(root, "camera", 0, m, settings["focal_mm"], clip_end=max(100.0, 20.0 * d),
               clip_start=min(0.1, d / 100.0))
    new_light(root, "emitter", 0, "POINT", m, settings["emitter_strength"], shadow_soft_size=0.0)
    root[DERIVED_PROP] = {"distance": d}


def frames(root):
    cam = rig_cameras(root)[0]
    return [{"camera": cam, "lights": rig_lights(root), "object_matrix": None,
             "keys": {"amplitude": True}, "name": "amplitude"}]


def prepare(root, scene, state, settings):
    _active.dim_world(scene, state, 0.0)
