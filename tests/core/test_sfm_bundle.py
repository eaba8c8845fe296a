"""Bundle adjustment on synthetic orbits (numpy projections, no rendering): the issue's numbers."""

import numpy as np
import pytest

from scanlab.core.errors import InputError
from scanlab.core.sfm.bundle import bundle_adjust
from scanlab.core.sfm.geometry import (pose_errors, rodrigues, similarity_to_truth, umeyama)
from scanlab.core.sfm.incremental import incremental_reconstruction
from ..scenes.sfm import observations, orbit_scene


@pytest.fixture(scope="module")
def scene():
    # 60 cameras orbiting a bumpy object, 0.5 px Gaussian noise on every projection
    return orbit_scene(frames=60, points=800, noise_px=0.5, seed=3)


def _evaluate(sc, res, pts_idx):
    sim = similarity_to_truth(res.Rs, res.ts, sc.Rs, sc.ts)
    rot, cerr = pose_errors(res.Rs, res.ts, sc.Rs, sc.ts, sim)
    Xa = sim["scale"] * res.points @ sim["rotation"].T + sim["translation"]
    perr = np.linalg.norm(Xa - sc.points[pts_idx], axis=1) / sc.diagonal
    return rot, cerr / sc.orbit_diameter, perr


def test_incremental_then_bundle_meets_the_issue_numbers(scene):
    sc = scene
    Rs, ts, X, placed = incremental_reconstruction(sc.uv, sc.K)
    assert placed.all()
    ok = np.isfinite(X[:, 0])
    assert ok.mean() > 0.9
    ci, pi, ob = observations(sc.uv[:, ok])
    res = bundle_adjust(Rs, ts, X[ok], ci, pi, ob, sc.K, fixed_cameras=(0,))
    rot, cfrac, perr = _evaluate(sc, res, np.nonzero(ok)[0])
    assert res.rms < 0.6                       # per image coordinate, pixels
    assert cfrac.max() < 0.005                 # 0.5 % of the orbit diameter
    assert rot.max() < 0.5                     # degrees
    assert np.quantile(perr, 0.9) < 0.01       # 1 % of the bounding-box diagonal
    assert res.history[-1] <= res.history[0]


def test_focal_length_and_huber_with_outliers(scene):
    sc = scene
    rng = np.random.default_rng(0)
    ci, pi, ob = observations(sc.uv)
    ob = ob.copy()
    out = rng.random(len(ob)) < 0.03           # 3 % gross outliers of 20 px
    ob[out] += rng.normal(scale=20.0, size=(int(out.sum()), 2))
    Rs = np.array([rodrigues(rng.normal(scale=0.01, size=3)) @ R for R in sc.Rs])
    ts = sc.ts + rng.normal(scale=0.02, size=sc.ts.shape)
    X = sc.points + rng.normal(scale=0.01, size=sc.points.shape)
    K0 = sc.K.copy()
    K0[0, 0] *= 1.04
    K0[1, 1] *= 1.04
    res = bundle_adjust(Rs, ts, X, ci, pi, ob, K0, refine_focal=True, huber_px=1.0,
                        fixed_cameras=(0,))
    assert abs(res.K[0, 0, 0] / sc.K[0, 0] - 1) < 0.005
    rot, cfrac, perr = _evaluate(sc, res, np.arange(len(sc.points)))
    assert rot.max() < 0.5 and cfrac.max() < 0.005
    inl = np.linalg.norm(res.residuals[~out], axis=1)
    assert np.sqrt(np.mean(inl ** 2) / 2) < 0.6


def test_per_camera_intrinsics_and_distortion_model():
    # the BAL model (focal, k1, k2 per camera) starting at the noise-free truth stays there
    sc = orbit_scene(frames=12, points=300, noise_px=0.0, seed=5)
    ci, pi, ob = observations(sc.uv)
    res = bundle_adjust(sc.Rs, sc.ts, sc.points, ci, pi, ob, sc.K, refine_focal=True,
                        refine_distortion=True, shared_intrinsics=False, huber_px=0.0,
                        fixed_cameras=(0,), max_iterations=10)
    assert res.rms < 1e-6
    np.testing.assert_allclose(res.K[:, 0, 0], sc.K[0, 0], rtol=1e-6)


def test_bad_input_raises():
    sc = orbit_scene(frames=8, points=100, seed=1)
    ci, pi, ob = observations(sc.uv)
    bad = sc.points.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        bundle_adjust(sc.Rs, sc.ts, bad, ci, pi, ob, sc.K)
    keep = ~((pi == 0) & (ci > ci[pi == 0].min()))     # point 0 seen only once
    with pytest.raises(InputError, match="fewer than two"):
        bundle_adjust(sc.Rs, sc.ts, sc.points, ci[keep], pi[keep], ob[keep], sc.K)
    with pytest.raises(InputError, match="at least 2 cameras"):
        bundle_adjust(sc.Rs[:1], sc.ts[:1], sc.points, ci * 0, pi, ob, sc.K)


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(50, 3))
    R = rodrigues(np.array([0.3, -0.2, 0.9]))
    dst = 2.5 * src @ R.T + np.array([1.0, -2.0, 0.5])
    s, G, T = umeyama(src, dst)
    assert abs(s - 2.5) < 1e-9
    np.testing.assert_allclose(G, R, atol=1e-9)
    np.testing.assert_allclose(T, [1.0, -2.0, 0.5], atol=1e-9)
