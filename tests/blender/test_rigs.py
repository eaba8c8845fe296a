"""Rig creation: settings validated from core/rigs.py, objects framed around the target."""

import math

import numpy as np
import pytest

import bpy

from scanlab.addon import assets, rigs
from scanlab.addon.convert import camera_from_blender
from scanlab.core.errors import ScanLabError


@pytest.fixture
def sphere(empty_scene):
    return assets.build_asset("sphere")


def test_stereo_rig_objects(sphere):
    scene = bpy.context.scene
    root = rigs.add_rig("stereo", sphere, resolution_x=96, resolution_y=72)
    assert root["scanlab_rig"] == "stereo" and root.type == "EMPTY"
    assert root["scanlab_target"] == sphere
    coll = bpy.data.collections["ScanLab Rig stereo"]
    assert coll.name in scene.collection.children
    cams = rigs.rig_cameras(root)
    assert [c["scanlab_name"] for c in cams] == ["left", "right"]
    assert all(c.parent == root and c.name in coll.objects for c in cams)
    assert rigs.rig_lights(root) and all(l.name in coll.objects for l in rigs.rig_lights(root))
    assert rigs.find_rig(scene) == root and rigs.find_rig(scene, "stereo") == root
    assert rigs.ground_truth_cameras(root) == ["left"]
    s = rigs.rig_settings(root)
    assert s["resolution_x"] == 96 and s["baseline"] == 0.0
    # the sphere is untouched
    np.testing.assert_allclose(sphere.location, (0, 0, 0.5))


def test_stereo_geometry_parallel_and_framed(sphere):
    scene = bpy.context.scene
    root = rigs.add_rig("stereo", sphere, resolution_x=96, resolution_y=72, margin=1.1)
    bpy.context.view_layer.update()
    left, right = (camera_from_blender(c, scene) for c in rigs.rig_cameras(root))
    np.testing.assert_allclose(left.R, right.R, atol=1e-9)  # parallel
    np.testing.assert_allclose(left.K, right.K)
    base = right.center - left.center
    d = np.linalg.norm(left.center - np.array([0, 0, 0.5]))
    assert abs(np.linalg.norm(base) - rigs.rig_derived(root)["distance"] / 8) < 1e-6
    np.testing.assert_allclose(left.R @ base / np.linalg.norm(base), [1, 0, 0], atol=1e-9)
    # every vertex is inside both images, and the object is not tiny in them
    corners = rigs.target_points(sphere)
    for cam in (left, right):
        uv, z = cam.project(corners)
        assert np.all(z > 0)
        assert np.all((uv >= -0.5) & (uv <= np.array([cam.width, cam.height]) - 0.5))
        span = uv.max(0) - uv.min(0)
        assert span.max() > 0.7 * min(cam.width, cam.height)
    assert d > 1.0


def test_stereo_baseline_and_toe_in(sphere):
    scene = bpy.context.scene
    root = rigs.add_rig("stereo", sphere, baseline=0.4, toe_in_deg=5.0)
    left, right = (camera_from_blender(c, scene) for c in rigs.rig_cameras(root))
    assert abs(np.linalg.norm(right.center - left.center) - 0.4) < 1e-6
    angle = math.degrees(math.acos(np.clip(left.forward @ right.forward, -1, 1)))
    assert abs(angle - 10.0) < 1e-4
    # both turned inwards: the optical axes converge in front of the cameras
    assert (left.forward - right.forward) @ (right.center - left.center) > 0


def test_add_rig_replaces_and_remove(sphere):
    root = rigs.add_rig("stereo", sphere)
    root2 = rigs.add_rig("stereo", sphere, focal_mm=35.0)
    assert root2.name in bpy.data.objects
    assert len([o for o in bpy.data.objects if rigs.is_rig_root(o)]) == 1
    assert len([c for c in bpy.data.collections if c.name.startswith("ScanLab Rig")]) == 1
    cams_before = len(bpy.data.cameras)
    rigs.remove_rig(root2)
    assert not any(rigs.is_rig_root(o) for o in bpy.data.objects)
    assert "ScanLab Rig stereo" not in bpy.data.collections
    assert len(bpy.data.cameras) == cams_before - 2
    del root


def test_update_rig_follows_edited_settings(sphere):
    scene = bpy.context.scene
    root = rigs.add_rig("stereo", sphere)
    root["focal_mm"] = 80.0
    rigs.update_rig(root)
    assert all(abs(c.data.lens - 80.0) < 1e-6 for c in rigs.rig_cameras(root))
    assert len(rigs.rig_cameras(root)) == 2
    assert scene.objects.get(root.name) is not None


@pytest.mark.parametrize("settings, match", [
    ({"baseline": -1.0}, "below its minimum"),
    ({"focal_mm": "long"}, "must be a number"),
    ({"views": 12}, "has no setting 'views'"),
])
def test_bad_settings(sphere, settings, match):
    with pytest.raises(ScanLabError, match=match):
        rigs.add_rig("stereo", sphere, **settings)
    assert not any(rigs.is_rig_root(o) for o in bpy.data.objects)


def test_unknown_kind_and_bad_ground_truth(sphere):
    with pytest.raises(ScanLabError, match="unknown rig 'nope'.*stereo"):
        rigs.add_rig("nope", sphere)
    with pytest.raises(ScanLabError, match="middle"):
        rigs.add_rig("stereo", sphere, ground_truth="middle")
    assert not any(rigs.is_rig_root(o) for o in bpy.data.objects)
    root = rigs.add_rig("stereo", sphere, ground_truth="all")
    assert rigs.ground_truth_cameras(root) == ["left", "right"]


def test_frames_describe_renders(sphere):
    root = rigs.add_rig("stereo", sphere)
    frames = rigs.rig_module("stereo").frames(root)
    assert [f["camera"]["scanlab_name"] for f in frames] == ["left", "right"]
    assert all(f["lights"] is None and f["object_matrix"] is None for f in frames)


def test_helpers_never_render(sphere):
    root = rigs.add_rig("stereo", sphere)
    # the root is an Empty; nothing of the rig that is not a camera or light may be renderable
    for obj in [root, *root.children_recursive]:
        assert obj.type in ("EMPTY", "CAMERA", "LIGHT") or obj.hide_render
