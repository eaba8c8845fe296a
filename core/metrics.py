"""Accuracy against ground truth, as in the Middlebury multi-view evaluation.

accuracy: the distance within which a fraction (90 %) of the result points lie from the true
surface; completeness: the fraction of true-surface samples within a threshold of the result.
Distances are also given as fractions of the object's bounding-box diagonal.
"""

import numpy as np

from .errors import InputError


def _tree(points):
    from scipy.spatial import cKDTree  # scipy comes with scikit-image
    return cKDTree(points)


def _finite(points, what):
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        raise InputError(f"{what} has no finite points")
    return p


def surface_distances(points, surface):
    """(N,) distance of each result point to the nearest true-surface sample (metres)."""
    pts = _finite(points, "the result")
    return _tree(_finite(surface, "the true surface")).query(pts, workers=-1)[0]


def accuracy_completeness(points, surface, diagonal, fraction=0.9, threshold=0.01):
    """Middlebury-style accuracy and completeness.

    Parameters
    ----------
    points : (N, 3) array
        Result points (world metres).
    surface : (M, 3) array
        Dense samples of the true surface (world metres).
    diagonal : float
        Bounding-box diagonal of the object (metres), the unit of the relative figures.
    fraction : float
        Share of result points the accuracy distance must cover.
    threshold : float
        Completeness radius as a fraction of ``diagonal``.

    Returns
    -------
    dict
        ``accuracy`` (metres), ``accuracy_rel`` (fraction of the diagonal), ``completeness``
        (fraction of surface samples within ``threshold * diagonal``), ``points`` (N used),
        ``within_1pct`` (fraction of result points within 1 % of the diagonal).
    """
    pts = _finite(points, "the result")
    surf = _finite(surface, "the true surface")
    d_acc = _tree(surf).query(pts, workers=-1)[0]
    radius = threshold * diagonal
    # only "within radius or not" matters for completeness: a bounded search skips the long
    # walks from unseen parts of the surface (inf beyond the bound), 10-20x faster
    d_comp = _tree(pts).query(surf, workers=-1,
                              distance_upper_bound=float(np.nextafter(radius, np.inf)))[0]
    acc = float(np.quantile(d_acc, fraction))
    return {
        "accuracy": acc,
        "accuracy_rel": acc / diagonal,
        "completeness": float(np.mean(d_comp <= radius)),
        "within_1pct": float(np.mean(d_acc <= 0.01 * diagonal)),
        "points": int(len(pts)),
    }
