"""Coverage before the work, on the Blender rigs (addon/rigs predict_coverage) and recorded by
a capture; the predictions themselves are tested on known surfaces in tests/core/test_coverage.py.
"""

import json

import pytest

from scanlab.core import registry


@pytest.fixture
def built(empty_scene):
    from scanlab.addon import assets, rigs

    def build(obj, kind, **settings):
        target = assets.build_asset(obj)
        return rigs.add_rig(kind, target, **settings)
    return build


def test_turntable_cannot_see_into_the_deep_cup(built):
    """The default turntable (24 views at 30 deg) around the zoo's deep cup (inside 0.9 m
    deep, 0.46 m wide): neither the silhouettes nor photo-consistency recover the inside
    (measured: visual hull 49 %, space carving 58 %, the cameras see 58 %); the hint asks
    for a ring at 60 deg, and with it space carving's share rises (measured to 80 %)."""
    from scanlab.addon import rigs
    root = built("deep_cup", "turntable")
    setups, centre, radius = rigs.rig_viewpoints(root)
    assert len(setups) == 1 and len(setups[0][0]) == 24 and setups[0][1] == []
    cov = rigs.predict_coverage(root, {"visual_hull": None, "space_carving": None})
    assert 0.4 < cov["visual_hull"]["share"] < cov["space_carving"]["share"] < 0.65
    assert "cavity" in cov["visual_hull"]["hint"]
    hint = cov["space_carving"]["hint"]
    assert "inside a cavity: add a ring at 60 deg" in hint
    assert "--set second_ring=true second_elevation_deg=60" in hint
    root = built("deep_cup", "turntable", second_ring=True, second_elevation_deg=60.0)
    assert len(rigs.rig_viewpoints(root)[0][0][0]) == 48
    higher = rigs.predict_coverage(root, {"space_carving": None})["space_carving"]
    assert higher["share"] > cov["space_carving"]["share"] + 0.15


def test_emitters_and_turned_setups(built):
    """A light dome's lights are its emitters (12 suns, not the scene lights); a laser sheet
    turned to 3 positions gives 3 setups, which recover more of a sphere than one (measured
    27 % and 75 %)."""
    from scanlab.addon import rigs
    root = built("sphere", "light_dome")
    (cams, emitters), = rigs.rig_viewpoints(root)[0]
    assert len(cams) == 1 and len(emitters) == 12
    one = rigs.predict_coverage(built("sphere", "laser_sheet"), {"laser": None})["laser"]
    root = built("sphere", "laser_sheet", positions=3)
    setups = rigs.rig_viewpoints(root)[0]
    assert len(setups) == 3 and all(len(e) == 1 for _, e in setups)
    three = rigs.predict_coverage(root, {"laser": None})["laser"]
    assert three["share"] > 2 * one["share"]
    assert "from one side" in one["hint"]


def test_capture_records_the_coverage_of_every_method(tmp_path):
    """``scanlab.capture`` predicts the share for every method of the rig, prints it in one
    line and writes it to capture.json."""
    from scanlab.jobs import api
    lines = []
    out = api.capture("sphere", rig="tof", out=str(tmp_path / "cap"), resolution=(32, 24),
                      samples=1, notes=lines.append)
    meta = json.load(open(f"{out}/capture.json"))["meta"]
    names = [m.name for m in registry.methods(rig="tof")]
    assert sorted(meta["coverage"]) == sorted(names)
    assert 0.2 < meta["coverage"]["tof"]["share"] < 0.5  # one side of a sphere (measured 30 %)
    assert len(lines) == 1 and lines[0].startswith("coverage (share of the surface")
