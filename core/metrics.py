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


def _finite_with_normals(surface, normals):
    surf = np.asarray(surface, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if nrm.shape != surf.shape:
        raise InputError(f"the true surface has {len(surf)} samples but {len(nrm)} normals")
    keep = np.all(np.isfinite(surf), axis=1) & np.all(np.isfinite(nrm), axis=1)
    if not keep.any():
        raise InputError("the true surface has no finite points")
    return surf[keep], nrm[keep]


def surfel_distances(points, surface, normals, k=8):
    """(N,) distance of each point to the true surface modelled as discs around its samples.

    Each sample stands for a disc perpendicular to its normal, of radius three times the
    samples' median spacing (so the discs of random samples leave almost no gaps); a point's
    distance is the smallest to the discs of its ``k`` nearest samples. The
    distance to the nearest sample alone cannot go below about half the spacing (0.28 % of the
    diagonal for 100k samples on a sphere), which would hide the accuracy of the precise
    methods; the discs are exact to second order in the spacing for points near the surface
    (on a unit sphere with 100k samples: 0.001 % of the diagonal for points on it, 0.084 %
    for points 0.087 % off).

    Parameters
    ----------
    points : (N, 3) float
        Result points (metres); must be finite.
    surface, normals : (M, 3) float
        True-surface samples (metres) and their unit normals (sign irrelevant).
    """
    tree = _tree(surface)
    step = max(1, len(surface) // 5000)
    spacing = float(np.median(tree.query(surface[::step], k=2, workers=-1)[0][:, 1])) \
        if len(surface) > 1 else 0.0
    k = min(k, len(surface))
    _, idx = tree.query(points, k=k, workers=-1)
    idx = idx.reshape(len(points), k)
    offset = points[:, None, :] - surface[idx]
    along = np.einsum("nkj,nkj->nk", offset, normals[idx])
    across = np.sqrt(np.maximum(np.einsum("nkj,nkj->nk", offset, offset) - along ** 2, 0.0))
    beyond = np.maximum(across - 3.0 * spacing, 0.0)
    return np.sqrt(along ** 2 + beyond ** 2).min(axis=1)


def surface_distances(points, surface, normals=None):
    """(N,) distance of each result point to the true surface (metres): to the discs of
    :func:`surfel_distances` when the samples' ``normals`` are known, else to the nearest
    sample."""
    pts = _finite(points, "the result")
    if normals is not None:
        surf, nrm = _finite_with_normals(surface, normals)
        return surfel_distances(pts, surf, nrm)
    return _tree(_finite(surface, "the true surface")).query(pts, workers=-1)[0]


def accuracy_completeness(points, surface, diagonal, fraction=0.9, threshold=0.01,
                          surface_normals=None):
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
    surface_normals : (M, 3) array, optional
        Unit normals of the samples: result-to-surface distances then go to the surface
        itself (:func:`surfel_distances`), not only to the nearest sample.

    Returns
    -------
    dict
        ``accuracy`` (metres), ``accuracy_rel`` (fraction of the diagonal), ``completeness``
        (fraction of surface samples within ``threshold * diagonal``), ``points`` (N used),
        ``within_1pct`` (fraction of result points within 1 % of the diagonal).
    """
    pts = _finite(points, "the result")
    if surface_normals is not None:
        surf, nrm = _finite_with_normals(surface, surface_normals)
        d_acc = surfel_distances(pts, surf, nrm)
    else:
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


def worst_view_cosine(points, normals, centers):
    """Smallest cosine, over the cameras, between each surface normal and the direction from
    its point to a camera centre: how obliquely the worst-placed camera sees each point.

    Used to keep an evaluation to the pixels every camera sees well (e.g. > 0.2, under 78 deg);
    occlusion is not considered.

    Parameters
    ----------
    points : (..., 3) float
        Surface points (world, metres), e.g. the ground-truth depth back-projected.
    normals : (..., 3) float
        Their unit normals (world).
    centers : (C, 3) float
        Camera centres (world, metres).

    Returns
    -------
    (...) float
        In [-1, 1]; NaN where a point or normal is NaN; inf for no cameras.
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    worst = np.full(points.shape[:-1], np.inf)
    for c in np.asarray(centers, dtype=np.float64).reshape(-1, 3):
        v = c - points
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
        worst = np.minimum(worst, np.sum(v * normals, axis=-1))
    return worst


#: Bounds past which a result is flagged as not trustworthy (:func:`trust`).
TRUST_REPROJECTION_PX = 1.0
TRUST_ROTATION_DEG = 1.0
TRUST_CENTRE_FRAC = 0.005
TRUST_DEPTH_COVERAGE = 0.5
TRUST_COMPLETENESS_GAP = 0.3
TRUST_ACCURACY_REL = 0.05


def trust(metrics, frames=None):
    """Whether a result can be trusted, from its ``metrics.json`` entries.

    Checks that need no ground truth: structure from motion placed every frame and its poses
    fit the tracks (reprojection RMS under :data:`TRUST_REPROJECTION_PX`); a depth map covers
    most of the object's pixels. With ground truth: the poses agree with the true ones
    (mean rotation error under :data:`TRUST_ROTATION_DEG`, centres within
    :data:`TRUST_CENTRE_FRAC` of the orbit), 90 % of the points lie within
    :data:`TRUST_ACCURACY_REL` of the diagonal, and the completeness is not far below the
    coverage predicted for the rig (``coverage_predicted``; not for the sparse points of
    structure from motion): the method failed on surface it could see.

    Parameters
    ----------
    metrics : dict
        As written to ``metrics.json`` (``cameras``, ``depth``, ``surface``,
        ``coverage_predicted``).
    frames : int, optional
        Frames of the capture (for the frames-placed check).

    Returns
    -------
    dict
        ``trustworthy`` (bool) and ``reasons`` (list of str, one clause each).
    """
    reasons = []
    cams = metrics.get("cameras") or {}
    placed = cams.get("frames_placed")
    if placed is not None and frames and placed < frames:
        reasons.append(f"{frames - placed} of {frames} frames not placed")
    rms = cams.get("reprojection_rms_px")
    if rms is not None and rms > TRUST_REPROJECTION_PX:
        reasons.append(f"reprojection RMS {rms:.2g} px: the poses do not fit the tracks")
    rot = cams.get("rotation_error_deg_mean")
    cen = cams.get("center_error_mean_frac_diameter")
    if (rot is not None and rot > TRUST_ROTATION_DEG) or \
            (cen is not None and cen > TRUST_CENTRE_FRAC):
        reasons.append(f"poses off the ground truth: {rot:.3g} deg mean rotation error, "
                       f"centres {cen * 100:.3g} % of the orbit off")
    depth = metrics.get("depth") or {}
    if depth.get("coverage") is not None and depth["coverage"] < TRUST_DEPTH_COVERAGE:
        reasons.append(f"only {depth['coverage'] * 100:.0f} % of the object's pixels have a "
                       "depth")
    surf = metrics.get("surface") or {}
    if surf.get("accuracy_rel") is not None and not cams and \
            surf["accuracy_rel"] > TRUST_ACCURACY_REL:
        reasons.append(f"90 % of the points only within {surf['accuracy_rel'] * 100:.3g} % of "
                       "the diagonal of the true surface")
    pred = metrics.get("coverage_predicted") or {}
    if surf.get("completeness") is not None and pred.get("share") is not None and \
            not cams and surf["completeness"] < pred["share"] - TRUST_COMPLETENESS_GAP:
        reasons.append(f"completeness {surf['completeness'] * 100:.0f} % against the "
                       f"{pred['share'] * 100:.0f} % the rig lets the method see")
    return {"trustworthy": not reasons, "reasons": reasons}
