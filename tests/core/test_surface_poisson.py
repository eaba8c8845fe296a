"""Screened Poisson reconstruction of 200 k noisy oriented samples of closed objects."""

import numpy as np
import pytest

from scanlab.core.errors import InputError
from scanlab.core.metrics import accuracy_completeness
from scanlab.core.surface import boundary_loops, poisson_reconstruct, signed_volume
from ..scenes.surface import sphere_points, torus_points

NOISE = 5e-4        # point noise, fraction of the diagonal
NORMAL_NOISE = 5.0  # degrees


def test_sphere_200k_noisy():
    r = 0.5
    diag = 2 * r * np.sqrt(3)
    pts, nrm = sphere_points(200_000, r, noise=NOISE * diag, normal_noise_deg=NORMAL_NOISE, seed=1)
    mesh = poisson_reconstruct(pts, nrm, depth=7)
    err = np.abs(np.linalg.norm(mesh.vertices, axis=1) - r)
    assert np.quantile(err, 0.9) <= 0.003 * diag
    surf, _ = sphere_points(200_000, r, seed=2)
    ac = accuracy_completeness(mesh.vertices, surf, diag, threshold=0.01)
    assert ac["completeness"] > 0.95
    assert boundary_loops(mesh.faces) == []          # watertight
    assert signed_volume(mesh.vertices, mesh.faces) == pytest.approx(4 / 3 * np.pi * r ** 3,
                                                                      rel=0.02)
    assert "density" in mesh.attributes


def test_torus_200k_noisy():
    major, minor = 0.4, 0.15
    diag = np.linalg.norm([2 * (major + minor), 2 * (major + minor), 2 * minor])
    pts, nrm = torus_points(200_000, major, minor, noise=NOISE * diag,
                            normal_noise_deg=NORMAL_NOISE, seed=1)
    mesh = poisson_reconstruct(pts, nrm, depth=7)
    v = mesh.vertices
    ring = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2) - major
    err = np.abs(np.sqrt(ring ** 2 + v[:, 2] ** 2) - minor)
    assert np.quantile(err, 0.9) <= 0.003 * diag
    surf, _ = torus_points(200_000, major, minor, seed=2)
    assert accuracy_completeness(v, surf, diag, threshold=0.01)["completeness"] > 0.95
    assert signed_volume(v, mesh.faces) == pytest.approx(2 * np.pi ** 2 * major * minor ** 2,
                                                         rel=0.03)


def test_density_trimming_opens_an_unsampled_cap():
    r = 0.5
    pts, nrm = sphere_points(60_000, r, seed=3)
    keep = pts[:, 2] < 0.35   # no samples over the north cap
    closed = poisson_reconstruct(pts[keep], nrm[keep], depth=6)
    trimmed = poisson_reconstruct(pts[keep], nrm[keep], depth=6, trim=0.5)
    assert boundary_loops(closed.faces) == []
    assert len(boundary_loops(trimmed.faces)) >= 1
    def in_cap(v):  # vertices over the middle of the unsampled cap
        return np.sum((np.hypot(v[:, 0], v[:, 1]) < 0.2) & (v[:, 2] > 0.3))

    assert in_cap(closed.vertices) > 0
    assert in_cap(trimmed.vertices) == 0


def test_bad_inputs():
    pts, nrm = sphere_points(1000, 0.5)
    with pytest.raises(InputError, match="normals"):
        poisson_reconstruct(pts, None)
    bad = pts.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        poisson_reconstruct(bad, nrm)
    with pytest.raises(InputError, match="at least"):
        poisson_reconstruct(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(InputError, match="shape"):
        poisson_reconstruct(pts, nrm[:10])


def test_screening_pulls_the_surface_onto_the_points():
    # a thin torus on a coarse grid: the unscreened indicator (screening 0, the 2006 method)
    # smooths the tube; the screening term holds the iso-surface to the samples
    major, minor = 0.4, 0.1
    pts, nrm = torus_points(40_000, major, minor, seed=1)

    def mean_error(mesh):
        v = mesh.vertices
        ring = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2) - major
        return float(np.mean(np.abs(np.sqrt(ring ** 2 + v[:, 2] ** 2) - minor)))

    plain = mean_error(poisson_reconstruct(pts, nrm, depth=5, screening=0.0))
    screened = mean_error(poisson_reconstruct(pts, nrm, depth=5, screening=4.0))
    # measured: 1.03 mm against 0.59 mm
    assert screened < 0.75 * plain
