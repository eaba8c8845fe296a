"""Stereo capture: calibration reprojects the ground truth; atomic, cancellable, scene restored."""

import json
import os

import numpy as np
import pytest

import bpy

from scanlab.addon import assets, rigs
from scanlab.addon.capture import SceneState, capture_rig, read_exr_layers
from scanlab.addon.scene import reset_scene
from scanlab.core.capture import Capture
from scanlab.core.errors import CancelledError, ScanLabError

RES = (96, 72)


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    """A stereo capture of the textured sphere with ground truth for both cameras, plus the
    Position pass of each rig camera rendered independently of the capture code."""
    reset_scene()
    target = assets.build_asset("sphere")
    root = rigs.add_rig("stereo", target, ground_truth="all", resolution_x=RES[0],
                        resolution_y=RES[1], samples=4)
    out = str(tmp_path_factory.mktemp("cap") / "capture")
    seen = []
    folder = capture_rig(root, out, progress=lambda f, m: seen.append((f, m)))
    scene = bpy.context.scene
    positions = {}
    state = SceneState()
    try:
        state.set(scene.cycles, "samples", 1)
        state.set(scene.cycles, "filter_width", 0.01)
        state.set(scene.render, "film_transparent", True)
        state.set(bpy.context.view_layer, "use_pass_position", True)
        state.set(scene.render.image_settings, "media_type", "MULTI_LAYER_IMAGE")
        state.set(scene.render.image_settings, "color_depth", "32")
        state.set(scene.render, "resolution_x", RES[0])
        state.set(scene.render, "resolution_y", RES[1])
        for cam in rigs.rig_cameras(root):
            state.set(scene, "camera", cam)
            path = str(tmp_path_factory.mktemp("pos") / "p.exr")
            state.set(scene.render, "filepath", path)
            bpy.ops.render.render(write_still=True)
            layers = read_exr_layers(path)
            p = layers["Position"].copy()
            p[layers["Combined"][:, :, 3] <= 0] = np.nan
            positions[cam["scanlab_name"]] = p
    finally:
        state.restore()
    return {"folder": folder, "capture": Capture.load(folder), "positions": positions,
            "progress": seen, "root": root, "target": target}


def test_capture_folder(captured):
    cap = captured["capture"]
    assert cap.rig == "stereo"
    assert [c.name for c in cap.cameras] == ["left", "right"]
    assert [f["camera"] for f in cap.frames] == ["left", "right"]
    for i in range(2):
        img = cap.image(i)
        assert img.shape == (RES[1], RES[0], 3) and img.dtype == np.float32
        assert 0.0 < img.mean() < 1.0 and img.std() > 0.02
    assert cap.rig_params["resolution_x"] == RES[0]
    assert cap.rig_params["baseline"] > 0 and cap.rig_params["baseline_auto"] is True
    assert cap.meta["denoising"] is False and "timings" in cap.meta
    assert cap.lights and cap.lights[0]["type"] == "sun"
    fr = [f for f, _ in captured["progress"]]
    assert fr == sorted(fr) and fr[-1] == 1.0 and len(fr) >= 4


def test_ground_truth_content(captured):
    cap = captured["capture"]
    depth, mask = cap.gt("left", "depth"), cap.gt("left", "mask")
    normals = cap.gt("left", "normals")
    assert depth.shape == RES[::-1] and mask.dtype == bool
    assert np.isnan(depth[~mask]).all()  # nothing but the sphere: background is NaN
    assert np.isfinite(depth[mask]).all() and 0.2 < mask.mean() < 0.9
    n = np.linalg.norm(normals[mask], axis=1)
    assert np.abs(n - 1).max() < 0.02
    # the true sphere: points on radius 0.5 about (0, 0, 0.5), normals radial
    pts = cap.camera("left").backproject(depth)[mask]
    r = np.linalg.norm(pts - [0, 0, 0.5], axis=1)
    assert np.abs(r - 0.5).max() < 0.005
    radial = (pts - [0, 0, 0.5]) / r[:, None]
    assert np.median(np.sum(radial * normals[mask], axis=1)) > 0.999


def test_object_bounds_and_surface(captured):
    cap = captured["capture"]
    lo, hi = cap.bounds
    np.testing.assert_allclose(lo, [-0.5, -0.5, 0.0], atol=1e-3)
    np.testing.assert_allclose(hi, [0.5, 0.5, 1.0], atol=1e-3)
    surf = cap.surface_points()
    assert len(surf) == 100_000
    r = np.linalg.norm(surf - [0, 0, 0.5], axis=1)
    assert np.abs(r - 0.5).max() < 0.005
    # uniform on the surface: each octant holds about 1/8 of the points
    octant = ((surf - [0, 0, 0.5]) > 0) @ [1, 2, 4]
    counts = np.bincount(octant, minlength=8)
    assert np.abs(counts / len(surf) - 0.125).max() < 0.01


def test_calibration_reprojects_positions(captured):
    """Every camera's calibration maps the rendered Position pass to its pixel centres."""
    cap = captured["capture"]
    for cam in cap.cameras:
        pos = captured["positions"][cam.name]
        ok = np.all(np.isfinite(pos), axis=2)
        uv, _ = cam.project(pos[ok])
        vv, uu = np.mgrid[0:cam.height, 0:cam.width]
        err = np.linalg.norm(uv - np.stack([uu[ok], vv[ok]], 1), axis=1)
        print(f"{cam.name}: Position pass reprojection max {err.max():.2e} px")
        assert err.max() < 0.5, f"{cam.name}: max reprojection error {err.max():.3f} px"
        assert err.mean() < 0.01


def test_left_depth_reprojects_into_right(captured):
    """Backproject the left GT depth with the left calibration and project it into the right
    camera; locate the same surface point in the right camera's own ground truth (sub-pixel,
    by linearising its backprojected depth around the nearest pixel): both agree to < 0.5 px."""
    cap = captured["capture"]
    left, right = cap.camera("left"), cap.camera("right")
    X = left.backproject(cap.gt("left", "depth"))
    ok = np.isfinite(X).all(2)
    np.testing.assert_allclose(X[ok], captured["positions"]["left"][ok], atol=2e-4)
    X = X[ok]
    uv, z = right.project(X)
    P = right.backproject(cap.gt("right", "depth"))  # (H, W, 3) world points of the right view
    i0 = np.rint(uv).astype(int)
    keep = (i0[:, 0] >= 1) & (i0[:, 0] < right.width - 1) & (i0[:, 1] >= 1) & \
        (i0[:, 1] < right.height - 1)
    X, uv, z, i0 = X[keep], uv[keep], z[keep], i0[keep]
    u, v = i0[:, 0], i0[:, 1]
    p0 = P[v, u]
    du = 0.5 * (P[v, u + 1] - P[v, u - 1])
    dv = 0.5 * (P[v + 1, u] - P[v - 1, u])
    J = np.stack([du, dv], axis=2)  # (N, 3, 2)
    smooth = np.isfinite(p0).all(1) & np.isfinite(J).all((1, 2))
    # visible in the right view (not occluded): the right ground truth is at the same depth
    smooth &= np.abs(right.project(np.nan_to_num(p0))[1] - z) < 0.02 * z
    X, uv, p0, J, i0 = X[smooth], uv[smooth], p0[smooth], J[smooth], i0[smooth]
    assert len(X) > 0.5 * ok.sum()
    JtJ = np.einsum("nki,nkj->nij", J, J)
    Jtr = np.einsum("nki,nk->ni", J, X - p0)
    delta = np.linalg.solve(JtJ, Jtr[:, :, None])[:, :, 0]
    located = i0 + delta
    err = np.linalg.norm(located - uv, axis=1)
    good = np.linalg.norm(delta, axis=1) < 1.0  # the linearisation holds near the pixel
    assert good.mean() > 0.95
    print(f"left->right reprojection: median {np.median(err[good]):.4f} px, 99 % "
          f"{np.quantile(err[good], 0.99):.4f} px, max {err[good].max():.4f} px")
    assert np.quantile(err[good], 0.99) < 0.5, f"99 % error {np.quantile(err[good], 0.99):.3f} px"
    assert np.median(err[good]) < 0.05


def test_existing_folder_is_refused_before_rendering(captured):
    with pytest.raises(ScanLabError, match="already exists"):
        capture_rig(captured["root"], captured["folder"])


def _scene_state():
    scene = bpy.context.scene
    r, cy, vl = scene.render, scene.cycles, bpy.context.view_layer
    return (scene.camera, r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage,
            r.film_transparent, r.filepath, r.image_settings.file_format,
            r.image_settings.media_type, cy.samples, cy.filter_width, cy.use_denoising,
            vl.use_pass_z, vl.use_pass_normal, vl.use_pass_object_index,
            tuple((o.name, o.hide_render, o.pass_index) for o in scene.objects),
            tuple(tuple(o.matrix_world.col[3]) for o in scene.objects))


@pytest.mark.parametrize("stop_after", [1, 3])
def test_cancel_leaves_nothing_and_restores_scene(captured, tmp_path, stop_after):
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = 50, 40
    scene.cycles.samples = 7
    scene.cycles.use_denoising = True
    scene.render.filepath = "/tmp/keep_me_"
    before = _scene_state()
    calls = []

    def cancelled():
        calls.append(1)
        return len(calls) > stop_after

    out = tmp_path / "cancelled"
    with pytest.raises(CancelledError):
        capture_rig(captured["root"], str(out), cancelled=cancelled)
    assert not out.exists()
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".cancelled")]
    assert _scene_state() == before


def test_failure_midway_leaves_nothing(captured, tmp_path, monkeypatch):
    from scanlab.addon import capture as mod
    before = _scene_state()
    calls = []
    real = mod._render

    def flaky(scene, path):
        calls.append(path)
        if len(calls) == 2:
            raise RuntimeError("simulated render failure")
        real(scene, path)

    monkeypatch.setattr(mod, "_render", flaky)
    with pytest.raises(RuntimeError, match="simulated"):
        capture_rig(captured["root"], str(tmp_path / "broken"))
    assert not (tmp_path / "broken").exists() and os.listdir(tmp_path) == []
    assert _scene_state() == before


def test_capture_json_is_relative(captured):
    with open(os.path.join(captured["folder"], "capture.json")) as f:
        doc = json.load(f)
    paths = [fr["image"] for fr in doc["frames"]] + \
        [p for e in doc["ground_truth"].values() for p in e.values()]
    assert all(not os.path.isabs(p) and ".." not in p for p in paths)


def test_generic_frames_move_camera_object_and_lights(captured, tmp_path, monkeypatch):
    """The rig pattern beyond stereo: frames that move one camera through poses (orbit), turn
    the object (turntable) and switch lights (dome); a prepare() hook changes the scene."""
    from mathutils import Matrix
    root, target = captured["root"], captured["target"]
    cam = rigs.rig_cameras(root)[0]
    light = rigs.rig_lights(root)[0]
    rest_cam = cam.matrix_world.copy()
    rest_obj = target.matrix_world.copy()

    class Orbit:
        @staticmethod
        def prepare(root_, scene, state, settings):
            state.set(scene.cycles, "max_bounces", 0)

        @staticmethod
        def frames(root_):
            out = []
            for k in range(3):
                turn = Matrix.Rotation(0.3 * k, 4, "Z")
                out.append({"camera": cam, "camera_matrix": turn @ rest_cam,
                            "camera_name": f"view_{k:03d}", "lights": [light] if k < 2 else [],
                            "object_matrix": Matrix.Rotation(0.2 * k, 4, "Z") @ rest_obj,
                            "keys": {"step": k}})
            return out

    monkeypatch.setattr(rigs, "rig_module", lambda kind: Orbit)
    root["scanlab_ground_truth"] = "view_002"
    bounces = bpy.context.scene.cycles.max_bounces
    try:
        cap = Capture.load(capture_rig(root, str(tmp_path / "orbit")))
    finally:
        root["scanlab_ground_truth"] = "all"
    assert [c.name for c in cap.cameras] == ["right", "view_000", "view_001", "view_002"]
    assert [f["camera"] for f in cap.frames] == ["view_000", "view_001", "view_002"]
    assert [f["step"] for f in cap.frames] == [0, 1, 2]
    assert list(cap.ground_truth) == ["view_002"]
    c0, c2 = cap.camera("view_000"), cap.camera("view_002")
    np.testing.assert_allclose(c2.center, np.array(Matrix.Rotation(0.6, 3, "Z")) @ c0.center,
                               atol=1e-5)
    # lights off in the last frame: only the world lights it
    assert cap.image(2).mean() < cap.image(1).mean()
    # GT of the moved camera/object: the sphere is symmetric, so depth still fits the sphere
    pts = c2.backproject(cap.gt("view_002", "depth"))[cap.gt("view_002", "mask")]
    assert np.abs(np.linalg.norm(pts - [0, 0, 0.5], axis=1) - 0.5).max() < 0.01
    assert cam.matrix_world == rest_cam and target.matrix_world == rest_obj
    assert bpy.context.scene.cycles.max_bounces == bounces and not light.hide_render


def test_closing_the_step_generator_cancels_cleanly(captured, tmp_path):
    """The modal operator drives capture_steps; Esc closes it midway."""
    from scanlab.addon.capture import capture_steps
    before = _scene_state()
    steps = capture_steps(captured["root"], str(tmp_path / "modal"))
    fractions = [next(steps)[0], next(steps)[0]]
    assert fractions[0] < fractions[1] < 1.0
    steps.close()
    assert not (tmp_path / "modal").exists() and os.listdir(tmp_path) == []
    assert _scene_state() == before
