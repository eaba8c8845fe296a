"""Stereo rig with a converging, general relative pose: rendered, rectified, matched."""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.capture import Capture
from scanlab.core.metrics import surface_distances

POSE = {"toe_in_deg": 3.0, "right_rise": 0.1, "right_pitch_deg": 2.0, "right_roll_deg": 3.0}


@pytest.fixture(scope="module")
def general_capture(tmp_path_factory):
    from scanlab.addon import assets, rigs, scene
    from scanlab.addon.capture import capture_rig
    scene.reset_scene()
    target = assets.build_asset("demo")
    root = rigs.add_rig("stereo", target, resolution_x=200, resolution_y=150, samples=8, **POSE)
    out = tmp_path_factory.mktemp("general") / "capture"
    capture_rig(root, str(out))
    return Capture.load(out)


def test_the_right_camera_has_the_general_pose(general_capture):
    left, right = general_capture.camera("left"), general_capture.camera("right")
    rel = left.R @ (right.center - left.center)  # the right centre in left-camera axes
    b = np.linalg.norm(rel)
    assert rel[0] > 0.9 * b
    assert -rel[1] == pytest.approx(POSE["right_rise"] * b, rel=0.05)  # camera y points down
    R_rel = right.R @ left.R.T
    angle = np.degrees(np.arccos(np.clip((np.trace(R_rel) - 1) / 2, -1, 1)))
    assert angle > 5.0  # toe-in of both, plus pitch and roll of the right camera


def test_ssd_rectifies_and_reconstructs_the_general_pair(general_capture):
    m = registry.get("ssd")
    res = m.run(general_capture, m.resolve({}))
    assert res.extras["rectified"]
    pts = res.to_points().points
    d = surface_distances(pts, general_capture.surface_points())
    within = np.mean(d <= 0.01 * general_capture.diagonal)
    assert within >= 0.88, within  # measured 92 % (the parallel pair: 96 %, test_scan_e2e)
