"""Coarse global registration of two scans without an initial alignment: voxel downsampling,
Fast Point Feature Histograms (Rusu, Blodow and Beetz 2009) and RANSAC over feature matches
(as in Open3D's ``registration_ransac_based_on_feature_matching``), then the robust ICP.

FPFH: for every point and each neighbour within ``radius`` the Darboux-frame angles
``(alpha, phi, theta)`` of the two oriented points go into three 11-bin histograms (the simple
point feature histogram, SPFH); the FPFH of a point is its SPFH plus the inverse-square-
distance weighted mean of its neighbours' SPFH, each 11-bin part scaled to sum 100.

RANSAC: each source point is matched to the target point with the nearest feature; a
hypothesis is the Kabsch transform of three random matches whose pairwise distances agree
within 10 % (the edge-length check rejects most wrong triples before any counting); its score
is the number of matches it brings within ``inlier_distance``. The best few hypotheses are
refined by ICP and judged by :func:`tight_overlap` on the clouds themselves, beside the start
(identity) refined the same way, so a good initial alignment is never lost to a coarse one.

:func:`align_pair` (``scanlab align``, and every pair of ``scanlab merge``) is coarse to fine
in space: point-to-point ICP first on the voxel-downsampled clouds (its energy falls
monotonically, so a far start on thin parts does not take the large wrong first steps a
linearised point-to-plane step can), then the chosen method on all points; feature starts are
optional.
"""

from dataclasses import dataclass

import numba
import numpy as np

from ..errors import InputError
from ..progress import check_cancelled
from ._common import (as_normals, as_points, diagonal, estimate_normals, kdtree, query_workers,
                      transform_points)

#: Bins per angle of the feature histograms (3 x 11 = 33 values per point).
FPFH_BINS = 11


def voxel_downsample(points, normals, voxel):
    """One point per occupied voxel: the mean of its points, with their mean normal.

    Parameters
    ----------
    points, normals : (N, 3) float64
        World metres and unit normals.
    voxel : float
        Voxel edge (metres).

    Returns
    -------
    points, normals : (M, 3) float64
        M <= N; normals renormalised.
    """
    key = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    m = len(count)
    out_p = np.zeros((m, 3))
    out_n = np.zeros((m, 3))
    for a in range(3):
        out_p[:, a] = np.bincount(inv, weights=points[:, a], minlength=m) / count
        out_n[:, a] = np.bincount(inv, weights=normals[:, a], minlength=m)
    length = np.linalg.norm(out_n, axis=1)
    ok = length > 1e-9
    return np.ascontiguousarray(out_p[ok]), np.ascontiguousarray(out_n[ok] / length[ok, None])


@numba.njit(cache=True, nogil=True, parallel=True)
def _spfh(points, normals, idx, dist, radius):
    n, k = idx.shape
    b = FPFH_BINS
    out = np.zeros((n, 3 * b))
    for i in numba.prange(n):
        cnt = 0
        for c in range(1, k):
            j = idx[i, c]
            if dist[i, c] > radius or j == i or j >= n:
                continue
            dx = points[j, 0] - points[i, 0]
            dy = points[j, 1] - points[i, 1]
            dz = points[j, 2] - points[i, 2]
            f4 = np.sqrt(dx * dx + dy * dy + dz * dz)
            if f4 < 1e-15:
                continue
            n1x, n1y, n1z = normals[i, 0], normals[i, 1], normals[i, 2]
            n2x, n2y, n2z = normals[j, 0], normals[j, 1], normals[j, 2]
            a1 = (n1x * dx + n1y * dy + n1z * dz) / f4
            a2 = (n2x * dx + n2y * dy + n2z * dz) / f4
            if np.arccos(min(1.0, abs(a1))) > np.arccos(min(1.0, abs(a2))):
                # the point whose normal is closer to the connecting line is the source
                n1x, n1y, n1z, n2x, n2y, n2z = n2x, n2y, n2z, n1x, n1y, n1z
                dx, dy, dz = -dx, -dy, -dz
                f3 = -a2
            else:
                f3 = a1
            vx = dy * n1z - dz * n1y
            vy = dz * n1x - dx * n1z
            vz = dx * n1y - dy * n1x
            vn = np.sqrt(vx * vx + vy * vy + vz * vz)
            if vn < 1e-15:
                continue
            vx /= vn
            vy /= vn
            vz /= vn
            wx = n1y * vz - n1z * vy
            wy = n1z * vx - n1x * vz
            wz = n1x * vy - n1y * vx
            f2 = vx * n2x + vy * n2y + vz * n2z
            f1 = np.arctan2(wx * n2x + wy * n2y + wz * n2z, n1x * n2x + n1y * n2y + n1z * n2z)
            h1 = int(b * (f1 + np.pi) / (2.0 * np.pi))
            h2 = int(b * (f2 + 1.0) * 0.5)
            h3 = int(b * (f3 + 1.0) * 0.5)
            out[i, min(max(h1, 0), b - 1)] += 1.0
            out[i, b + min(max(h2, 0), b - 1)] += 1.0
            out[i, 2 * b + min(max(h3, 0), b - 1)] += 1.0
            cnt += 1
        if cnt > 0:
            for u in range(3 * b):
                out[i, u] *= 100.0 / cnt
    return out


@numba.njit(cache=True, nogil=True, parallel=True)
def _fpfh_from_spfh(spfh, idx, dist, radius):
    n, k = idx.shape
    m = spfh.shape[1]
    b = m // 3
    out = np.zeros((n, m))
    for i in numba.prange(n):
        acc = np.zeros(m)
        for c in range(1, k):
            j = idx[i, c]
            d = dist[i, c]
            if d > radius or j == i or j >= n or d < 1e-15:
                continue
            w = 1.0 / (d * d)
            for u in range(m):
                acc[u] += w * spfh[j, u]
        for part in range(3):
            s = 0.0
            for u in range(part * b, part * b + b):
                s += acc[u]
            if s > 0:
                for u in range(part * b, part * b + b):
                    acc[u] *= 100.0 / s
        for u in range(m):
            out[i, u] = spfh[i, u] + acc[u]
    return out


def fpfh(points, normals, radius, max_neighbours=100, tree=None):
    """Fast Point Feature Histograms.

    Parameters
    ----------
    points, normals : (N, 3) float64
        Oriented points (metres, unit normals).
    radius : float
        Feature radius (metres), typically 5 voxels of the downsampled cloud.
    max_neighbours : int
        At most this many neighbours per point (the nearest).

    Returns
    -------
    (N, 33) float64
        Per point three 11-bin histograms (alpha, phi, theta).
    """
    p = as_points(points, "fpfh points", min_count=4)
    nrm = as_normals(normals, len(p), "fpfh normals")
    tree = kdtree(p) if tree is None else tree
    k = int(min(len(p), max_neighbours + 1))
    dist, idx = tree.query(p, k=k, distance_upper_bound=radius, workers=-1)
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    dist = np.ascontiguousarray(np.where(np.isfinite(dist), dist, np.inf))
    spfh = _spfh(p, nrm, idx, dist, float(radius))
    return _fpfh_from_spfh(spfh, idx, dist, float(radius))


@numba.njit(cache=True, nogil=True)
def _kabsch3(P, Q):
    mp = np.zeros(3)
    mq = np.zeros(3)
    m = P.shape[0]
    for i in range(m):
        for a in range(3):
            mp[a] += P[i, a] / m
            mq[a] += Q[i, a] / m
    C = np.zeros((3, 3))
    for i in range(m):
        for a in range(3):
            for c in range(3):
                C[a, c] += (P[i, a] - mp[a]) * (Q[i, c] - mq[c])
    U, _, Vt = np.linalg.svd(C)
    R = Vt.T @ U.T
    if np.linalg.det(R) < 0:
        for a in range(3):
            Vt[2, a] = -Vt[2, a]
        R = Vt.T @ U.T
    t = mq - R @ mp
    return R, t


@numba.njit(cache=True, nogil=True)
def _ransac(src, tgt, iterations, inlier_distance, edge_ratio, seed, keep):
    """Scores of RANSAC hypotheses over matched points ``src[i] <-> tgt[i]``; returns the
    ``keep`` best (score, R (3x3) flattened, t) as an array of rows."""
    np.random.seed(seed)
    m = src.shape[0]
    best = np.full((keep, 13), -1.0)
    P = np.zeros((3, 3))
    Q = np.zeros((3, 3))
    th2 = inlier_distance * inlier_distance
    for _ in range(iterations):
        a = np.random.randint(m)
        b = np.random.randint(m)
        c = np.random.randint(m)
        if a == b or b == c or a == c:
            continue
        ok = True
        for (u, v) in ((a, b), (b, c), (a, c)):
            ds = np.sqrt(np.sum((src[u] - src[v]) ** 2))
            dt = np.sqrt(np.sum((tgt[u] - tgt[v]) ** 2))
            if ds < edge_ratio * dt or dt < edge_ratio * ds or ds < 3 * inlier_distance:
                ok = False
        if not ok:
            continue
        for r in range(3):
            P[0, r], P[1, r], P[2, r] = src[a, r], src[b, r], src[c, r]
            Q[0, r], Q[1, r], Q[2, r] = tgt[a, r], tgt[b, r], tgt[c, r]
        R, t = _kabsch3(P, Q)
        score = 0.0
        for i in range(m):
            s = 0.0
            for r in range(3):
                e = R[r, 0] * src[i, 0] + R[r, 1] * src[i, 1] + R[r, 2] * src[i, 2] + t[r] \
                    - tgt[i, r]
                s += e * e
            if s < th2:
                score += 1.0
        if score > best[keep - 1, 0]:
            # insert, keeping the rows sorted by score (descending)
            pos = keep - 1
            while pos > 0 and best[pos - 1, 0] < score:
                best[pos] = best[pos - 1]
                pos -= 1
            best[pos, 0] = score
            for r in range(3):
                for s_ in range(3):
                    best[pos, 1 + 3 * r + s_] = R[r, s_]
                best[pos, 10 + r] = t[r]
    return best


@dataclass
class CoarseAlignment:
    """The result of :func:`coarse_align`.

    Attributes
    ----------
    transform : (4, 4) float64
        Source onto target, refined by ICP.
    overlap : float
        :func:`tight_overlap` of the aligned source on the target (share of source points).
    rmse : float
        NaN (the fine ICP of :func:`align_pair` gives the RMSE).
    source : str
        Which start won: ``"initial"``, ``"features"`` or ``"search"``.
    matches : int
        Feature matches RANSAC scored; ``inliers`` of the best hypothesis.
    """

    transform: np.ndarray
    overlap: float
    rmse: float
    source: str
    matches: int
    inliers: int


def surface_noise(points, normals, tree, k=8):
    """Robust noise and spacing of a scan (metres): the median distance of a point from the
    centroid of its ``k`` neighbours along its normal, and the median nearest-neighbour
    distance."""
    d, j = tree.query(points, k=k + 1, workers=query_workers(len(points)))
    c = points[j[:, 1:]].mean(axis=1)
    noise = float(np.median(np.abs(np.einsum("ij,ij->i", points - c, normals))))
    return noise, float(np.median(d[:, 1]))


def prepare(points, normals=None, voxel=None, what="scan", features=True):
    """A scan ready for :func:`align_pair`: the cloud itself with its k-d tree, noise and
    spacing, and its voxel-downsampled copy (with FPFH for :func:`coarse_align`).

    Parameters
    ----------
    points : (N, 3) array
    normals : (N, 3) array, optional
        Estimated by PCA (sign toward the centroid's outside) when missing.
    voxel : float
        Downsampling voxel (metres).
    features : bool
        Compute the FPFH (needed by :func:`coarse_align` only).

    Returns
    -------
    dict
        Downsampled ``points``, ``normals``, ``features`` (or None), ``tree``, ``voxel``;
        full-resolution ``full_points``, ``full_normals``, ``full_tree``, ``noise``,
        ``spacing`` (metres).
    """
    p = as_points(points, what, min_count=10)
    n = estimate_normals(p, orient="outward") if normals is None else \
        as_normals(normals, len(p), f"{what} normals")
    if voxel is None:
        voxel = diagonal(p) / 60.0
    dp, dn = voxel_downsample(p, n, voxel)
    if len(dp) < 10:
        raise InputError(f"{what}: only {len(dp)} point(s) after downsampling to "
                         f"{voxel:.3g} m voxels; the voxel is too large for the scan")
    tree = kdtree(dp)
    feats = fpfh(dp, dn, 5.0 * voxel, tree=tree) if features else None
    full_tree = kdtree(p)
    noise, spacing = surface_noise(p, n, full_tree)
    return {"points": dp, "normals": dn, "features": feats, "tree": tree, "voxel": float(voxel),
            "full_points": p, "full_normals": n, "full_tree": full_tree, "noise": noise,
            "spacing": spacing}


def tight_overlap(src, tgt, T, max_angle_deg=30.0):
    """Share of ``src``'s points (full resolution) that lie on ``tgt``'s surface after ``T``:
    a target sample within three spacings, normals within ``max_angle_deg``, and the point
    within three times the two scans' noise of that sample's tangent plane.

    Judged against the scans' own noise, this tells a true alignment from a wrong one that
    lays smooth surfaces roughly onto each other (which a voxel-level test cannot).

    Parameters
    ----------
    src, tgt : dict
        From :func:`prepare`.
    T : (4, 4) array
        Source onto target.

    Returns
    -------
    float in [0, 1]
    """
    T = np.asarray(T, dtype=np.float64)
    p = transform_points(T, src["full_points"])
    reach = 3.0 * max(src["spacing"], tgt["spacing"])
    d, j = tgt["full_tree"].query(p, distance_upper_bound=reach,
                                  workers=query_workers(len(p)))
    ok = np.flatnonzero(np.isfinite(d))
    if len(ok) == 0:
        return 0.0
    jj = j[ok]
    nq = tgt["full_normals"][jj]
    plane = np.abs(np.einsum("ij,ij->i", p[ok] - tgt["full_points"][jj], nq))
    tol = 3.0 * (src["noise"] + tgt["noise"]) + 1e-3 * reach
    facing = np.einsum("ij,ij->i", src["full_normals"][ok] @ T[:3, :3].T, nq) > \
        np.cos(np.radians(max_angle_deg))
    return float(np.count_nonzero(facing & (plane < tol)) / len(p))


def coarse_align(src, tgt, init=None, iterations=50000, candidates=4, seed=0,
                 method="point_to_plane", trim=0.9, search=True, cancelled=None):
    """Align prepared scan ``src`` onto ``tgt`` without (or despite) an initial alignment.

    Parameters
    ----------
    src, tgt : dict
        From :func:`prepare` (same voxel, with features).
    init : (4, 4) array, optional
        The user's rough alignment (default identity); refined and kept when it beats the
        feature-based starts.
    iterations : int
        RANSAC hypotheses drawn.
    candidates : int
        Best RANSAC hypotheses refined by ICP.
    search : bool
        Also a local search over rotations with ICP (:func:`_rotation_search`).

    Returns
    -------
    CoarseAlignment
        The start whose ICP-refined pose has the highest :func:`tight_overlap`.
    """
    from scipy.spatial import cKDTree
    init = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    if src["features"] is None or tgt["features"] is None:
        raise InputError("coarse_align: prepare the scans with features=True")
    voxel = src["voxel"]
    ftree = cKDTree(tgt["features"])
    _, nn = ftree.query(src["features"])
    # mutual nearest features where there are enough of them (fewer wrong matches)
    back = cKDTree(src["features"]).query(tgt["features"])[1]
    mutual = back[nn] == np.arange(len(nn))
    sel = np.flatnonzero(mutual) if mutual.sum() >= 30 else np.arange(len(nn))
    ps = np.ascontiguousarray(src["points"][sel])
    pt = np.ascontiguousarray(tgt["points"][nn[sel]])
    check_cancelled(cancelled)
    best = _ransac(ps, pt, int(iterations), 1.5 * voxel, 0.9, int(seed), int(candidates))
    starts = [("initial", _refine_coarse(src, tgt, init, "point_to_point", trim, cancelled), 0)]
    for row in best:
        if row[0] >= 3:
            T = np.eye(4)
            T[:3, :3] = row[1:10].reshape(3, 3)
            T[:3, 3] = row[10:13]
            # a feature start is already within a voxel or two: point-to-plane is quick there
            starts.append(("features", _refine_coarse(src, tgt, T, method, trim, cancelled),
                           int(row[0])))
    if search:
        starts += _rotation_search(src, tgt, init, trim, cancelled)
    chosen = None
    for name, T, score in starts:
        check_cancelled(cancelled)
        ov = tight_overlap(src, tgt, T)
        if chosen is None or ov > chosen.overlap + 1e-9:
            chosen = CoarseAlignment(T, ov, float("nan"), name, len(sel), score)
    return chosen


def search_rotations(angles_deg=(30.0, 60.0)):
    """(3, 3) rotations of a local search about the identity: the identity, and each angle
    about the 6 axis and 8 diagonal directions (29 rotations by default)."""
    from ._common import rodrigues
    axes = [np.array(a, np.float64) for a in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0),
                                              (0, 0, 1), (0, 0, -1))]
    axes += [np.array([x, y, z], np.float64) / np.sqrt(3.0)
             for x in (1, -1) for y in (1, -1) for z in (1, -1)]
    return [np.eye(3)] + [rodrigues(np.radians(a) * ax) for a in angles_deg for ax in axes]


def _rotation_search(src, tgt, init, trim, cancelled, screen_iterations=8, keep=2,
                     sample=400):
    """Starts from the given alignment turned by each of :func:`search_rotations` about the
    source's centre, which is put on the target's: a few point-to-point iterations each on
    ``sample`` downsampled points, the ``keep`` best by :func:`tight_overlap` refined fully.

    Where features are ambiguous (a tube, whose patches all look alike) and the scans are
    further apart than ICP's basin (tens of degrees, a fifth of the diagonal), this finds
    the pose the features miss."""
    from .icp import icp
    pts = src["points"]
    if len(pts) > sample:
        pts = pts[np.random.default_rng(0).choice(len(pts), sample, replace=False)]
    c_src = transform_points(init, src["points"]).mean(axis=0)
    c_tgt = tgt["points"].mean(axis=0)
    screened = []
    for R in search_rotations():
        check_cancelled(cancelled)
        turn = np.eye(4)
        turn[:3, :3] = R
        turn[:3, 3] = c_tgt - R @ c_src
        try:
            T = icp(pts, tgt["points"], init=turn @ init, target_normals=tgt["normals"],
                    method="point_to_point", trim=trim, levels=1,
                    max_iterations=screen_iterations, cancelled=cancelled).transform
        except InputError:
            continue
        screened.append((tight_overlap(src, tgt, T), T))
    screened.sort(key=lambda x: -x[0])
    return [("search", _refine_coarse(src, tgt, T, "point_to_point", trim, cancelled), 0)
            for _, T in screened[:keep]]


def _refine_coarse(src, tgt, T, method, trim, cancelled):
    """ICP of the downsampled clouds from ``T`` (``T`` itself when too few pairs)."""
    from .icp import icp
    try:
        return icp(src["points"], tgt["points"], init=T, target_normals=tgt["normals"],
                   method=method, trim=trim, levels=1, cancelled=cancelled).transform
    except InputError:
        return np.asarray(T, dtype=np.float64)


@dataclass
class PairAlignment:
    """The result of :func:`align_pair`.

    Attributes
    ----------
    transform : (4, 4) float64
        Source onto target (``x_t = R x_s + t``).
    rmse : float
        Inlier RMSE of the final full-resolution ICP (metres).
    fitness : float
        Share of the source points paired at the end.
    overlap : float
        :func:`tight_overlap` at the final pose.
    start : str
        ``"initial"``, ``"features"`` or ``"search"``.
    inliers : (M,) int64
        Source points paired at the end.
    """

    transform: np.ndarray
    rmse: float
    fitness: float
    overlap: float
    start: str
    inliers: np.ndarray


def align_pair(source, target, source_normals=None, target_normals=None, *, init=None,
               coarse=False, voxel=None, voxel_frac=0.02, prepared=None, method="point_to_plane",
               trim=0.9, max_distance=None, ransac_iterations=50000, seed=0, cancelled=None):
    """Align ``source`` onto ``target``: ICP on voxel-downsampled clouds, then on all points.

    Parameters
    ----------
    source, target : (N, 3), (M, 3) array
        The clouds (metres).
    source_normals, target_normals : (N, 3), (M, 3) array, optional
        Unit normals; estimated by PCA (oriented outward) when missing.
    init : (4, 4) array, optional
        Starting transform of the source (default identity).
    coarse : bool
        Also try feature-based starts (FPFH + RANSAC, :func:`coarse_align`): no initial
        alignment needed. The start whose refined pose covers more of the target wins.
    voxel : float, optional
        Coarse-level voxel (metres); default ``voxel_frac`` of the larger diagonal.
    prepared : (dict, dict), optional
        :func:`prepare` results of source and target at ``voxel`` (reused by merge).
    method, trim, max_distance
        Passed to the fine :func:`icp`.

    Returns
    -------
    PairAlignment
    """
    from .icp import icp
    init = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    if init.shape != (4, 4) or not np.all(np.isfinite(init)):
        raise InputError("align: init must be a finite 4x4 matrix")
    if prepared is None:
        src = as_points(source, "align source", min_count=10)
        tgt = as_points(target, "align target", min_count=10)
        if voxel is None:
            voxel = voxel_frac * max(diagonal(src), diagonal(tgt))
        prepared = (prepare(src, source_normals, voxel, "align source", features=coarse),
                    prepare(tgt, target_normals, voxel, "align target", features=coarse))
    ps, pt = prepared
    if coarse:
        ca = coarse_align(ps, pt, init=init, iterations=ransac_iterations, seed=seed,
                          method=method, trim=trim, cancelled=cancelled)
        T, start = ca.transform, ca.source
    else:
        # point-to-point on the downsampled clouds first: its energy falls monotonically, so
        # from a far start it cannot take the large wrong steps a linearised point-to-plane
        # step takes on thin parts; the chosen method then finishes on all points
        T, start = _refine_coarse(ps, pt, init, "point_to_point", trim, cancelled), "initial"
    check_cancelled(cancelled)
    fine = {"method": method, "trim": trim}
    if max_distance is not None:
        fine["max_distance"] = max_distance
    res = icp(ps["full_points"], pt["full_points"], init=T, target_normals=pt["full_normals"],
              cancelled=cancelled, **fine)
    return PairAlignment(res.transform, res.rmse, res.fitness,
                         tight_overlap(ps, pt, res.transform), start, res.inliers)
