"""core/metrics.py against exact distances on a sphere."""

import numpy as np
import pytest

from scanlab.core.errors import InputError
from scanlab.core.metrics import accuracy_completeness, surface_distances

DIAG = 2.0 * np.sqrt(3.0)  # the unit sphere's bounding-box diagonal


def sphere(n, seed):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def truth():
    s = sphere(100_000, 0)
    return s, s.copy()  # a unit sphere's normals are its points


@pytest.mark.parametrize("offset", [0.0, 0.001, 0.003, 0.01])
def test_accuracy_with_normals_is_the_true_distance(truth, offset):
    surf, nrm = truth
    pts = sphere(20_000, 1) * (1.0 + offset)  # every point exactly `offset` from the surface
    with_normals = accuracy_completeness(pts, surf, DIAG, surface_normals=nrm)
    assert with_normals["accuracy"] == pytest.approx(offset, abs=1e-4)
    # without normals the figure cannot go below about half the samples' spacing
    plain = accuracy_completeness(pts, surf, DIAG)
    assert plain["accuracy"] > 0.009 and plain["accuracy"] >= with_normals["accuracy"]
    assert with_normals["completeness"] == plain["completeness"]


def test_surface_distances_and_completeness(truth):
    surf, nrm = truth
    half = sphere(20_000, 2)
    half = half[half[:, 2] > 0] * 1.002
    err = np.abs(surface_distances(half, surf, nrm) - 0.002)
    # the discs stand out of a curved surface by (3 spacings)^2 / 2R, about 1.4e-4 here
    assert np.median(err) < 2e-4 and np.quantile(err, 0.99) < 3e-4 and err.max() < 2.5e-3
    res = accuracy_completeness(half, surf, DIAG, surface_normals=nrm)
    assert res["completeness"] == pytest.approx(0.5, abs=0.02)  # one hemisphere
    assert res["within_1pct"] == 1.0


def test_bad_normals_are_refused(truth):
    surf, nrm = truth
    with pytest.raises(InputError, match="normals"):
        accuracy_completeness(surf[:10], surf, DIAG, surface_normals=nrm[:5])
