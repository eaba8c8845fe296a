"""Tomasi-Kanade factorization (affine, metric upgrade, missing data) and Sturm-Triggs."""

import numpy as np
import pytest

from scanlab.core.errors import InputError
from scanlab.core.sfm.factorization import (affine_factorization, affine_to_metric,
                                            largest_complete_block, metric_upgrade,
                                            necker_reverse, projective_to_metric,
                                            sturm_triggs, tomasi_kanade)
from scanlab.core.sfm.geometry import pose_errors, similarity_to_truth
from ..scenes.sfm import orbit_scene


def _best_twin(sc, Rs, s, a, S):
    """Rotation errors of the better of the two Necker twins (the images cannot tell)."""
    best = None
    for R_, S_ in ((Rs, S), necker_reverse(Rs, S)):
        ts = np.zeros((len(R_), 3))
        ts[:, :2] = (a - sc.K[:2, 2]) / s[:, None]
        sim = similarity_to_truth(R_, ts, sc.Rs, sc.ts, orthographic=True)
        rot, terr = pose_errors(R_, ts, sc.Rs, sc.ts, sim, orthographic=True)
        Xa = sim["scale"] * S_ @ sim["rotation"].T + sim["translation"]
        if best is None or rot.mean() < best[0].mean():
            best = (rot, terr, Xa)
    return best


def test_orthographic_orbit_rotations_within_one_degree():
    sc = orbit_scene(frames=60, points=800, noise_px=0.5, orthographic=True, seed=2)
    assert np.isnan(sc.uv).any()                          # missing data: points turn away
    rec = affine_factorization(sc.uv)
    assert np.isfinite(rec.M).all() and np.isfinite(rec.S).all()
    assert rec.rms < 0.6
    Rs, s, a, S = affine_to_metric(rec, scale=sc.K[0, 0])
    np.testing.assert_allclose(s, sc.K[0, 0], rtol=0.01)  # pixels per metre recovered
    rot, terr, Xa = _best_twin(sc, Rs, s, a, S)
    assert rot.max() < 1.0
    err = np.linalg.norm(Xa - sc.points, axis=1) / sc.diagonal
    assert np.quantile(err, 0.9) < 0.01


def test_complete_noise_free_factorization_is_exact():
    sc = orbit_scene(frames=10, points=200, noise_px=0.0, orthographic=True, seed=4,
                     min_cos=-2.0)                        # every point seen: complete data
    assert np.isfinite(sc.uv).all()
    M, a, S, sv = tomasi_kanade(sc.uv)
    assert sv[3] < 1e-8 * sv[0]                           # rank 3
    A = metric_upgrade(M, scale=sc.K[0, 0])
    Mm = M @ A
    i, j = Mm[:, 0], Mm[:, 1]
    np.testing.assert_allclose(np.sum(i * j, 1), 0, atol=1e-6 * sc.K[0, 0] ** 2)
    np.testing.assert_allclose(np.linalg.norm(i, axis=1), sc.K[0, 0], rtol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(j, axis=1), sc.K[0, 0], rtol=1e-8)


def test_largest_complete_block_is_complete():
    sc = orbit_scene(frames=30, points=400, seed=1)
    vis = np.all(np.isfinite(sc.uv), axis=2)
    frames, pts = largest_complete_block(vis)
    assert len(frames) >= 3 and len(pts) >= 20
    assert vis[np.ix_(frames, pts)].all()
    assert np.all(np.diff(frames) == 1)


def test_sturm_triggs_recovers_a_perspective_block():
    sc = orbit_scene(frames=8, points=150, noise_px=0.0, distance=1.6, min_cos=-2.0, seed=6,
                     elevation_deg=30.0)
    full = np.isfinite(sc.uv).all(axis=(0, 2))
    assert full.sum() >= 50
    x = (sc.uv[:, full] - sc.K[:2, 2]) / sc.K[0, 0]

    def fit(P, X):
        proj = np.einsum("fij,nj->fni", P, X)
        return np.abs(proj[..., :2] / proj[..., 2:] - x).max()

    P1, X1, _ = sturm_triggs(x, iterations=1)                # the affine start
    P, X, lam = sturm_triggs(x, iterations=100)
    assert fit(P, X) < 1e-6 < fit(P1, X1)                   # the depths converge: exact fit
    Rs, ts, Xe = projective_to_metric(P, X)
    sim = similarity_to_truth(Rs, ts, sc.Rs, sc.ts)
    rot, cerr = pose_errors(Rs, ts, sc.Rs, sc.ts, sim)
    assert rot.max() < 0.01                                  # degrees, noise-free
    Xa = sim["scale"] * Xe @ sim["rotation"].T + sim["translation"]
    np.testing.assert_allclose(Xa, sc.points[full], atol=1e-6 * sc.diagonal)


def test_degenerate_and_short_input_raise():
    sc = orbit_scene(frames=10, points=50, orthographic=True, seed=0, min_cos=-2.0)
    with pytest.raises(InputError, match="at least 3 frames"):
        affine_factorization(sc.uv[:2])
    rng = np.random.default_rng(0)                        # collinear points: rank 1
    flat = rng.normal(size=(10, 1, 2)) + rng.normal(size=(10, 1, 2)) * rng.random((1, 50, 1))
    with pytest.raises(InputError, match="degenerate|rank"):
        tomasi_kanade(flat)
    with pytest.raises(InputError, match="tracks"):
        affine_factorization(np.full((10, 5, 2), np.nan))
