"""``scan --fuse tsdf --views 6 --fuse-set pose_noise_deg=15 --fuse-set pose_noise_frac=0.05``:
Suzanne scanned by the time-of-flight rig from six sides, every view after the first moved by
15 deg and 5 % of the diagonal that the fusion is not told; the merge pipeline registers the
views back before they are fused. Checked against the ground truth (160 x 120, 2 samples)."""

import json

import pytest

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    from scanlab.jobs import api
    out = tmp_path_factory.mktemp("pose_noise") / "tof_noisy"
    api.scan("suzanne", rig="tof", method="tof", out=str(out), resolution=(160, 120),
             samples=2, fuse="tsdf", views=6,
             fuse_params={"pose_noise_deg": 15, "pose_noise_frac": 0.05})
    return json.loads((out / "metrics.json").read_text())["fused"]


def test_every_view_is_registered_back(noisy):
    report = noisy["pose_noise"]
    assert report["unmatched"] == [] and len(report["views"]) == 6
    for v in report["views"][1:]:
        assert v["applied_deg"] == pytest.approx(15.0, abs=1e-6)
        assert v["applied_frac"] == pytest.approx(0.05, abs=1e-6)
        # measured 0.005-0.040 deg and 1.1e-4 ... 2.1e-4 of the diagonal
        assert v["registered"] and v["error_deg"] < 0.15 and v["error_frac"] < 1e-3
    # measured 6.6e-4 m rms before the relaxation, 2.0e-4 m after
    assert report["loop_closure_after"]["rms_m"] < report["loop_closure_before"]["rms_m"]


def test_the_fused_mesh_meets_the_true_pose_figures(noisy):
    # the same six views fused at their true poses (depth-map TSDF): 0.168 % / 89.4 %;
    # measured here 0.167 % / 93.0 %
    assert noisy["surface"]["accuracy_rel"] < 1.2 * 0.00168
    assert noisy["surface"]["completeness"] > 0.894 / 1.2
