"""UV atlas and texture baking: a textured sphere re-rendered through the baked texture."""

import numpy as np
import pytest
from skimage.measure import marching_cubes

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.errors import InputError
from scanlab.core.results import Mesh
from scanlab.core.surface import bake_texture, render_textured, uv_atlas
from ..scenes.surface import render_textured_sphere

R = 0.5


def _sphere_mesh(n=40):
    h = 1.2 / (n - 1)
    g = np.mgrid[0:n, 0:n, 0:n] * h - 0.6
    v, f, _, _ = marching_cubes((np.sqrt((g ** 2).sum(0)) - R).astype(np.float32), 0.0)
    return Mesh(v * h - 0.6, f.astype(np.int64))


def _camera(k, d):
    eye = 2.0 * np.asarray(d, float) / np.linalg.norm(d)
    up = (0, 0, 1) if abs(eye[2]) < 1.9 else (0, 1, 0)
    Rm, t = look_at(eye, [0, 0, 0], up)
    return Camera(f"cam{k}", 240, 180, intrinsics(240, 180, 210), Rm, t)


def _psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((a - b) ** 2))


@pytest.fixture(scope="module")
def baked():
    mesh = uv_atlas(_sphere_mesh(), resolution=512)
    dirs = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    cams = [_camera(k, d) for k, d in enumerate(dirs)]
    shots = [render_textured_sphere(c, R) for c in cams]
    tex, filled, coverage = bake_texture(mesh, cams, [s[0] for s in shots], size=512,
                                         masks=[s[1] for s in shots])
    return mesh, tex, filled, coverage, cams, shots


def test_atlas_has_texture_coordinates(baked):
    mesh = baked[0]
    s, t = mesh.attributes["s"], mesh.attributes["t"]
    assert s.shape == t.shape == (len(mesh.vertices),)
    assert 0 <= s.min() and s.max() <= 1 and 0 <= t.min() and t.max() <= 1
    # seams split vertices but keep them on the sphere
    assert np.allclose(np.linalg.norm(mesh.vertices, axis=1), R, atol=0.01)


def test_baked_texture_rerendered_matches_the_captures(baked):
    mesh, tex, filled, coverage, cams, shots = baked
    assert coverage > 0.99
    for cam, (img, mask, _) in zip(cams[:2], shots[:2]):
        out, covered = render_textured(mesh, tex, cam)
        sel = covered & mask
        assert sel.sum() > 0.9 * mask.sum()
        assert _psnr(out[sel], img[sel]) > 25.0
    # a camera that took no part in the baking
    cam = _camera(9, (1, 1, 1))
    img, mask, _ = render_textured_sphere(cam, R)
    out, covered = render_textured(mesh, tex, cam)
    sel = covered & mask
    assert _psnr(out[sel], img[sel]) > 25.0


def test_occluded_texels_are_not_painted():
    # one camera: the far side of the sphere is hidden (z-buffer) and stays unfilled
    mesh = uv_atlas(_sphere_mesh(24), resolution=256)
    cam = _camera(0, (1, 0, 0))
    img = np.ones((cam.height, cam.width, 3), np.float32)
    tex, filled, coverage = bake_texture(mesh, [cam], [img], size=256, padding=0)
    assert 0.3 < coverage < 0.6


def test_bake_needs_uvs_and_matching_images():
    mesh = _sphere_mesh(16)
    cam = _camera(0, (1, 0, 0))
    with pytest.raises(InputError, match="uv_atlas"):
        bake_texture(mesh, [cam], [np.zeros((cam.height, cam.width, 3))], size=64)
    um = uv_atlas(mesh, resolution=64)
    with pytest.raises(InputError, match="shape"):
        bake_texture(um, [cam], [np.zeros((10, 10, 3))], size=64)
    with pytest.raises(InputError, match="one image per camera"):
        bake_texture(um, [cam], [], size=64)
