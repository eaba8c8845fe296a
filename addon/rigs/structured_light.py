"""Structured-light rig: one camera and a pinhole projector (a spot light with an image texture).

The camera looks at the target from the front, :data:`_active.ELEVATION_DEG` above; the
projector stands ``projector_angle_deg`` to its right at the same distance, its focal length
chosen so that it covers what the camera sees. Frames: white, black, the Gray code of the
projector columns (and rows) each bit with its inverse, then ``phase_shifts`` sinusoids
(:func:`scanlab.core.active.patterns.structured_light_sequence`); each frame's ``apply`` writes
its pattern into the projector image (Closest interpolation for Gray codes, Linear for the
sinusoids). The projector's K, R, t go to ``capture.json``'s ``projector`` (:func:`projector`).
"""

from mathutils import Matrix

from . import DERIVED_PROP, look_matrix, new_camera, new_light, rig_cameras, rig_lights
from . import _active
from ...core.active.patterns import pattern_image, structured_light_sequence

IMAGE = "ScanLab projector pattern"


def _projector_focal(settings):
    return _active.focal_px(settings) * settings["projector_width"] / settings["resolution_x"]


def build(root, target, settings):
    centre, d, lo, hi = _active.frame_target(target, settings)
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = d * 0.05
    cam_dir = _active.view_dir()
    new_camera(root, "camera", 0, look_matrix(cam_dir * d, [0.0, 0.0, 0.0]), settings["focal_mm"],
               clip_end=max(100.0, 20.0 * d), clip_start=min(0.1, d / 100.0))
    pdir = _active.view_dir(azimuth_deg=settings["projector_angle_deg"])
    proj = new_light(root, "projector", 0, "SPOT", look_matrix(pdir * d, [0.0, 0.0, 0.0]),
                     settings["projector_strength"])
    img = _active.pattern_image(IMAGE, settings["projector_width"], settings["projector_height"])
    _active.projector_light(proj, img, _projector_focal(settings))
    _active.frustum_helper(root, proj, settings["projector_width"], settings["projector_height"],
                           _projector_focal(settings), 1.2 * d)
    root[DERIVED_PROP] = {"distance": d, "projector_focal_px": _projector_focal(settings)}


def _apply(root, keys, interpolation):
    def apply(scene, state):
        proj = rig_lights(root)[0]
        tex = proj.data.node_tree.nodes["scanlab_pattern"]
        W, H = tex.image.size
        tex.interpolation = interpolation
        _active.set_pattern(tex.image, pattern_image(keys, W, H))
    return apply


def frames(root):
    cam = rig_cameras(root)[0]
    W, H = int(root["projector_width"]), int(root["projector_height"])
    axes = ("x", "y") if root["rows"] else ("x",)
    seq = structured_light_sequence(W, H, axes, int(root["phase_shifts"]), float(root["period"]))
    out = []
    for i, keys in enumerate(seq):
        interp = "Linear" if keys["pattern"] == "phase" else "Closest"
        tag = keys["pattern"] + (f"_{keys['axis']}{keys.get('bit', keys.get('shift'))}"
                                 if "axis" in keys else "")
        if keys.get("inverse"):
            tag += "_inv"
        out.append({"camera": cam, "lights": None, "object_matrix": None, "keys": keys,
                    "name": f"{i:03d}_{tag}", "apply": _apply(root, keys, interp)})
    return out


#: Pixel filter width (px) of the images: a narrow footprint keeps the albedo texture inside a
#: pixel from pulling the decoded phase (1.5 px, Blender's default, biases it by ~0.3 px).
FILTER_WIDTH = 0.5


def prepare(root, scene, state, settings):
    _active.dim_world(scene, state, 0.0)
    state.set(scene.render, "use_persistent_data", False)
    state.set(scene.cycles, "filter_width", FILTER_WIDTH)


def projector(root, scene):
    """The projector's calibration for ``capture.json`` (core Camera form)."""
    return _active.projector_dict(rig_lights(root)[0], root["projector_width"],
                                  root["projector_height"], root[DERIVED_PROP]["projector_focal_px"])
