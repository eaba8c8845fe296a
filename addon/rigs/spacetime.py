"""Spacetime-stereo rig: two parallel cameras and a projector between them showing T random
patterns (blocks of ``block`` projector pixels, Linear interpolation: smooth patterns give a
smooth matching cost and better sub-pixel matches).

Cameras ``left`` / ``right`` as in the stereo rig (front, 20 degrees up), baseline ``baseline``
or 1/5 of the distance; the projector sits midway, a little above, and covers the view.
Frames: for each pattern t the left then the right image, keys ``pattern = random``, ``seed``,
``index``, ``block``. The projector's K, R, t go to ``capture.json`` (:func:`projector`).
"""

import numpy as np
from mathutils import Matrix

from . import DERIVED_PROP, look_matrix, new_camera, new_light, rig_cameras, rig_lights
from . import _active
from ...core.active.patterns import pattern_image, random_sequence

IMAGE = "ScanLab spacetime pattern"
PROJ_W, PROJ_H = 256, 192


def build(root, target, settings):
    centre, d, lo, hi = _active.frame_target(target, settings, 1.1)
    b = settings["baseline"] or d / 5.0
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = d * 0.05
    back = _active.view_dir()
    right = np.array([1.0, 0.0, 0.0])
    for i, (name, side) in enumerate((("left", -0.5), ("right", 0.5))):
        eye = back * d + side * b * right
        new_camera(root, name, i, look_matrix(eye, eye - back), settings["focal_mm"],
                   clip_end=max(100.0, 20.0 * d), clip_start=min(0.1, d / 100.0))
    up = np.cross(right, -back)
    peye = back * d + 0.05 * d * up
    proj = new_light(root, "projector", 0, "SPOT", look_matrix(peye, [0.0, 0.0, 0.0]),
                     settings["projector_strength"])
    f = _active.focal_px(settings) * PROJ_W / settings["resolution_x"] * 0.8
    img = _active.pattern_image(IMAGE, PROJ_W, PROJ_H)
    _active.projector_light(proj, img, f, interpolation="Linear")
    _active.frustum_helper(root, proj, PROJ_W, PROJ_H, f, 1.2 * d)
    root[DERIVED_PROP] = {"distance": d, "baseline": b, "projector_focal_px": f}


def _apply(root, keys):
    def apply(scene, state):
        tex = rig_lights(root)[0].data.node_tree.nodes["scanlab_pattern"]
        _active.set_pattern(tex.image, pattern_image(keys, PROJ_W, PROJ_H))
    return apply


def frames(root):
    cams = rig_cameras(root)
    out = []
    for keys in random_sequence(int(root["patterns"]), int(root["block"])):
        for cam in cams:
            out.append({"camera": cam, "lights": None, "object_matrix": None, "keys": keys,
                        "name": f"{keys['index']:03d}_{cam['scanlab_name']}",
                        "apply": _apply(root, keys)})
    return out


def prepare(root, scene, state, settings):
    _active.dim_world(scene, state, 0.0)
    state.set(scene.render, "use_persistent_data", False)


def projector(root, scene):
    return _active.projector_dict(rig_lights(root)[0], PROJ_W, PROJ_H,
                                  root[DERIVED_PROP]["projector_focal_px"])
