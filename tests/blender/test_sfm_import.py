"""A CameraSet in Blender: camera objects, one animated camera and the true and recovered paths."""

import os

import numpy as np
import pytest

import bpy

from scanlab.addon import importers
from scanlab.addon.convert import camera_from_blender
from scanlab.core import registry
from scanlab.core.sfm.geometry import rotation_angle_deg
from ..scenes.sfm import render_orbit_capture


@pytest.fixture(scope="module")
def run():
    """bundle_adjustment on 24 ray-cast frames of 200x150 (aligned to the true cameras)."""
    cap = render_orbit_capture(frames=24, width=200, height=150, focal_px=300.0, seed=3)
    m = registry.get("bundle_adjustment")
    return cap, m.run(cap, m.resolve({}))


def _vertices(obj):
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def _edges(obj):
    e = np.empty(len(obj.data.edges) * 2, np.int32)
    obj.data.edges.foreach_get("vertices", e)
    return e.reshape(-1, 2)


def test_animated_camera_follows_the_recovered_views(empty_scene, run):
    cap, res = run
    scene = bpy.context.scene
    obj = importers.import_result(res, "sfm", capture=cap)
    anim = bpy.data.objects[obj["scanlab_animated_camera"]]
    per_frame = [c for c in obj.children
                 if c.type == "CAMERA" and c.get("scanlab_result") != "animated_camera"]
    assert len(per_frame) == len(res.cameras) and anim.parent == obj
    start = anim["scanlab_frame_start"]
    assert scene.frame_end >= start + len(res.cameras) - 1
    w, h = res.cameras[0].width, res.cameras[0].height
    for i, cam in enumerate(res.cameras):                 # loop over views
        scene.frame_set(start + i)
        scene.render.resolution_x, scene.render.resolution_y = w, h
        back = camera_from_blender(anim, scene)
        # float32 object matrices: 1e-5 relative
        np.testing.assert_allclose(back.R, cam.R, atol=1e-5)
        np.testing.assert_allclose(back.center, cam.center, atol=1e-5)
        np.testing.assert_allclose(back.K, cam.K, atol=1e-3)
    # between two keys the camera turns the short way: at most the step between the views
    # plus 0.5 degree (the orbit steps 15 degrees; the long way round is over 180)
    scene.frame_set(start + 3, subframe=0.5)
    mid = camera_from_blender(anim, scene)
    step = rotation_angle_deg(res.cameras[3].R[None], res.cameras[4].R[None])[0]
    to_both = [rotation_angle_deg(mid.R[None], res.cameras[k].R[None])[0] for k in (3, 4)]
    assert max(to_both) <= step + 0.5


def test_true_and_recovered_paths_have_a_vertex_per_view(empty_scene, run):
    cap, res = run
    obj = importers.import_result(res, "sfm", capture=cap)
    rec = bpy.data.objects[obj["scanlab_recovered_path"]]
    true = bpy.data.objects[obj["scanlab_true_path"]]
    n = len(res.cameras)
    for path, cams in ((rec, res.cameras), (true, cap.cameras)):
        assert len(path.data.vertices) == n and path.parent == obj
        np.testing.assert_array_equal(_edges(path), np.stack([np.arange(n - 1),
                                                              np.arange(1, n)], axis=1))
        np.testing.assert_allclose(_vertices(path), [c.center for c in cams], atol=1e-5)
    # the recovered orbit lies on the true one after the method's alignment (measured
    # 0.34 % of the 5.6 m diameter mean)
    gap = np.linalg.norm(_vertices(rec) - _vertices(true), axis=1)
    assert gap.mean() < 0.01 * res.extras["metrics"]["orbit_diameter_m"]


def test_no_true_path_without_true_poses(empty_scene, run):
    _, res = run
    obj = importers.import_result(res, "sfm")                # no capture: no truth to show
    assert "scanlab_true_path" not in obj and "scanlab_recovered_path" in obj


def test_sfm_blend_holds_a_camera_per_photo_with_its_background(empty_scene, tmp_path):
    """`scanlab sfm --blend`: photos in, a scene with one camera per placed photo showing that
    photo behind it, and the sparse points."""
    from scanlab.core.io.images import write_png
    from scanlab.jobs import cli
    cap = render_orbit_capture(frames=24, width=200, height=150, focal_px=300.0, seed=3)
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(8):                                    # 8 frames 15 degrees apart
        write_png(str(folder / f"view_{i:03d}.png"), cap.image(i, gray=True))
    out = tmp_path / "run"
    assert cli.main(["sfm", str(folder), "--out", str(out), "--focal-px", "300", "--blend"]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out / "scene.blend"))
    cams = [o for o in bpy.data.objects if o.type == "CAMERA"
            and o.get("scanlab_result") != "animated_camera"]
    assert sorted(o.data.name for o in cams) == [f"view_{i:03d}.png" for i in range(8)]
    for o in cams:                                        # loop over cameras
        bg = o.data.background_images
        assert o.data.show_background_images and len(bg) == 1
        assert os.path.normpath(bpy.path.abspath(bg[0].image.filepath)) == \
            str(folder / o.data.name)
    points = [o for o in bpy.data.objects if o.get("scanlab_result") == "cameras"]
    assert len(points) == 1 and len(points[0].data.vertices) > 100
