"""Orbit rig: one camera per frame along the path, the true poses recorded in the capture."""

import numpy as np
import pytest

from scanlab.core.capture import Capture


@pytest.fixture(scope="module")
def orbit_capture(tmp_path_factory):
    from scanlab.addon import assets, rigs, scene
    from scanlab.addon.capture import capture_rig
    scene.reset_scene()
    target = assets.build_asset("suzanne")
    root = rigs.add_rig("orbit", target, frames=8, path="turntable", resolution_x=64,
                        resolution_y=48, samples=1)
    out = tmp_path_factory.mktemp("orbit") / "capture"
    capture_rig(root, str(out))
    return Capture.load(out)


def test_every_frame_is_its_own_camera(orbit_capture):
    cap = orbit_capture
    assert [c.name for c in cap.cameras] == [f"frame_{i:04d}" for i in range(8)]
    assert [f["camera"] for f in cap.frames] == [c.name for c in cap.cameras]


def test_turntable_path_is_equal_steps_around_the_object(orbit_capture):
    cap = orbit_capture
    centre = np.asarray(cap.rig_params["centre"])  # the path's centre, recorded by the rig
    c = np.array([cam.center for cam in cap.cameras]) - centre
    radius = np.linalg.norm(c[:, :2], axis=1)
    np.testing.assert_allclose(radius, radius[0], rtol=1e-6)
    np.testing.assert_allclose(c[:, 2], c[0, 2], atol=1e-6 * radius[0])
    ang = np.unwrap(np.arctan2(c[:, 1], c[:, 0]))
    np.testing.assert_allclose(np.diff(ang), np.diff(ang)[0], atol=1e-6)
    assert abs(np.diff(ang)[0]) == pytest.approx(2 * np.pi / 8, rel=1e-6)
    # every camera looks at the object's centre
    for cam in cap.cameras:
        uv, _ = cam.project(centre[None])
        assert np.abs(uv[0] - [(cam.width - 1) / 2, (cam.height - 1) / 2]).max() < 0.5


def test_object_is_framed_in_every_view(orbit_capture):
    cap = orbit_capture
    pts = cap.surface_points()
    for cam in cap.cameras:
        uv, z = cam.project(pts)
        assert np.all(z > 0)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1) & (uv[:, 1] >= 0) & \
            (uv[:, 1] <= cam.height - 1)
        assert inside.mean() > 0.99


@pytest.fixture(scope="module")
def demo_orbit(tmp_path_factory):
    """The demo's orbit: 24 frames, 15 degrees apart, of the demo scene rendered by Cycles."""
    from scanlab.addon import assets, rigs, scene
    from scanlab.addon.capture import capture_rig
    scene.reset_scene()
    target = assets.build_asset("demo")
    root = rigs.add_rig("orbit", target, frames=24, resolution_x=200, resolution_y=150,
                        samples=8)
    out = tmp_path_factory.mktemp("demo_orbit") / "capture"
    capture_rig(root, str(out))
    return Capture.load(out)


def test_bundle_adjustment_places_every_rendered_frame(demo_orbit):
    from scanlab.core import registry
    m = registry.get("bundle_adjustment")
    res = m.run(demo_orbit, m.resolve({}))
    met = res.extras["metrics"]
    assert met["frames_placed"] == 24
    # against the true poses after the similarity alignment (measured: 0.23 mean, 0.52 max;
    # KLT tracks alone placed 9 frames, 15 degrees off)
    assert met["rotation_error_deg_mean"] < 0.5
    assert met["rotation_error_deg_max"] < 1.0
    assert met["center_error_max_frac_diameter"] < 0.01
    assert met["reprojection_rms_per_axis_px"] < 0.6
    assert min(res.extras["track_stats"]["alive"]) > 50        # tracks in every frame


def test_perspective_factorization_places_every_rendered_frame(demo_orbit):
    from scanlab.core import registry
    m = registry.get("factorization")
    res = m.run(demo_orbit, m.resolve({"camera_model": "perspective"}))
    met = res.extras["metrics"]
    assert met["frames_placed"] == 24
    # Sturm-Triggs start extended by resection and short adjustments (measured 0.23 / 0.49)
    assert met["rotation_error_deg_mean"] < 0.5
    assert met["rotation_error_deg_max"] < 1.0
    assert met["center_error_max_frac_diameter"] < 0.01
