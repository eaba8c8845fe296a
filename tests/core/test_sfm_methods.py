"""The registered methods on rendered (numpy ray-cast) orbit captures, end to end."""

import json

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.errors import InputError
from scanlab.core.io.exchange import read_colmap_cameras
from scanlab.core.sfm.colmap import read_colmap_points
from scanlab.core.sfm.synthetic import render_orbit_capture


@pytest.fixture(scope="module")
def capture():
    return render_orbit_capture(frames=60, seed=0)


def test_registry_lists_the_orbit_methods_and_rig():
    names = {m.name for m in registry.methods(rig="orbit")}
    assert {"factorization", "bundle_adjustment"} <= names
    rig = registry.rig("orbit")
    params = {p.name: p for p in rig["params"]}
    assert params["frames"].default == 60
    assert set(params["path"].choices) == {"orbit", "turntable", "handheld"}
    assert {"jitter", "elevation_deg", "orthographic", "known_intrinsics"} <= set(params)


def test_bundle_adjustment_run_writes_a_colmap_model(capture, tmp_path):
    m = registry.get("bundle_adjustment")
    res = m.run(capture, m.resolve({}))
    met = res.extras["metrics"]
    assert res.kind == "cameras" and len(res.cameras) == 60
    # real tracks, KLT joined and closed around the orbit by SIFT matching (measured 0.33 mean,
    # 0.65 max, 0.2 % centres, 0.58 px; KLT alone 1.9 mean, 4.6 max, 1.4 %, 0.69 px)
    assert met["reprojection_rms_px"] < 0.8
    assert met["rotation_error_deg_mean"] < 0.6
    assert met["rotation_error_deg_max"] < 1.5
    assert met["center_error_mean_frac_diameter"] < 0.005
    r = np.linalg.norm(res.points.points, axis=1)            # the sphere of radius 0.6 m
    assert abs(np.median(r) - 0.6) < 0.02
    json.dumps(res.extras["similarity"])
    out = res.extras["write_model"](str(tmp_path / "sparse"))
    cams = read_colmap_cameras(out)
    assert [c.name for c in cams] == [c.name for c in capture.cameras]
    for back, cam in zip(cams, res.cameras):
        np.testing.assert_allclose(back.R, cam.R, atol=1e-9)
        np.testing.assert_allclose(back.t, cam.t, atol=1e-9)
    pts, lengths = read_colmap_points(out)
    np.testing.assert_allclose(pts, res.points.points, rtol=1e-12)
    assert lengths.min() >= 2


def test_factorization_run_on_the_orthographic_rig(tmp_path):
    cap = render_orbit_capture(frames=60, orthographic=True, seed=1)
    m = registry.get("factorization")
    res = m.run(cap, m.resolve({}))
    met = res.extras["metrics"]
    assert all(c.model == "orthographic" for c in res.cameras)
    assert met["affine_rms_px"] < 2.0
    # affine chains of resection / intersection drift over a 360 degree orbit of real tracks
    # (measured 4.5 mean with re-identification, 32 with KLT alone); the 1 degree holds
    # on ideal tracks (test_sfm_factorization)
    assert met["rotation_error_deg_mean"] < 8.0
    res.extras["write_model"](str(tmp_path / "sparse"))


def test_bundle_adjustment_refuses_orthographic_and_short_captures():
    cap = render_orbit_capture(frames=4, width=64, height=48, orthographic=True)
    m = registry.get("bundle_adjustment")
    with pytest.raises(InputError, match="orthographic"):
        m.run(cap, m.resolve({}))
    cap2 = render_orbit_capture(frames=4, width=64, height=48)
    cap2.frames = cap2.frames[:2]
    with pytest.raises(InputError, match="at least 3 frames"):
        m.run(cap2, m.resolve({}))
