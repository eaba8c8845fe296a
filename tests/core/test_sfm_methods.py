"""The registered methods on rendered (numpy ray-cast) orbit captures, end to end."""

import json

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.errors import InputError
from scanlab.core.io.exchange import read_colmap_cameras
from scanlab.core.sfm.colmap import read_colmap_points
from ..scenes.sfm import render_orbit_capture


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
    assert met["reprojection_rms_per_axis_px"] < 0.8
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
    # one 3D point per 2D observation: no two points observed at one position of an image
    from scipy.spatial import cKDTree
    rows = [ln for ln in open(f"{out}/images.txt") if not ln.startswith("#")]
    shared = 0
    for obs in rows[1::2]:                                   # loop over images
        p = np.array(obs.split(), float).reshape(-1, 3)
        pairs = cKDTree(p[:, :2]).query_pairs(0.5, output_type="ndarray")
        shared += int(np.sum(p[pairs[:, 0], 2] != p[pairs[:, 1], 2]))
    assert shared == 0 and met["observations"] == int(lengths.sum())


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


def test_reprojection_summary_reports_colmaps_mean_beside_the_rms():
    from scanlab.core.sfm.methods import reprojection_summary
    e = np.array([0.3, 0.4, 0.5, 2.0])
    s = reprojection_summary(e)
    assert s["reprojection_error_mean_px"] == pytest.approx(0.8)         # COLMAP's figure
    assert s["reprojection_error_rms_px"] == pytest.approx(np.sqrt(np.mean(e ** 2)))
    assert s["reprojection_rms_per_axis_px"] == pytest.approx(np.sqrt(np.mean(e ** 2) / 2))
    assert s["reprojection_error_median_px"] == pytest.approx(0.45) and s["observations"] == 4


def test_factorization_model_loses_its_gross_outliers():
    """Observations 50-600 px off (a track that slid onto other texture) leave the model, the
    points they spoiled are re-triangulated from their other views, and the count is given."""
    from scanlab.core.sfm.methods import _reject_outliers
    from ..scenes.sfm import observations, orbit_scene
    sc = orbit_scene(frames=12, points=400, noise_px=0.3, seed=2)
    ci, pi, ob = observations(sc.uv)
    rng = np.random.default_rng(0)
    wrong = np.zeros(len(ob), bool)
    wrong[rng.choice(len(ob), 60, replace=False)] = True
    ob = ob.copy()
    ob[wrong] += rng.uniform(50, 600, (60, 2)) * rng.choice([-1, 1], (60, 2))
    X, (ci2, pi2, ob2), e, counts = _reject_outliers(sc.Rs, sc.ts, sc.points, ci, pi, ob, sc.K,
                                                     retriangulate=True)
    assert counts["outlier_observations"] == 60                        # all of them, no more
    assert counts["outlier_points"] <= 5                               # seen twice: nothing left
    assert e.max() < counts["outlier_threshold_px"] and np.median(e) < 0.5
    assert len(X) == pi2.max() + 1 == len(sc.points) - counts["outlier_points"]
    # the re-triangulated points are back on the truth (noise 0.3 px, cameras 3 m away)
    from scipy.spatial import cKDTree
    d, _ = cKDTree(sc.points).query(X)
    assert d.max() < 0.01                                              # metres


def test_no_two_tracks_share_an_observation():
    """Two tracks on one image position (a SIFT keypoint per orientation, KLT tracks that met)
    would be two 3D points for one 2D observation: the longer track keeps it."""
    from scanlab.core.sfm.tracking import Tracks, drop_shared_observations
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 200, (5, 40, 2))
    uv[:, 30:] = np.nan
    uv[:3, 30] = uv[:3, 0] + 0.2                 # a short twin of track 0 in frames 0-2
    uv[1:3, 31] = uv[1:3, 5]                     # an exact duplicate of track 5
    vis = np.all(np.isfinite(uv), axis=2)
    tr = Tracks(uv, np.zeros(40, np.int64), np.full(40, 5), {"lengths": vis.sum(0)})
    out = drop_shared_observations(tr, tol_px=0.5)
    assert out.stats["shared_observations_dropped"] == 5
    assert np.isfinite(out.uv[:, :30]).all()                   # the long tracks keep all
    assert not np.isfinite(out.uv[:, 30:]).any()
