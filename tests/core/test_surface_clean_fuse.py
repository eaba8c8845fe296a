"""Mesh clean-up (components, holes) and the one-call entry points (fuse, align, mesh)."""

import numpy as np
import pytest
from skimage.measure import marching_cubes

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.errors import InputError
from scanlab.core.io.ply import read_ply, write_ply
from scanlab.core.results import DepthMap, Mesh, PointCloud
from scanlab.core.surface import align_files, boundary_loops, clean_mesh, fuse, mesh_file
from scanlab.core.surface._common import rigid, rodrigues, rotation_angle_deg, transform_points
from ..scenes.surface import bumpy_object, scan_of, sphere_depth, sphere_points


def _ball(r, c, n=24):
    h = 2.4 * r / (n - 1)
    g = np.mgrid[0:n, 0:n, 0:n] * h - 1.2 * r
    v, f, _, _ = marching_cubes((np.sqrt((g ** 2).sum(0)) - r).astype(np.float32), 0.0)
    return v * h - 1.2 * r + np.asarray(c), f.astype(np.int64)


def test_small_components_removed_and_holes_reported():
    v1, f1 = _ball(0.5, (0, 0, 0), 40)
    v2, f2 = _ball(0.05, (2, 0, 0), 8)
    v = np.concatenate([v1, v2])
    f = np.concatenate([f1, f2 + len(v1)])
    # cut a cap: drop faces whose centroid is above z = 0.4
    cap = v[f].mean(axis=1)[:, 2] > 0.4
    mesh = Mesh(v, f[~cap], attributes={"weight": np.arange(len(v), dtype=np.float32)})
    out, rep = clean_mesh(mesh, min_faces=500)
    assert rep.components == 2 and rep.components_removed == 1
    assert out.vertices[:, 0].max() < 1.0
    assert len(rep.holes) == 1 and not rep.watertight
    # the cut: a circle of radius sqrt(0.5^2 - 0.4^2) = 0.3 at z = 0.4, zig-zagging along faces
    loop = out.vertices[rep.holes[0]]
    assert np.all(np.abs(loop[:, 2] - 0.4) < 0.05)
    assert 1.0 <= rep.hole_perimeters[0] / (2 * np.pi * 0.3) < 1.3
    assert out.attributes["weight"].shape == (len(out.vertices),)
    closed, rep2 = clean_mesh(Mesh(v1, f1))
    assert rep2.watertight and boundary_loops(closed.faces) == []


def test_fuse_depth_maps_with_both_methods():
    cams, dms = [], []
    for k in range(4):
        a = np.pi / 2 * k
        Rm, t = look_at([2 * np.cos(a), 2 * np.sin(a), 0.8], [0, 0, 0])
        cam = Camera(f"c{k}", 200, 160, intrinsics(200, 160, 190), Rm, t)
        dms.append(DepthMap(sphere_depth(cam, 0.5), cam))
    for method, kw in (("tsdf", {"resolution": 80}), ("poisson", {"depth": 6})):
        mesh = fuse(dms, method=method, **kw)
        err = np.abs(np.linalg.norm(mesh.vertices, axis=1) - 0.5)
        assert np.quantile(err, 0.9) < 0.01, method
    with pytest.raises(InputError, match="normals"):
        fuse(PointCloud(np.random.rand(100, 3)), method="poisson")
    with pytest.raises(InputError, match="method"):
        fuse(dms, method="marching")


def test_align_files_round_trip(tmp_path):
    pts, nrm = bumpy_object(30000)
    a = pts[scan_of(pts, nrm, [1, 0, 0.3])]
    b = pts[scan_of(pts, nrm, [0.7, 0.7, 0.3])]
    M = rigid(rodrigues(np.radians(5) * np.array([0.0, 0.6, 0.8])), [0.02, -0.01, 0.03])
    moved = transform_points(M, b)
    cols = np.random.default_rng(0).uniform(size=(len(b), 3))
    write_ply(tmp_path / "src.ply", moved, colors=cols)
    write_ply(tmp_path / "tgt.ply", a)
    T, rmse = align_files(tmp_path / "src.ply", tmp_path / "tgt.ply", tmp_path / "out.ply")
    assert T.shape == (4, 4) and rmse < 1e-4
    assert rotation_angle_deg((T @ M)[:3, :3]) < 0.05
    out = read_ply(tmp_path / "out.ply")
    assert len(out["points"]) == len(b)
    assert np.allclose(out["points"], b, atol=1e-4)       # same points, same order
    assert np.abs(out["colors"] - cols).max() <= 0.5 / 255 + 1e-6


def test_mesh_file(tmp_path):
    pts, nrm = sphere_points(30000, 0.5, seed=2)
    write_ply(tmp_path / "pts.ply", pts, normals=nrm)
    mesh = mesh_file(tmp_path / "pts.ply", "poisson", tmp_path / "mesh.ply", depth=6)
    back = read_ply(tmp_path / "mesh.ply")
    assert len(back["faces"]) == len(mesh.faces) > 1000
    assert "density" in back
    mesh_file(tmp_path / "pts.ply", "tsdf", tmp_path / "mesh2.ply", resolution=64)
    assert len(read_ply(tmp_path / "mesh2.ply")["faces"]) > 1000
    write_ply(tmp_path / "bare.ply", pts)
    with pytest.raises(InputError, match="no normals"):
        mesh_file(tmp_path / "bare.ply", "poisson", tmp_path / "m3.ply")
    assert not (tmp_path / "m3.ply").exists()
