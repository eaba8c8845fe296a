"""Active rigs in Cycles at tiny resolution: calibration stored as the methods expect, the
instruments render what their model says, the methods recover the surface, the scene is
restored.

Accuracy is measured as the exact distance to the target mesh (a BVH tree), 90 % quantile,
as a fraction of the bounding-box diagonal; at these resolutions (the sphere is ~30 px wide)
one pixel is ~2 % of the diagonal, so the bounds are loose; the target numbers are measured
at larger sizes outside the tests.
"""

import json
import os

import numpy as np
import pytest

import bpy
from mathutils.bvhtree import BVHTree

from scanlab.addon import assets, rigs
from scanlab.addon.capture import capture_rig
from scanlab.addon.scene import reset_scene
from scanlab.core import registry
from scanlab.core.active.geometry import projector_camera, reference_planes
from scanlab.core.active.laser import stripe_centres
from scanlab.core.capture import Capture

RES = dict(resolution_x=64, resolution_y=48)


def _capture(tmp_path_factory, kind, **settings):
    reset_scene()
    target = assets.build_asset("sphere")
    root = rigs.add_rig(kind, target, **settings)
    out = str(tmp_path_factory.mktemp(kind) / "capture")
    before = {o.name: np.array(o.matrix_world) for o in root.children_recursive}
    rest = np.array(target.matrix_world)
    folder = capture_rig(root, out)
    bpy.context.view_layer.update()
    moved = [n for n, m in before.items()
             if not np.allclose(np.array(bpy.data.objects[n].matrix_world), m, atol=1e-5)]
    target_moved = not np.allclose(np.array(target.matrix_world), rest, atol=1e-6)
    bvh = BVHTree.FromObject(target, bpy.context.evaluated_depsgraph_get())
    Mi = np.linalg.inv(np.array(target.matrix_world))

    def acc90(points):
        d = np.array([bvh.find_nearest(Mi[:3, :3] @ p + Mi[:3, 3])[3] for p in points])
        return float(np.quantile(d, 0.9))

    cap = Capture.load(folder)
    return {"capture": cap, "root": root, "target": target, "acc90": acc90, "moved": moved,
            "target_moved": target_moved,
            "rel": lambda pts: acc90(pts) / cap.diagonal}


@pytest.fixture(scope="module")
def structured(tmp_path_factory):
    return _capture(tmp_path_factory, "structured_light", samples=4, projector_width=64,
                    projector_height=48, **RES)


def test_structured_light_capture(structured):
    cap = structured["capture"]
    doc = json.load(open(os.path.join(cap.root, "capture.json")))
    proj = doc["projector"]
    assert proj["width"] == 64 and np.asarray(proj["K"]).shape == (3, 3)
    kinds = [f["pattern"] for f in cap.frames]
    assert kinds[:2] == ["white", "black"] and kinds.count("gray") == 12
    assert kinds.count("phase") == 4
    # the projector image lands where its calibration says: Gray column vs projected truth
    from scanlab.core.active.structured_light import decode
    dec = decode(cap, registry.get("gray_code").resolve())
    cam, P = cap.camera(), projector_camera(cap)
    pts = cam.backproject(cap.gt(cam.name, "depth"))
    uv, _ = P.project(pts.reshape(-1, 3))
    ok = dec["valid_col"] & cap.gt(cam.name, "mask")
    err = (dec["col"] - uv[:, 0].reshape(ok.shape))[ok]
    assert ok.sum() > 0.8 * cap.gt(cam.name, "mask").sum()
    assert np.mean(np.abs(err) <= 1.0) > 0.95 and abs(np.median(err)) < 0.2


def test_structured_light_methods(structured):
    cap = structured["capture"]
    for name, bound in (("gray_code", 0.03), ("phase_shift", 0.02)):
        m = registry.get(name)
        pc = m.run(cap, m.resolve())
        assert len(pc) > 0.8 * cap.gt("camera", "mask").sum()
        assert structured["rel"](pc.points) < bound, name


@pytest.fixture(scope="module")
def laser(tmp_path_factory):
    # the rig's defaults (160x120, 40 steps, 1 point-sampled sample): about 5 s of rendering
    return _capture(tmp_path_factory, "laser_sheet")


def test_laser_capture_and_method(laser):
    cap, root = laser["capture"], laser["root"]
    sweep = [f for f in cap.frames if f.get("pattern") != "flood"]
    assert len(sweep) == 40 and all("plane" in f and "laser_origin" in f for f in sweep)
    assert [f.get("pattern") for f in cap.frames[40:]] == ["flood"]
    assert set(reference_planes(cap)) == {"desk", "wall"}
    assert laser["moved"] == []  # the swept laser is back where the rig put it
    from scanlab.addon.rigs.laser_sheet import FLOOD_NODE
    laser_obj = rigs.rig_lights(root)[0]
    assert laser_obj.data.node_tree.nodes[FLOOD_NODE].inputs[1].default_value == 0.0
    # stripe centres lie where the sheet plane cuts the true surface: located on the residual
    # divided by the flood frame they are within a few hundredths of a pixel, while the
    # sphere's noise texture pulls the plain residual's by tenths
    cam = cap.camera()
    P = cam.backproject(cap.gt(cam.name, "depth"))
    mask = cap.gt(cam.name, "mask")
    stack = np.stack([cap.image(i, gray=True) for i in range(40)])
    amb = stack.min(axis=0)
    flood = cap.image(40, gray=True) - amb
    assert np.mean(flood[mask] > 0.05 * flood[mask].max()) > 0.6  # it lights what the laser sees

    def centre_errors(albedo):
        errs = []
        for i, fr in enumerate(sweep):
            pl = np.asarray(fr["plane"])
            sd = P @ pl[:3] + pl[3]
            uv, _ = stripe_centres(stack[i] - amb, 0.15, 0.01, estimator="gaussian",
                                   albedo=albedo)
            for u, v in uv:
                y, x0 = int(v), int(np.floor(u))
                for x in range(max(0, x0 - 2), min(cam.width - 1, x0 + 3)):
                    a, b = sd[y, x], sd[y, x + 1]
                    if mask[y, x] and mask[y, x + 1] and a * b <= 0 and a != b:
                        errs.append(u - (x + a / (a - b)))
                        break
        return np.abs(np.array(errs))

    errs, plain = centre_errors(flood), centre_errors(None)
    # measured: 90 % within 0.043 px (median 0.009 px); without the flood 0.67 px (0.16 px)
    assert len(errs) > 1000 and np.quantile(errs, 0.9) < 0.06 and np.median(errs) < 0.015
    assert np.quantile(plain, 0.9) > 3 * np.quantile(errs, 0.9)


def test_laser_accuracy(laser):
    """The issue's number at the rig's defaults: 90 % of the points within 0.1 % of the
    diagonal (exact distance to the mesh). Measured 0.049 %, calibrated planes 0.047 % (3
    frames skipped); without the flood frame's albedo 0.60 % (the texture pulls the stripe
    centres). The render is deterministic (point-sampled pixels, one sample)."""
    cap = laser["capture"]
    m = registry.get("laser")
    pc = m.run(cap, m.resolve())
    assert pc.extras["albedo"] == ["flood"] and len(pc) > 1300
    assert laser["rel"](pc.points) < 0.0007
    cal = m.run(cap, m.resolve({"plane_source": "calibrate"}))
    assert cal.extras["frames_skipped"] <= 5 and len(cal) > 1300
    assert laser["rel"](cal.points) < 0.0007
    plain = m.run(cap, m.resolve({"albedo": "none"}))
    assert laser["rel"](plain.points) > 3 * laser["rel"](pc.points)


def test_tof(tmp_path_factory):
    t = _capture(tmp_path_factory, "tof", samples=4, **RES)
    cap = t["capture"]
    assert len(cap.frames) == 1 and cap.lights[0]["type"] == "point"
    m = registry.get("tof")
    r = m.run(cap, m.resolve({"jitter_ps": 20.0}))
    assert abs(r.extras["range_rms"] / r.extras["sigma_range"] - 1.0) < 0.1
    assert t["rel"](r.to_points().points) < 0.01
    conf = r.extras["confidence"][r.valid()]
    assert 0.0 < conf.min() <= conf.max() <= 1.0


def test_spacetime(tmp_path_factory):
    t = _capture(tmp_path_factory, "spacetime", samples=4, patterns=6, **RES)
    cap = t["capture"]
    assert [c.name for c in cap.cameras] == ["left", "right"] and cap.projector
    assert len(cap.frames) == 12 and cap.frames[0]["pattern"] == "random"
    m = registry.get("spacetime_stereo")
    r = m.run(cap, m.resolve())
    assert r.valid().sum() > 0.5 * cap.gt("left", "mask").sum()
    assert t["rel"](r.to_points().points) < 0.05


@pytest.fixture(scope="module")
def shadow(tmp_path_factory):
    # the number needs this size: a shadow-time error is a fraction of the stick's
    # step on the object (100 steps), and the penumbra's render noise sets that fraction
    # (measured before the sweep was fitted to the object's vertices: 0.28 % at 16 samples,
    # 0.37 % at 8, 0.47 % at 4; 0.34 % at 128x96)
    return _capture(tmp_path_factory, "shadow", samples=16, steps=100, resolution_x=160,
                    resolution_y=120)


def test_shadow_capture(shadow):
    cap, root = shadow["capture"], shadow["root"]
    stick = next(o for o in root.children if o.get("scanlab_name") == "stick")
    assert not stick.visible_camera and len(cap.frames) == 100
    assert cap.lights[0]["type"] == "point" and set(reference_planes(cap)) == {"desk", "wall"}
    assert shadow["moved"] == []  # the stick is back where the rig put it
    # the sweep is spent on the object: its pixels enter the shadow over most of the frames
    m = registry.get("shadow_scan")
    pc = m.run(cap, m.resolve())
    ts = pc.extras["shadow_time"][cap.gt("camera", "mask")]
    ts = ts[np.isfinite(ts)]
    assert np.ptp(np.quantile(ts, [0.01, 0.99])) > 0.5 * len(cap.frames)  # measured 0.59


def test_shadow_scan_accuracy(shadow):
    """The issue's number: 90 % of the points within 0.3 % of the diagonal (exact distance to
    the mesh); measured 0.24 % (lamp) at 160x120, 100 steps, 16 samples. Without the lamp
    (two_planes) 1.0 %: the sweep is spent on the object, and near its end the wall's edge
    has left the image, so the last planes rest on short lines."""
    cap = shadow["capture"]
    m = registry.get("shadow_scan")
    lamp = m.run(cap, m.resolve())
    assert len(lamp) > 0.4 * cap.gt("camera", "mask").sum()  # the lamp lights half of it
    assert shadow["rel"](lamp.points) < 0.003
    assert np.isfinite(lamp.extras["planes"][:, 0]).sum() > 80
    two = m.run(cap, m.resolve({"planes": "two_planes"}))
    assert len(two) > 0.35 * cap.gt("camera", "mask").sum()
    assert shadow["rel"](two.points) < 0.015
    # the shadow time of Bouguet-Perona without the masks and the local lit level is worse
    plain = m.run(cap, m.resolve({"min_relative_contrast": 0.0, "min_contrast": 0.05,
                                  "max_entry_factor": 0.0, "local_frames": 0}))
    assert shadow["rel"](plain.points) > shadow["rel"](lamp.points)


def test_laser_turntable_merge(tmp_path_factory):
    """Four turntable positions merged into one cloud in the object's rest frame: the points
    stay on the surface and cover far more of the visible surface (the samples that face the
    camera and the laser at some position) within 1 % of the diagonal than one position does.
    At this test's size (96x72, 40 steps, 4 positions) the merged cloud covers 84 % (one
    position: 25 %); the issue's 90 % is reached with 8 positions of 60 steps at 160x120
    (94 %, measured outside the tests: 480 frames)."""
    t = _capture(tmp_path_factory, "laser_sheet", steps=40, positions=4, resolution_x=96,
                 resolution_y=72)
    cap = t["capture"]
    assert len(cap.frames) == 4 * 41 and t["moved"] == []  # 40 steps and a flood each
    assert t["target_moved"] is False  # the object is back in its rest pose
    poses = {f["position"]: np.asarray(f["object_transform"]) for f in cap.frames}
    assert sorted(poses) == [0, 1, 2, 3] and np.allclose(poses[0], np.eye(4))
    m = registry.get("laser")
    pc = m.run(cap, m.resolve())
    assert pc.extras["positions"] == 4 and pc.normals is not None
    assert t["rel"](pc.points) < 0.01
    from scipy.spatial import cKDTree
    S = cap.surface_points()
    lo, hi = cap.bounds
    c = (lo + hi) / 2
    n = (S - c) / np.linalg.norm(S - c, axis=1, keepdims=True)  # the sphere asset's normals
    cam, laser_at = cap.camera().center, np.asarray(cap.frames[0]["laser_origin"])
    visible = np.zeros(len(S), bool)
    for T in poses.values():
        X, N = S @ T[:3, :3].T + T[:3, 3], n @ T[:3, :3].T
        faces = [np.sum(N * (e - X), 1) / np.linalg.norm(e - X, axis=1) > 0.2
                 for e in (cam, laser_at)]
        visible |= faces[0] & faces[1]
    merged = np.mean(cKDTree(pc.points).query(S[visible])[0] <= 0.01 * cap.diagonal)
    one = pc.points[pc.attributes["position"] == 0]
    single = np.mean(cKDTree(one).query(S[visible])[0] <= 0.01 * cap.diagonal)
    assert merged > 0.75 and merged > 2.5 * single  # measured 0.78 and 0.23
    assert pc.extras["merge_dropped"] < 0.1 * len(pc)
    # normals face out of the sphere
    radial = (pc.points - c) / np.linalg.norm(pc.points - c, axis=1, keepdims=True)
    assert np.median(np.sum(pc.normals * radial, axis=1)) > 0.95
