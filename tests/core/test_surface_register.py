"""Pair alignment at the defaults (``scanlab align``) on partial scans of objects unlike the
demo, against the known poses; coarse registration without an initial alignment."""

import numpy as np
import pytest

from scanlab.core.io.ply import read_ply, write_ply
from scanlab.core.surface import align_files, icp
from scanlab.core.surface._common import diagonal, rigid, rodrigues, rotation_angle_deg, transform_points
from scanlab.core.surface.register import align_pair, fpfh, prepare, voxel_downsample
from ..scenes.surface import bumpy_object, knot_points, visible_scan


def _misalignment(diag, deg, frac, seed):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    shift = rng.normal(size=3)
    return rigid(rodrigues(np.radians(deg) * axis / np.linalg.norm(axis)),
                 frac * diag * shift / np.linalg.norm(shift))


def _scan_pair(pts, nrm, separation_deg, seed):
    """Two partial scans (scanner directions ``separation_deg`` apart), each an independent
    half of the visible samples with 0.03 % of the diagonal of noise: target A, source B,
    B's true points, normals of both, the diagonal and the overlap (share of B's visible
    samples that A also sees)."""
    diag = diagonal(pts)
    a = np.radians(separation_deg)
    pixel = diag / 150
    va = visible_scan(pts, nrm, [1.0, 0.0, 0.3], pixel)
    vb = visible_scan(pts, nrm, [np.cos(a), np.sin(a), 0.3], pixel)
    share = len(np.intersect1d(va, vb)) / len(vb)
    rng = np.random.default_rng(seed)
    ia = va[rng.uniform(size=len(va)) < 0.5]
    ib = vb[rng.uniform(size=len(vb)) < 0.5]
    A = pts[ia] + rng.normal(scale=3e-4 * diag, size=(len(ia), 3))
    B = pts[ib] + rng.normal(scale=3e-4 * diag, size=(len(ib), 3))
    return A, B, pts[ib], nrm[ia], nrm[ib], diag, share


@pytest.fixture(scope="module")
def knot():
    return knot_points(60000)


@pytest.fixture(scope="module")
def bumpy():
    return bumpy_object(60000)


def _error(T, M, truth, diag):
    E = T @ M
    d = transform_points(E, truth) - truth
    return np.sqrt(np.mean(np.sum(d ** 2, axis=1))) / diag, rotation_angle_deg(E[:3, :3])


@pytest.mark.parametrize("name, separation, deg, seed", [
    ("knot", 75, 15.0, 2),    # a thin tube knotted on itself: 38 % overlap
    ("knot", 60, 10.0, 0),    # 47 %
    ("bumpy", 60, 15.0, 1),   # 41 %
    ("bumpy", 75, 15.0, 3),   # 33 %
])
def test_align_defaults_converge_on_partial_overlap(request, name, separation, deg, seed):
    pts, nrm = request.getfixturevalue(name)
    A, B, truth, na, nb, diag, share = _scan_pair(pts, nrm, separation, separation)
    assert 0.3 < share < 0.5
    M = _misalignment(diag, deg, 0.05, seed)
    res = align_pair(transform_points(M, B), A, nb @ M[:3, :3].T, na)
    err, rot = _error(res.transform, M, truth, diag)
    # measured: knot 9e-5 / 4.7e-5, bumpy 7e-5 / 1.2e-4 of the diagonal; 0.008-0.03 deg
    assert err < 5e-4
    assert rot < 0.1


def _halves(pts, nrm, share, axis, seed):
    """Two halves of an all-round scan that overlap by ``share`` of each (split across
    ``axis``), independently resampled (60 %) with 0.03 % of the diagonal of noise."""
    x = pts[:, axis]
    f = 1.0 / (2.0 - share)
    ia = np.flatnonzero(x <= np.quantile(x, f))
    ib = np.flatnonzero(x >= np.quantile(x, 1.0 - f))
    rng = np.random.default_rng(seed)
    ia = ia[rng.uniform(size=len(ia)) < 0.6]
    ib = ib[rng.uniform(size=len(ib)) < 0.6]
    diag = diagonal(pts)
    A = pts[ia] + rng.normal(scale=3e-4 * diag, size=(len(ia), 3))
    B = pts[ib] + rng.normal(scale=3e-4 * diag, size=(len(ib), 3))
    return A, B, pts[ib], nrm[ia], nrm[ib], diag


@pytest.mark.parametrize("name, axis", [("knot", 1), ("bumpy", 0), ("bumpy", 1)])
def test_align_defaults_on_halves_where_the_old_default_failed(request, name, axis):
    # the case: two halves of a scan overlapping by 40 %, moved by 10 deg and 5 %
    pts, nrm = request.getfixturevalue(name)
    A, B, truth, na, nb, diag = _halves(pts, nrm, 0.4, axis, 1)
    M = _misalignment(diag, 10.0, 0.05, 0)
    res = align_pair(transform_points(M, B), A, nb @ M[:3, :3].T, na)
    err, rot = _error(res.transform, M, truth, diag)
    assert err < 5e-4 and rot < 0.1  # measured 3.6e-5 / 1.0e-4 / 4.9e-5 of the diagonal
    # the default before (point-to-plane from the start, pairs on the target's boundary kept)
    old = icp(transform_points(M, B), A, target_normals=na, reject_boundary=False,
              auto_trim=False)
    old_err, _ = _error(old.transform, M, truth, diag)
    assert old_err > 5e-3  # measured 5.8e-2 / 5.9e-2 / 4.1e-2 of the diagonal (8-9 deg off)


def test_align_files_defaults_on_partial_scans(tmp_path, knot):
    # the command line's path: PLY files in, the aligned copy out, nothing set
    pts, nrm = knot
    A, B, truth, na, nb, diag, _ = _scan_pair(pts, nrm, 75, 75)
    M = _misalignment(diag, 15.0, 0.05, 4)
    write_ply(tmp_path / "src.ply", transform_points(M, B), normals=nb @ M[:3, :3].T)
    write_ply(tmp_path / "tgt.ply", A, normals=na)
    T, rmse = align_files(tmp_path / "src.ply", tmp_path / "tgt.ply", tmp_path / "out.ply")
    err, rot = _error(T, M, truth, diag)
    assert err < 5e-4 and rot < 0.1  # measured 9e-5, 0.008 deg
    out = read_ply(tmp_path / "out.ply")
    assert np.sqrt(np.mean(np.sum((out["points"] - B) ** 2, axis=1))) < 5e-4 * diag


def test_coarse_alignment_without_initial_pose(bumpy):
    # 30 deg and 20 % of the diagonal apart: beyond ICP's basin, found from the features
    pts, nrm = bumpy
    A, B, truth, na, nb, diag, _ = _scan_pair(pts, nrm, 60, 60)
    M = _misalignment(diag, 30.0, 0.2, 2)
    res = align_pair(transform_points(M, B), A, nb @ M[:3, :3].T, na, coarse=True)
    err, rot = _error(res.transform, M, truth, diag)
    assert err < 5e-4 and rot < 0.1


def test_fpfh_is_invariant_to_a_rigid_motion(bumpy):
    pts, nrm = bumpy
    p, n = voxel_downsample(pts, nrm, 0.02 * diagonal(pts))
    M = _misalignment(1.0, 40.0, 0.3, 5)
    f0 = fpfh(p, n, 0.1 * diagonal(pts))
    f1 = fpfh(transform_points(M, p), n @ M[:3, :3].T, 0.1 * diagonal(pts))
    assert f0.shape == (len(p), 33)
    assert np.abs(f0 - f1).max() < 1e-6 * np.abs(f0).max()
    # each of the three histograms of a point with neighbours sums to 200 (SPFH + neighbours)
    s = f0.reshape(len(p), 3, 11).sum(axis=2)
    assert np.allclose(s[s[:, 0] > 0], 200.0, atol=1e-6)


def test_prepare_refuses_a_voxel_larger_than_the_scan():
    pts, nrm = bumpy_object(2000)
    from scanlab.core.errors import InputError
    with pytest.raises(InputError, match="voxel"):
        prepare(pts, nrm, 10.0)
