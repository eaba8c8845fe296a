"""The plain command at the defaults on a zoo object (bench/bench_defaults.py runs the grid):
``scan knot --rig stereo --method ssd`` with nothing else set meets the family's 1 %."""

import pytest


@pytest.fixture(scope="module")
def knot_ssd(tmp_path_factory):
    from scanlab.jobs import api
    lines = []
    out = tmp_path_factory.mktemp("defaults") / "knot_ssd"
    summary = api.scan("knot", rig="stereo", method="ssd", out=str(out), save_blend=False,
                       notes=lines.append)
    return summary, lines


def test_stereo_on_the_knot_meets_one_percent(knot_ssd):
    """A thin tube knotted on itself: at the fitted 320x240 90 % of the points lie within
    1 % of the diagonal (measured 0.81 %; at the rig's 160x120 the issue measured 1.46 %)."""
    summary, lines = knot_ssd
    m = summary["metrics"]
    assert m["surface"]["accuracy_rel"] < 0.01
    assert lines[0].startswith("rig stereo fitted for ssd: resolution_x=320, resolution_y=240")
    assert m["trust"]["trustworthy"], m["trust"]
    # the prediction is a lower bound of what one side shows (measured 24.5 % against a
    # completeness of 37.2 %: completeness also counts surface within 1 % of a point)
    assert 0.15 < m["coverage_predicted"]["share"] <= m["surface"]["completeness"]
