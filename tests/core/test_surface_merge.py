"""``scanlab merge``: six partial scans of objects unlike the demo, each in its own frame
30 deg and 20 % of the diagonal away from the truth (no initial alignment), registered,
relaxed and merged; compared with the same scans fused at their true poses."""

import json

import numpy as np
import pytest

from scanlab.core.errors import InputError
from scanlab.core.io.ply import read_ply, write_ply
from scanlab.core.metrics import accuracy_completeness
from scanlab.core.surface._common import diagonal, rigid, rodrigues, rotation_angle_deg, transform_points
from scanlab.core.surface.merge import fuse_posed, merge_files, merge_scans, resolve_params
from ..scenes.surface import bumpy_object, knot_points, partial_scans


def _unknown_poses(scans, diag, deg=30.0, frac=0.2, seed=0):
    """Each scan but the first moved into a frame of its own, ``deg`` and ``frac`` of the
    diagonal away: the scans in those frames and their true poses (scan frame -> world)."""
    rng = np.random.default_rng(seed)
    points, normals, truth = [], [], []
    for k, (p, n) in enumerate(scans):
        axis = rng.normal(size=3)
        shift = rng.normal(size=3)
        M = np.eye(4) if k == 0 else rigid(
            rodrigues(np.radians(deg) * axis / np.linalg.norm(axis)),
            frac * diag * shift / np.linalg.norm(shift))
        points.append(transform_points(M, p))
        normals.append(n @ M[:3, :3].T)
        truth.append(np.linalg.inv(M))
    return points, normals, truth


def _ring(n):
    # six scanner directions around the object, alternately 22 deg above and below
    return [[np.cos(a), np.sin(a), 0.4 * (-1) ** k]
            for k, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False))]


@pytest.fixture(scope="module")
def merged():
    pts, nrm = bumpy_object(60000)
    surface, surface_normals = bumpy_object(200000)
    diag = diagonal(pts)
    scans = partial_scans(pts, nrm, _ring(6), diag / 150, noise=3e-4 * diag, seed=1)
    points, normals, truth = _unknown_poses(scans, diag)
    mesh, reg = merge_scans(points, normals)
    reference = fuse_posed(points, normals, truth)
    got = accuracy_completeness(mesh.vertices, surface, diag, surface_normals=surface_normals)
    ref = accuracy_completeness(reference.vertices, surface, diag,
                                surface_normals=surface_normals)
    return reg, truth, diag, got, ref


def test_merge_matches_the_scans_fused_at_their_true_poses(merged):
    reg, truth, diag, got, ref = merged
    assert reg.unmatched == []
    # measured: 0.0171 % / 100 % against 0.0145 % / 100 % at the true poses (1.18x)
    assert got["accuracy_rel"] <= 1.2 * ref["accuracy_rel"]
    assert got["completeness"] >= ref["completeness"] / 1.2
    for k, P in enumerate(reg.poses):
        E = np.linalg.inv(truth[k]) @ P
        # measured 0.015-0.046 deg, 1.5e-5 ... 1.6e-4 of the diagonal
        assert rotation_angle_deg(E[:3, :3]) < 0.1
        assert np.linalg.norm(E[:3, 3]) < 5e-4 * diag


def test_merge_a_knotted_tube():
    # a thin tube: its patches all look alike to the features, and 30 deg / 20 % is beyond
    # ICP's basin on it; the local rotation search finds the poses
    pts, nrm = knot_points(60000)
    surface, surface_normals = knot_points(200000, seed=5)
    diag = diagonal(pts)
    scans = partial_scans(pts, nrm, _ring(6), diag / 150, noise=3e-4 * diag, seed=1)
    points, normals, truth = _unknown_poses(scans, diag)
    mesh, reg = merge_scans(points, normals)
    assert reg.unmatched == []
    for k, P in enumerate(reg.poses):
        E = np.linalg.inv(truth[k]) @ P
        # measured 0.004-0.016 deg, up to 6.7e-5 of the diagonal
        assert rotation_angle_deg(E[:3, :3]) < 0.1
        assert np.linalg.norm(E[:3, 3]) < 5e-4 * diag
    got = accuracy_completeness(mesh.vertices, surface, diag, surface_normals=surface_normals)
    ref = accuracy_completeness(fuse_posed(points, normals, truth).vertices, surface, diag,
                                surface_normals=surface_normals)
    # measured 0.0516 % / 99.99 % against 0.0567 % / 99.99 % at the true poses
    assert got["accuracy_rel"] <= 1.2 * ref["accuracy_rel"]
    assert got["completeness"] >= ref["completeness"] / 1.2


def test_relaxation_lowers_the_loop_closure_error(merged):
    reg = merged[0]
    used = [e for e in reg.pairs if e["used"]]
    # every neighbouring pair of the ring and a few across it: loops to close
    assert len(used) > len(reg.poses) - 1
    # measured 1.6e-4 m rms before, 6.1e-5 m after
    assert reg.loop_after["rms_m"] < 0.7 * reg.loop_before["rms_m"]
    assert reg.loop_after["max_pair_m"] < reg.loop_before["max_pair_m"]
    # the wrong pairwise alignments (smooth patches laid onto others) were not kept
    for e in used:
        assert e["residual_after"] < 1e-3 * reg.diagonal


def test_merge_files_writes_the_mesh_report_and_names_a_stray_scan(tmp_path):
    pts, nrm = bumpy_object(20000)
    diag = diagonal(pts)
    scans = partial_scans(pts, nrm, _ring(6), diag / 120, noise=3e-4 * diag, seed=2)
    points, normals, truth = _unknown_poses(scans, diag, seed=3)
    paths = []
    for k, (p, n) in enumerate(zip(points, normals)):
        paths.append(tmp_path / f"scan{k}.ply")
        write_ply(paths[-1], p, normals=n)
    # a flat patch far away: overlaps nothing, must be named and left out
    rng = np.random.default_rng(0)
    q = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)] + 5.0
    write_ply(tmp_path / "stray.ply", q, normals=np.tile([0.0, 0.0, 1.0], (2000, 1)))
    folder = tmp_path / "result_folder"   # a ScanLab result folder holds result.ply
    folder.mkdir()
    write_ply(folder / "result.ply", points[1], normals=normals[1])
    lines = []
    mesh, body = merge_files(paths + [tmp_path / "stray.ply", folder], tmp_path / "m.ply",
                             report_path=tmp_path / "m.merge.json",
                             progress=lambda f, m: lines.append((f, m)))
    assert body["unmatched"] == ["stray.ply"]
    on_disk = json.loads((tmp_path / "m.merge.json").read_text())
    assert on_disk["frame"] == "scan0.ply"
    assert set(on_disk["poses"]) == {f"scan{k}.ply" for k in range(6)} | {"stray.ply",
                                                                           "result_folder"}
    assert on_disk["poses"]["stray.ply"] is None
    assert on_disk["loop_closure_after"]["rms_m"] <= on_disk["loop_closure_before"]["rms_m"]
    # the result folder holds the same scan as scan1: the two poses agree
    P1 = np.array(on_disk["poses"]["scan1.ply"])
    Pf = np.array(on_disk["poses"]["result_folder"])
    assert rotation_angle_deg((np.linalg.inv(P1) @ Pf)[:3, :3]) < 0.05
    assert np.linalg.norm(P1[:3, 3] - Pf[:3, 3]) < 1e-3 * diag
    for pr in on_disk["pairs"]:
        if pr["used"]:
            assert pr["rmse_m"] >= 0 and pr["residual_after_m"] is not None
    assert len(read_ply(tmp_path / "m.ply")["points"]) == len(mesh.vertices)
    assert lines and lines[-1][0] == 1.0
    assert [f for f, _ in lines] == sorted(f for f, _ in lines)
    # the mesh is in scan0's frame: close to the true surface there
    acc = accuracy_completeness(mesh.vertices, pts, diag)
    assert acc["accuracy_rel"] < 0.005


def test_bad_merge_input_is_refused(tmp_path):
    with pytest.raises(InputError, match="at least two"):
        merge_scans([np.zeros((30, 3))], [np.tile([0, 0, 1.0], (30, 1))])
    with pytest.raises(InputError, match="does not exist"):
        merge_files([tmp_path / "a.ply", tmp_path / "b.ply"], tmp_path / "m.ply")
    with pytest.raises(Exception, match="min_overlap"):
        resolve_params({"min_overlap": "2"})
    with pytest.raises(InputError, match="no parameter"):
        resolve_params({"overlap": "0.2"})
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="result.ply"):
        merge_files([tmp_path / "empty", tmp_path / "empty"], tmp_path / "m.ply")


def test_merge_command_line(tmp_path):
    import subprocess
    import sys
    pts, nrm = bumpy_object(12000)
    diag = diagonal(pts)
    scans = partial_scans(pts, nrm, _ring(4), diag / 100, noise=3e-4 * diag, seed=4)
    points, normals, _ = _unknown_poses(scans, diag, deg=15.0, frac=0.05, seed=5)
    args = []
    for k, (p, n) in enumerate(zip(points, normals)):
        write_ply(tmp_path / f"s{k}.ply", p, normals=n)
        args.append(str(tmp_path / f"s{k}.ply"))

    def run(*extra):
        return subprocess.run([sys.executable, "-m", "scanlab.jobs.cli", "merge", *args, "--out",
                               str(tmp_path / "m.ply"), *extra], capture_output=True, text=True,
                              timeout=600)

    out = run("--set", "resolution=96")
    assert out.returncode == 0, out.stderr
    assert "loop closure:" in out.stdout and "written to" in out.stdout
    assert "pair s0.ply - s" in out.stdout
    body = json.loads((tmp_path / "m.merge.json").read_text())
    assert body["params"]["resolution"] == 96 and body["unmatched"] == []
    again = run()
    assert again.returncode != 0 and "--force" in again.stderr
    bad = run("--force", "--set", "min_overlap=3")
    assert bad.returncode != 0 and "min_overlap" in bad.stderr


def test_pose_noise_views_are_registered_back():
    from types import SimpleNamespace

    from scanlab.core.results import PointCloud
    from scanlab.jobs.fused_scan import register_noisy_views, resolve_options
    pts, nrm = bumpy_object(30000, center=(0.3, -0.2, 0.5))
    diag = diagonal(pts)
    scans = partial_scans(pts, nrm, _ring(6), diag / 120, noise=3e-4 * diag, seed=6)
    results = [PointCloud(p, None, n) for p, n in scans]
    caps = [SimpleNamespace(bounds=(pts.min(axis=0), pts.max(axis=0)))] * 6
    noise = {"pose_noise_deg": 15.0, "pose_noise_frac": 0.05, "pose_noise_seed": 0}
    out, kept, report = register_noisy_views(results, caps, noise)
    assert len(out) == 6 and report["unmatched"] == []
    for v, res, (p, _) in zip(report["views"][1:], out[1:], scans[1:]):
        assert v["applied_deg"] == pytest.approx(15.0) and v["applied_frac"] == pytest.approx(0.05)
        assert v["error_deg"] < 0.1 and v["error_frac"] < 5e-4
        # the registered view lies where the true scan lies (same points, same order)
        d = np.linalg.norm(res.points - p, axis=1)
        assert np.sqrt(np.mean(d ** 2)) < 5e-4 * diag
    opts = resolve_options("tof", "tsdf", views=6,
                           fuse_params={"pose_noise_deg": "15", "resolution": "96"})
    assert opts["pose_noise"]["pose_noise_deg"] == 15.0 and "pose_noise_deg" not in opts["params"]
    with pytest.raises(InputError, match="views"):
        resolve_options("tof", "tsdf", views=1, fuse_params={"pose_noise_deg": "15"})
    with pytest.raises(InputError, match="pose_noise"):
        resolve_options("tof", "tsdf", views=4, fuse_params={"pose_noise_frac": "2"})
