"""Rigs of the other families rendered by Cycles and reconstructed: the ring rig with the
visual hull, the light dome with photometric stereo. Tiny renders; ground truth from Blender."""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.metrics import surface_distances

from .rig_capture import capture


@pytest.fixture(scope="module")
def ring_capture(tmp_path_factory):
    return capture(tmp_path_factory, "ring", "sphere", views=12, resolution_x=80,
                   resolution_y=60, samples=1)


def test_ring_has_a_mask_for_every_camera(ring_capture):
    assert len(ring_capture.cameras) == 12
    for cam in ring_capture.cameras:
        mask = ring_capture.gt(cam.name, "mask")
        assert 0.02 < mask.mean() < 0.9


def test_visual_hull_contains_the_object_and_is_close_to_it(ring_capture):
    m = registry.get("visual_hull")
    grid = m.run(ring_capture, m.resolve({"resolution": 48}))
    surface = ring_capture.surface_points()
    # every true-surface sample lies in or next to an occupied voxel (the hull contains the object)
    idx = np.rint((surface - grid.origin) / grid.voxel_size).astype(int)
    inside = np.all((idx >= 0) & (idx < grid.occupancy.shape), axis=1)
    assert inside.all()
    occ = np.pad(grid.occupancy, 1)
    near = np.zeros(len(idx), bool)
    for d in np.ndindex(3, 3, 3):
        near |= occ[tuple((idx + np.array(d)).T)]
    assert near.mean() >= 0.99
    # and the hull of a sphere from 12 views is tight: 90 % of its surface voxels within 2.5 %
    # of the diagonal (measured 1.7 % at 48^3, where a voxel is 2.4 % of the diagonal)
    d = surface_distances(grid.surface_points().points, surface)
    assert np.quantile(d, 0.9) < 0.025 * ring_capture.diagonal


@pytest.fixture(scope="module")
def dome_capture(tmp_path_factory):
    return capture(tmp_path_factory, "light_dome", "sphere", resolution_x=96, resolution_y=96,
                   samples=1)


def test_photometric_stereo_on_a_cycles_sphere(dome_capture):
    m = registry.get("photometric_stereo")
    res = m.run(dome_capture, m.resolve({}))
    cam = res.camera
    gt = dome_capture.gt(cam.name, "normals")
    mask = dome_capture.gt(cam.name, "mask") & res.mask
    ang = np.degrees(np.arccos(np.clip(np.sum(res.normals[mask] * gt[mask], axis=1), -1, 1)))
    assert mask.sum() > 1000
    assert np.mean(ang) < 0.5, np.mean(ang)  # issue 7: Lambertian sphere, 12 lights, < 0.5 deg
