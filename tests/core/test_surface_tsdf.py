"""TSDF fusion of analytic depth maps (sphere, box) from three partial views."""

import numpy as np
import pytest

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.errors import InputError, MemoryLimitError
from scanlab.core.results import DepthMap
from scanlab.core.surface import clean_mesh, fuse, tsdf_from_points, tsdf_fuse
from ..scenes.surface import box_depth, render_textured_sphere, sphere_points, sphere_texture

R = 0.5
DIAG = 2 * R * np.sqrt(3)


def _cameras(n=3, dist=2.0, elev=0.6, size=(320, 240), f=300):
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n + 0.3
        eye = np.array([dist * np.cos(a), dist * np.sin(a), elev])
        Rm, t = look_at(eye, [0, 0, 0])
        cams.append(Camera(f"cam{k}", size[0], size[1], intrinsics(size[0], size[1], f), Rm, t))
    return cams


@pytest.fixture(scope="module")
def sphere_views():
    cams = _cameras()
    out = [render_textured_sphere(c, R) for c in cams]
    return cams, [o[2] for o in out], [o[0] for o in out]


def test_sphere_from_three_views(sphere_views):
    cams, depths, images = sphere_views
    mesh = tsdf_fuse(depths, cams, images, resolution=96)
    err = np.abs(np.linalg.norm(mesh.vertices, axis=1) - R)
    assert np.mean(err <= 0.003 * DIAG) >= 0.9
    w = mesh.attributes["weight"]
    assert w.shape == (len(mesh.vertices),) and w.min() > 0
    # colour averaged from the images
    assert np.mean(np.abs(mesh.colors - sphere_texture(mesh.vertices))) < 0.02
    # outward faces: normals agree with the radial direction
    radial = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    assert np.median(np.sum(mesh.normals * radial, axis=1)) > 0.95


def test_box_from_three_views():
    half = np.array([0.3, 0.25, 0.2])
    cams = _cameras(elev=1.2)
    dms = [DepthMap(box_depth(c, half), c) for c in cams]
    mesh = fuse(dms, method="tsdf", resolution=128)
    p = np.abs(mesh.vertices) - half
    outside = np.linalg.norm(np.maximum(p, 0), axis=1)
    inside = np.minimum(p.max(axis=1), 0)
    dist = np.abs(outside + inside)
    diag = 2 * np.linalg.norm(half)
    assert np.mean(dist <= 0.003 * diag) >= 0.9


def test_tsdf_of_oriented_points_is_closed():
    pts, nrm = sphere_points(60000, R, seed=5)
    mesh = tsdf_from_points(pts, nrm, resolution=80)
    err = np.abs(np.linalg.norm(mesh.vertices, axis=1) - R)
    assert np.mean(err <= 0.003 * DIAG) >= 0.9
    _, rep = clean_mesh(mesh)
    assert rep.watertight


def test_empty_and_oversized_inputs(sphere_views, monkeypatch):
    cams, depths, _ = sphere_views
    with pytest.raises(InputError, match="empty"):
        tsdf_fuse([np.full(d.shape, np.nan) for d in depths], cams)
    with pytest.raises(InputError, match="camera"):
        tsdf_fuse(depths, cams[:2])
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "1")
    with pytest.raises(MemoryLimitError, match="TSDF volume"):
        tsdf_fuse(depths, cams, resolution=256)
