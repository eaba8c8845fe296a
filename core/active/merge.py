"""Merging the sweeps of an active scan (turntable positions, several sweeps) into one cloud.

Each sweep is a point cloud in the object's rest frame (its points mapped back through the
inverse of the object's pose during that sweep) with the sensor position it was seen from.
Merging:

1. normals per sweep by PCA of the nearest neighbours (:func:`core.surface.estimate_normals`),
   turned toward that sweep's sensor;
2. optionally (``align = icp``) each sweep refined onto the union of the others by
   point-to-plane ICP (:func:`core.surface.icp`): a turntable whose angles or axis are off;
3. consistency: another sweep covers a point when the point's foot on that sweep's surface
   (the tangent plane of its nearest point there) lies within a few of that sweep's point
   spacings of that nearest point; the point is confirmed when that surface passes within
   the tolerance (or three robust standard deviations of those distances, if larger) of it
   and contradicted otherwise; a point contradicted by more sweeps than
   confirm it is dropped (a bad stripe, a reflection seen in one sweep only). Points that one
   sweep alone sees are kept.
"""

import numpy as np

from ..errors import InputError
from ..surface import estimate_normals, icp
from ..surface._common import kdtree, transform_points


def spacing(points, tree=None):
    """Median distance (metres) of (N, 3) points to their nearest neighbour."""
    if len(points) < 2:
        return 0.0
    tree = kdtree(points) if tree is None else tree
    d, _ = tree.query(points, k=2, workers=-1)
    return float(np.median(d[:, 1]))


def merge_sweeps(clouds, viewpoints, tolerance, align="none", coverage=4.0, k_normals=12,
                 progress=None):
    """One consistent cloud from several sweeps of the same object.

    Parameters
    ----------
    clouds : list of (N_i, 3) float
        Each sweep's points, all in the same (the object's rest) frame, metres.
    viewpoints : list of (3,) float
        The sensor position of each sweep in that frame (orients the normals).
    tolerance : float
        Largest distance (metres) of a point from another sweep's surface that still confirms
        it; raised to three robust standard deviations of those distances over all the
        overlaps when the sweeps are noisier than that.
    align : {"none", "icp"}
        ``icp``: refine the pose of each sweep but the first (whose frame the result is in)
        onto the others before the consistency check.
    coverage : float
        Another sweep covers a point when the point's foot on its tangent plane lies within
        this many of that sweep's median point spacings of its nearest point (searched up to
        that or ``10 * tolerance``, whichever is larger).
    k_normals : int
        Neighbours of the PCA normals.

    Returns
    -------
    dict
        ``points`` (M, 3), ``normals`` (M, 3) unit, ``sweep`` (M,) int index of the sweep,
        ``keep`` list of (N_i,) bool (which input points survived), ``support`` list of (N_i,)
        int (sweeps confirming each input point), ``transforms`` list of (4, 4) refinements
        (identity without ICP or where a sweep overlaps none placed before it),
        ``tolerance`` (the one used, metres), ``dropped`` (number of contradicted points).
    """
    if len(clouds) != len(viewpoints):
        raise InputError(f"merge: {len(clouds)} clouds but {len(viewpoints)} viewpoints")
    if align not in ("none", "icp"):
        raise InputError(f"merge: align must be none or icp, got {align!r}")
    P = [np.asarray(c, np.float64).reshape(-1, 3) for c in clouds]
    P = [p[np.all(np.isfinite(p), axis=1)] for p in P]
    S = len(P)
    if S == 0 or sum(len(p) for p in P) == 0:
        raise InputError("merge: the sweeps hold no points")
    transforms = [np.eye(4) for _ in range(S)]
    normals = [_normals(p, v, k_normals) for p, v in zip(P, viewpoints)]
    if align == "icp" and S > 1:
        # sweep 0 stays (its pose is the rest pose); each other sweep is placed onto those
        # already placed, then once more onto all the others
        order = [i for i in range(1, S) if len(P[i]) >= 6]
        for n, (i, pool) in enumerate([(i, order[:k]) for k, i in enumerate(order)] +
                                      [(i, [j for j in order if j != i]) for i in order]):
            target = np.concatenate([P[0]] + [P[j] for j in pool])
            try:
                res = icp(P[i], target, method="point_to_plane", max_distance=20.0 * tolerance)
            except InputError:
                continue  # no overlap with the sweeps placed so far: keep the rig's pose
            transforms[i] = res.transform @ transforms[i]
            P[i] = transform_points(res.transform, P[i])
            normals[i] = normals[i] @ res.transform[:3, :3].T
            if progress is not None:
                progress((n + 1) / (2 * len(order)), f"aligned sweep {i + 1}/{S}")
    trees = [kdtree(p) if len(p) else None for p in P]
    gaps = [spacing(p, t) if t is not None else 0.0 for p, t in zip(P, trees)]
    pairs = []
    for i in range(S):
        for j in range(S):
            if i == j or trees[j] is None or not len(P[i]):
                continue
            reach = max(coverage * gaps[j], 10.0 * tolerance)
            d, q = trees[j].query(P[i], workers=-1, distance_upper_bound=reach)
            near = np.flatnonzero(np.isfinite(d))
            if not len(near):
                continue
            qi = q[near]
            diff = P[i][near] - P[j][qi]
            off = np.abs(np.einsum("ij,ij->i", diff, normals[j][qi]))
            # sweep j covers the point when the point's foot on j's tangent plane is near j's
            # nearest sample (not beyond the edge of what j saw)
            lateral = np.sqrt(np.maximum(d[near] ** 2 - off ** 2, 0.0))
            covered = lateral <= coverage * gaps[j]
            pairs.append((i, near[covered], off[covered]))
    # the sweeps' own noise sets the scale: a contradiction is an outlier beyond three of
    # their robust standard deviations, never less than ``tolerance``
    offs = np.concatenate([o for _, _, o in pairs]) if pairs else np.zeros(0)
    sigma = 1.4826 * float(np.median(offs)) if len(offs) else 0.0
    limit = max(tolerance, 3.0 * sigma)
    support = [np.zeros(len(p), np.int64) for p in P]
    contra = [np.zeros(len(p), np.int64) for p in P]
    for i, idx, off in pairs:
        np.add.at(support[i], idx[off <= limit], 1)
        np.add.at(contra[i], idx[off > limit], 1)
    keep = [c <= s for s, c in zip(support, contra)]
    pts = np.concatenate([p[k] for p, k in zip(P, keep)])
    nrm = np.concatenate([n[k] for n, k in zip(normals, keep)])
    sweep = np.concatenate([np.full(int(k.sum()), i, np.int64) for i, k in enumerate(keep)])
    return {"points": pts, "normals": nrm, "sweep": sweep, "keep": keep, "support": support,
            "transforms": transforms, "tolerance": limit,
            "dropped": int(sum(len(k) - int(k.sum()) for k in keep))}


def _normals(points, viewpoint, k):
    if len(points) < 3:
        return np.zeros((len(points), 3))
    return estimate_normals(points, k=k, orient="viewpoint", viewpoint=viewpoint)
