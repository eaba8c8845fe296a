"""ICP and global alignment against known poses of synthetic scans (noise-free and noisy)."""

import numpy as np
import pytest

from scanlab.core.errors import InputError
from scanlab.core.surface import align_pairs_global, estimate_normals, icp
from scanlab.core.surface._common import diagonal, rigid, rodrigues, rotation_angle_deg, transform_points
from ..scenes.surface import bumpy_object, scan_of, sphere_points


@pytest.fixture(scope="module")
def scans():
    pts, nrm = bumpy_object(40000)
    ia = scan_of(pts, nrm, [1.0, 0.0, 0.3])
    ib = scan_of(pts, nrm, [np.cos(np.radians(45)), np.sin(np.radians(45)), 0.3])
    return pts, nrm, ia, ib, diagonal(pts)


@pytest.fixture(scope="module")
def noisy_scans():
    """Two scans of the object sampled independently (no shared points), 0.05 % noise each:
    target A, source B (not yet moved) and the diagonal."""
    pts, nrm = bumpy_object(40000)
    pts2, nrm2 = bumpy_object(37000)
    diag = diagonal(pts)
    rng = np.random.default_rng(3)
    A = pts[scan_of(pts, nrm, [1.0, 0.0, 0.3])]
    B = pts2[scan_of(pts2, nrm2, [0.7, 0.7, 0.3])]
    A = A + rng.normal(scale=5e-4 * diag, size=A.shape)
    B = B + rng.normal(scale=5e-4 * diag, size=B.shape)
    return A, B, diag


def _misalignment(diag, deg=10.0, frac=0.05):
    axis = np.array([0.3, -0.5, 0.8])
    axis /= np.linalg.norm(axis)
    shift = np.array([0.6, 0.64, -0.48])  # unit vector
    return rigid(rodrigues(np.radians(deg) * axis), frac * diag * shift)


def test_point_to_plane_from_10deg_5pct(scans):
    pts, nrm, ia, ib, diag = scans
    A, B = pts[ia], pts[ib]
    M = _misalignment(diag)
    res = icp(transform_points(M, B), A, method="point_to_plane")
    E = res.transform @ M  # identity when the misalignment is undone
    assert rotation_angle_deg(E[:3, :3]) < 0.1
    assert np.linalg.norm(E[:3, 3]) < 5e-4 * diag
    assert res.rmse < 5e-4 * diag
    # the same samples in the overlap, compared one to one
    _, pa, pb = np.intersect1d(ia, ib, return_indices=True)
    d = transform_points(res.transform, transform_points(M, B[pb])) - A[pa]
    assert np.sqrt(np.mean(np.sum(d ** 2, axis=1))) < 5e-4 * diag
    assert 0.3 < res.fitness <= 1.0


def test_point_to_plane_noisy_independent_sampling(noisy_scans):
    A, B, diag = noisy_scans
    M = _misalignment(diag)
    res = icp(transform_points(M, B), A)
    E = res.transform @ M
    assert rotation_angle_deg(E[:3, :3]) < 0.1
    assert np.linalg.norm(E[:3, 3]) < 1e-3 * diag


def test_point_to_point_from_10deg_5pct(scans):
    # the figure: 10 deg and 5 % of the diagonal, noise-free partial scans
    pts, nrm, ia, ib, diag = scans
    A, B = pts[ia], pts[ib]
    M = _misalignment(diag)
    res = icp(transform_points(M, B), A, method="point_to_point")
    E = res.transform @ M
    assert rotation_angle_deg(E[:3, :3]) < 0.1
    assert np.linalg.norm(E[:3, 3]) < 5e-4 * diag
    assert res.rmse < 5e-4 * diag


def test_point_to_point_plain_nearest_samples_does_not_get_there(scans):
    # the same start with the textbook variant (nearest sample, no boundary rejection, no
    # acceleration) stays degrees off: what the surface pairing and acceleration are for
    pts, nrm, ia, ib, diag = scans
    M = _misalignment(diag)
    res = icp(transform_points(M, pts[ib]), pts[ia], method="point_to_point", closest="sample",
              reject_boundary=False, history=0, max_iterations=30)
    assert rotation_angle_deg((res.transform @ M)[:3, :3]) > 1.0


def test_point_to_point_noisy_independent_sampling(noisy_scans):
    A, B, diag = noisy_scans
    M = _misalignment(diag)
    res = icp(transform_points(M, B), A, method="point_to_point")
    E = res.transform @ M
    # noise of 0.05 % of the diagonal on both clouds: measured 0.05 deg, 5e-5 diag
    assert rotation_angle_deg(E[:3, :3]) < 0.3
    assert np.linalg.norm(E[:3, 3]) < 1e-3 * diag


def test_point_to_point_exact_from_small_misalignment():
    rng = np.random.default_rng(1)
    cloud = rng.uniform(-0.5, 0.5, (4000, 3))
    diag = diagonal(cloud)
    M = _misalignment(diag, deg=3.0, frac=0.01)
    res = icp(transform_points(M, cloud), cloud, method="point_to_point", trim=1.0)
    E = res.transform @ M
    assert rotation_angle_deg(E[:3, :3]) < 1e-3
    assert res.rmse < 1e-6 * diag


def test_global_relaxation_closes_the_loop():
    pts, nrm = bumpy_object(30000)
    diag = diagonal(pts)
    rng = np.random.default_rng(7)
    clouds, truth, init = [], [], []
    n = 6
    for k in range(n):
        a = 2 * np.pi * k / n
        idx = scan_of(pts, nrm, [np.cos(a), np.sin(a), 0.3])
        local = rigid(rodrigues(rng.normal(size=3) * 0.3), rng.normal(size=3) * 0.2)
        P = np.linalg.inv(local)  # true pose: local frame -> world
        c = transform_points(local, pts[idx]) + rng.normal(scale=3e-4 * diag, size=(len(idx), 3))
        clouds.append(c)
        truth.append(P)
        noise = rigid(rodrigues(rng.normal(size=3) * np.radians(2.0) / np.sqrt(3)),
                      rng.normal(size=3) * 0.01 * diag / np.sqrt(3))
        init.append(P if k == 0 else noise @ P)
    pairs = [(k, (k + 1) % n) for k in range(n)]
    res = align_pairs_global(clouds, pairs=pairs, init_poses=init)
    assert len(res.pairs) == n
    assert res.residual_after <= res.residual_before + 1e-12
    for k in range(n):
        E = np.linalg.inv(truth[k]) @ res.poses[k]
        assert rotation_angle_deg(E[:3, :3]) < 0.1
        assert np.linalg.norm(E[:3, 3]) < 1e-3 * diag


def test_estimated_normals_match_the_sphere():
    pts, nrm = sphere_points(20000, 0.5, seed=4)
    est = estimate_normals(pts, k=12, orient="outward")
    cos = np.sum(est * nrm, axis=1)
    assert np.quantile(cos, 0.01) > np.cos(np.radians(3.0))


def test_bad_clouds_are_refused():
    good = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(InputError, match="at least"):
        icp(np.zeros((0, 3)), good)
    bad = good.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        icp(bad, good)
    with pytest.raises(InputError, match="shape"):
        icp(good[:, :2], good)
    with pytest.raises(InputError, match="method"):
        icp(good, good, method="magic")
