"""Method-aware capture: ``scan`` fits the rig to the method (core/registry.py fit_rig,
declared in core/rigs.py), prints and records the choice, and never changes silently what the
user set by hand. Small renders: the figures of the methods are not under test here."""

import json

import pytest

from scanlab.core.errors import ScanLabError


def test_example_based_gets_its_reference_spheres(tmp_path):
    """The light dome's reference spheres are off by default; example_based needs the sphere
    of the object's material, so the scan turns them on, says so, and records it."""
    from scanlab.jobs import api
    lines = []
    summary = api.scan("sphere", rig="light_dome", method="example_based",
                       out=str(tmp_path / "eb"), resolution=(48, 36), samples=1,
                       save_blend=False, notes=lines.append)
    meta = json.load(open(f"{summary['capture']}/capture.json"))
    assert meta["rig_params"]["reference_spheres"] is True
    fitted = meta["meta"]["fitted"]
    assert fitted["settings"] == {"reference_spheres": True} and fitted["warnings"] == []
    assert lines[0].startswith("rig light_dome fitted for example_based: reference_spheres=True")
    assert any(line.startswith("coverage: example_based can recover") for line in lines)
    assert summary["metrics"]["normals"]["mean_angle_deg"] is not None


def test_a_setting_made_by_hand_is_kept_with_a_warning(tmp_path):
    """--set reference_spheres=false is the user's: kept, warned about before the capture; the
    method then stops with its own one-line error and leaves no output."""
    from scanlab.jobs import api
    lines = []
    with pytest.raises(ScanLabError, match="reference sphere"):
        api.scan("sphere", rig="light_dome", method="example_based", out=str(tmp_path / "eb"),
                 overrides={"reference_spheres": "false"}, resolution=(32, 24), samples=1,
                 save_blend=False, notes=lines.append)
    assert lines[0] == ("warning: rig light_dome: reference_spheres=False was set by hand, "
                        "kept; example_based needs reference_spheres=True (the sphere of the "
                        "object's material gives the examples)")
    assert not (tmp_path / "eb").exists()
