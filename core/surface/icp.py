"""Iterative closest point alignment (Besl and McKay 1992; Chen and Medioni 1992) and a global
relaxation over all overlapping pairs (in the spirit of Pulli 1999).

Pairwise ICP: each iteration pairs every source point with its nearest target point (scipy's
cKDTree), rejects pairs (trimming to the best ``trim`` share, an adaptive distance gate of three
robust standard deviations) and weights the rest with Tukey's biweight, then solves

- point-to-point: the weighted Kabsch / Umeyama rotation and translation in closed form;
- point-to-plane: ``min sum w (n_q . (R p + t - q))^2`` linearised in a small rotation,
  a 6x6 normal system, the rotation recovered exactly by Rodrigues' formula.

Point-to-point pairs each source point with the closest point of the target *surface*
(Besl and McKay's closest point on a shape), approximated by the foot of the perpendicular on
the tangent plane of the nearest target sample (``closest="surface"``; ``"sample"`` pairs with
the nearest sample itself). Pairs whose target sample lies on the target's boundary are
rejected (Turk and Levoy 1994): without that, the part of the source outside the overlap drags
it along the surface. Point-to-point converges only linearly along directions in which the
surface slides over itself, so its fixed-point iteration is sped up by Anderson acceleration on
the pose (as in Zhang, Yao and Deng 2021, "Fast and robust iterative closest point"), an
accelerated pose kept only when it lowers the weighted mean squared distance.

Both variants reject pairs on the target's boundary; point-to-plane by default also lowers
the trim share to the overlap the current distances suggest (the fractional RMSD of Chetverikov et al. 2005), so
a partial overlap's far pairs neither pull the pose nor set the robust scale.

Coarse to fine: the first levels use random subsets of the source (1/16, 1/4, ...), the last
all of it. Global relaxation: pairwise alignments give virtual correspondences
``(p in scan i, T_ij p in scan j)``; the absolute poses minimise ``sum |P_i p - P_j q|^2`` over
all pairs at once (Gauss-Newton on SE(3), the first pose fixed), so a loop's closing error is
spread over every pair instead of piling up at the last one.
"""

from collections import deque
from dataclasses import dataclass, field

import numba
import numpy as np

from ..errors import InputError
from ..progress import check_cancelled, report
from ._common import (_covariances, as_normals, as_points, diagonal, estimate_normals, kdtree,
                      query_workers, rigid, rodrigues)

METHODS = ("point_to_plane", "point_to_point")


@dataclass
class Alignment:
    """The result of :func:`icp`.

    Attributes
    ----------
    transform : (4, 4) float64
        Rigid transform taking source points onto the target (``x_t = R x_s + t``).
    rmse : float
        Root mean square point-to-point distance of the inlier pairs after alignment (metres).
    fitness : float
        Share of the source points with an inlier partner (the overlap).
    iterations : int
        Iterations run over all levels.
    inliers : (M,) int64
        Indices of the source points paired at the end.
    partners : (M,) int64
        Their target partners.
    """

    transform: np.ndarray
    rmse: float
    fitness: float
    iterations: int
    inliers: np.ndarray = field(repr=False, default=None)
    partners: np.ndarray = field(repr=False, default=None)


@numba.njit(cache=True, nogil=True)
def _plane_system(p, q, n, w):
    H = np.zeros((6, 6))
    g = np.zeros(6)
    a = np.zeros(6)
    for i in range(p.shape[0]):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        nx, ny, nz = n[i, 0], n[i, 1], n[i, 2]
        a[0] = py * nz - pz * ny
        a[1] = pz * nx - px * nz
        a[2] = px * ny - py * nx
        a[3] = nx
        a[4] = ny
        a[5] = nz
        r = nx * (q[i, 0] - px) + ny * (q[i, 1] - py) + nz * (q[i, 2] - pz)
        wi = w[i]
        for u in range(6):
            g[u] += wi * a[u] * r
            for v in range(u, 6):
                H[u, v] += wi * a[u] * a[v]
    for u in range(6):
        for v in range(u):
            H[u, v] = H[v, u]
    return H, g


def _step_point_to_plane(p, q, n, w):
    H, g = _plane_system(p, q, n, w)
    scale = np.trace(H) / 6.0
    H = H + np.eye(6) * (1e-12 * max(scale, 1e-300))
    try:
        x = np.linalg.solve(H, g)
    except np.linalg.LinAlgError:
        x = np.linalg.lstsq(H, g, rcond=None)[0]
    return rigid(rodrigues(x[:3]), x[3:])


def _step_point_to_point(p, q, w):
    ws = w.sum()
    mp = (w[:, None] * p).sum(0) / ws
    mq = (w[:, None] * q).sum(0) / ws
    C = ((p - mp) * w[:, None]).T @ (q - mq)
    U, _, Vt = np.linalg.svd(C)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ D @ U.T
    return rigid(R, mq - R @ mp)


def _overlap_share(d, lowest=0.2, power=3.0):
    """The share of pairs in the overlap, estimated from the distances ``d`` alone: the
    ``xi`` in [lowest, 1] minimising ``rms(d of the xi * m closest pairs) / xi**power``
    (the fractional RMSD of Chetverikov et al. 2005, trimmed ICP on partial overlaps)."""
    m = len(d)
    s = np.sort(d)
    xi = np.arange(1, m + 1) / m
    rms = np.sqrt(np.cumsum(s * s) / np.arange(1, m + 1))
    first = int(lowest * (m - 1))
    score = rms[first:] / np.maximum(xi[first:], 1e-300) ** power
    return float(xi[first + int(np.argmin(score))])


def _weights(d, trim, robust, auto_trim=False):
    """Inlier mask and weights for distances ``d`` (trimmed, gated, Tukey-weighted).

    ``auto_trim`` lowers ``trim`` to the overlap share the distances suggest
    (:func:`_overlap_share`), so that a partial overlap's far pairs neither pull the pose nor
    set the robust scale."""
    m = len(d)
    keep = np.ones(m, dtype=bool)
    if auto_trim and m > 10:
        trim = min(trim, _overlap_share(d))
    if trim < 1.0 and m > 10:
        cut = np.partition(d, int(trim * (m - 1)))[int(trim * (m - 1))]
        keep &= d <= cut
    sigma = 1.4826 * np.median(d[keep])
    w = np.ones(m)
    if robust == "tukey" and sigma > 0:
        c = 4.685 * sigma
        u = d / c
        w = np.where(u < 1.0, (1 - u * u) ** 2, 0.0)
        keep &= u < 1.0
    elif robust == "huber" and sigma > 0:
        c = 1.345 * sigma
        w = np.where(d <= c, 1.0, c / np.maximum(d, 1e-300))
    return keep, w, sigma


def _rotation_vector(R):
    """Rotation vector (radians) of a 3x3 rotation matrix (the inverse of ``rodrigues``)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_rotvec()


def _pose_vector(T):
    return np.concatenate([_rotation_vector(T[:3, :3]), T[:3, 3]])


def _pose_matrix(x):
    return rigid(rodrigues(x[:3]), x[3:])


def _target_features(tgt, tree, k_normals, need_normals):
    """PCA normals (when ``need_normals``) and boundary flags of the target samples.

    A sample is on the boundary when the centroid of its 16 nearest neighbours lies further
    from it than a quarter of the neighbourhood radius (inside a surface the neighbours
    surround the sample; at an edge of a partial scan they lie to one side).
    """
    k = int(min(len(tgt), max(16, k_normals)))
    dist, idx = tree.query(tgt, k=k, workers=-1)
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    kb = min(k, 16)
    shift = np.linalg.norm(tgt[idx[:, :kb]].mean(axis=1) - tgt, axis=1)
    boundary = shift > 0.25 * np.maximum(dist[:, kb - 1], 1e-300)
    nrm = None
    if need_normals:
        kn = int(max(3, min(k_normals, k)))
        cov = _covariances(tgt, np.ascontiguousarray(idx[:, :kn]))
        nrm = np.ascontiguousarray(np.linalg.eigh(cov)[1][:, :, 0])
    return nrm, boundary


def _pairs(p, tree, tgt, nrm, boundary, gate, trim, robust, closest):
    """Pairs of the moved source points ``p``: source indices, partner points, weights, the
    robust sigma of the inliers' distances to their nearest samples and the weighted mean
    squared distance to the partners."""
    d, j = tree.query(p, workers=query_workers(len(p)), distance_upper_bound=gate)
    ok = np.isfinite(d)
    if boundary is not None:
        ok[ok] &= ~boundary[j[ok]]
    idx = np.flatnonzero(ok)
    if len(idx) < 6:
        raise InputError("icp: fewer than 6 point pairs within max_distance; the clouds "
                         "do not overlap or max_distance is too small")
    q = tgt[j[idx]]
    dd = d[idx]
    if closest == "surface":
        n = nrm[j[idx]]
        q = p[idx] - n * np.einsum("ij,ij->i", p[idx] - q, n)[:, None]
        dd = np.linalg.norm(p[idx] - q, axis=1)
    keep, w, _ = _weights(dd, trim, robust)
    # the query gate must follow the distances to the samples, not to the tangent planes
    sigma = 1.4826 * float(np.median(d[idx][keep])) if keep.any() else 0.0
    if keep.sum() < 6:
        raise InputError("icp: fewer than 6 inlier pairs; the clouds barely overlap")
    w = w[keep]
    energy = float(np.sum(w * dd[keep] ** 2) / max(np.sum(w), 1e-300))
    return idx[keep], q[keep], w, sigma, energy


def _point_to_point_level(p_all, T, tree, tgt, nrm, boundary, gate, max_distance, trim, robust,
                          closest, max_iterations, tolerance, diag, history, cancelled):
    """One coarse-to-fine level of point-to-point ICP: the map ``x -> Kabsch(pairs(x))`` on
    the pose vector (rotation vector, translation), iterated with Anderson acceleration."""
    scale = np.array([1.0, 1.0, 1.0, 2.0 / diag, 2.0 / diag, 2.0 / diag])
    state = {"gate": gate}

    def step(x, trial=False):
        Tx = _pose_matrix(x)
        p = p_all @ Tx[:3, :3].T + Tx[:3, 3]
        try:
            idx, q, w, sigma, energy = _pairs(p, tree, tgt, nrm, boundary, state["gate"], trim,
                                              robust, closest)
        except InputError:
            if trial:  # an extrapolated pose that leaves the overlap is simply not taken
                return None, np.inf, 0.0
            raise
        # Kabsch from the original source points gives the new absolute pose directly
        return _pose_vector(_step_point_to_point(p_all[idx], q, w)), energy, sigma

    def regate(sigma):
        if max_distance is None and sigma > 0:
            state["gate"] = 3.0 * 4.685 * sigma

    x = _pose_vector(T)
    gx, energy, sigma = step(x)
    regate(sigma)
    gs, fs = [], []
    its = 0
    for _ in range(int(max_iterations)):
        check_cancelled(cancelled)
        its += 1
        Tg, Tx = _pose_matrix(gx), _pose_matrix(x)
        moved = np.abs(p_all @ (Tg[:3, :3] - Tx[:3, :3]).T + (Tg[:3, 3] - Tx[:3, 3])).max()
        if moved < tolerance * diag:
            x = gx
            break
        gs.append(gx)
        fs.append((gx - x) * scale)
        gs, fs = gs[-(history + 1):], fs[-(history + 1):]
        if len(fs) > 1:
            dF = np.diff(np.array(fs), axis=0).T
            dG = np.diff(np.array(gs), axis=0).T
            gamma = np.linalg.lstsq(dF, fs[-1], rcond=None)[0]
            xa = gx - dG @ gamma
            ga, ea, sa = step(xa, trial=True)
            if ea < energy:
                x, gx, energy = xa, ga, ea
                regate(sa)
                continue
            gs, fs = [gx], [fs[-1]]  # the extrapolation overshot: restart the history
        x = gx
        gx, energy, sigma = step(x)
        regate(sigma)
    return _pose_matrix(x), state["gate"], its


def icp(source, target, *, init=None, method="point_to_plane", max_distance=None, trim=0.9,
        robust="tukey", levels=3, max_iterations=None, tolerance=1e-9, target_normals=None,
        k_normals=12, closest="surface", reject_boundary=True, history=5, seed=0,
        auto_trim=True, progress=None, cancelled=None):
    """Align ``source`` onto ``target`` by iterative closest points.

    Parameters
    ----------
    source, target : (N, 3), (M, 3) array or PointCloud
        The clouds (world metres). A PointCloud target with normals gives them to
        point-to-plane.
    init : (4, 4) array, optional
        Starting transform of the source (default identity).
    method : {"point_to_plane", "point_to_point"}
    max_distance : float, optional
        Pairs further apart than this (metres) are rejected at every iteration; default an
        adaptive gate of 4.685 robust standard deviations of the current distances.
    trim : float in (0, 1]
        Share of the closest pairs kept before the robust weighting (trimmed ICP).
    robust : {"tukey", "huber", "none"}
        Weight function of the residuals.
    levels : int
        Coarse-to-fine levels; level ``l`` of ``L`` uses ``1 / 4**(L - 1 - l)`` of the source.
    max_iterations : int, optional
        Iterations per level (default 30 for point-to-plane, 100 for point-to-point).
    tolerance : float
        A level ends when an update moves the points by less than ``tolerance`` times the
        target's bounding-box diagonal.
    target_normals : (M, 3) array, optional
        Target normals (point-to-plane, and point-to-point with ``closest="surface"``);
        estimated by PCA of ``k_normals`` neighbours when missing.
    closest : {"surface", "sample"}
        Point-to-point partner: the closest point on the target's tangent plane at the
        nearest sample, or the nearest sample itself.
    reject_boundary : bool
        Drop pairs whose target sample lies on the target's boundary (partial overlaps: the
        part of the source outside the overlap would otherwise pull toward the edge).
    history : int
        Poses remembered by the Anderson acceleration of point-to-point (0 = plain ICP).
    seed : int
        Seed of the subsampling.
    auto_trim : bool
        Point-to-plane: lower ``trim`` each iteration to the overlap share estimated from
        the distances (partial overlaps).

    Returns
    -------
    Alignment
        ``transform`` (4, 4), ``rmse`` (metres), ``fitness``, ``iterations``.
    """
    if method not in METHODS:
        raise InputError(f"icp: method {method!r} is not one of {', '.join(METHODS)}")
    if robust not in ("tukey", "huber", "none"):
        raise InputError(f"icp: robust {robust!r} is not tukey, huber or none")
    if not 0.05 <= float(trim) <= 1.0:
        raise InputError(f"icp: trim = {trim} must lie in [0.05, 1]")
    if closest not in ("surface", "sample"):
        raise InputError(f"icp: closest {closest!r} is not surface or sample")
    if max_iterations is None:
        max_iterations = 30 if method == "point_to_plane" else 100
    if target_normals is None and getattr(target, "normals", None) is not None:
        target_normals = target.normals
    src = as_points(source, "icp source", min_count=6)
    tgt = as_points(target, "icp target", min_count=6)
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError("icp: init must be a finite 4x4 matrix")
    diag = max(diagonal(tgt), 1e-300)
    tree = kdtree(tgt)
    nrm = None if target_normals is None else \
        as_normals(target_normals, len(tgt), "icp target normals")
    boundary = None
    if method == "point_to_plane":
        if nrm is None:
            nrm = estimate_normals(tgt, k=k_normals, orient="none", tree=tree)
        if reject_boundary:
            boundary = _target_features(tgt, tree, k_normals, False)[1]
    elif reject_boundary or (closest == "surface" and nrm is None):
        est, boundary = _target_features(tgt, tree, k_normals,
                                         closest == "surface" and nrm is None)
        nrm = est if nrm is None else nrm
        boundary = boundary if reject_boundary else None
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(src))
    levels = max(1, int(levels))
    its = 0
    gate = np.inf if max_distance is None else float(max_distance)
    for level in range(levels):
        m = max(min(len(src), 2000), len(src) // 4 ** (levels - 1 - level))
        p_all = src[np.sort(order[:m])]
        if method == "point_to_point":
            T, gate, n_its = _point_to_point_level(
                p_all, T, tree, tgt, nrm, boundary, gate, max_distance, trim, robust, closest,
                max_iterations, tolerance, diag, int(history), cancelled)
            its += n_its
            report(progress, (level + 1) / levels, f"icp level {level + 1}/{levels}")
            continue
        for it in range(int(max_iterations)):
            check_cancelled(cancelled)
            p = p_all @ T[:3, :3].T + T[:3, 3]
            d, j = tree.query(p, workers=query_workers(len(p)), distance_upper_bound=gate)
            ok = np.isfinite(d)
            if boundary is not None:
                ok[ok] &= ~boundary[j[ok]]
            if ok.sum() < 6:
                raise InputError("icp: fewer than 6 point pairs within max_distance; the clouds "
                                 "do not overlap or max_distance is too small")
            keep, w, sigma = _weights(d[ok], trim, robust, auto_trim)
            idx = np.flatnonzero(ok)[keep]
            if len(idx) < 6:
                raise InputError("icp: fewer than 6 inlier pairs; the clouds barely overlap")
            if max_distance is None and sigma > 0:
                # pairs beyond the Tukey cut weigh nothing: later queries need not look further
                # than a safe multiple of it (a bounded k-d query is much faster)
                gate = 3.0 * 4.685 * sigma
            wk = w[keep]
            if method == "point_to_plane":
                dT = _step_point_to_plane(p[idx], tgt[j[idx]], nrm[j[idx]], wk)
            else:
                dT = _step_point_to_point(p[idx], tgt[j[idx]], wk)
            T = dT @ T
            its += 1
            moved = np.abs(p @ (dT[:3, :3] - np.eye(3)).T + dT[:3, 3]).max()
            if moved < tolerance * diag:
                break
        report(progress, (level + 1) / levels, f"icp level {level + 1}/{levels}")
    # final pairing at full resolution for the figures
    p = src @ T[:3, :3].T + T[:3, 3]
    d, j = tree.query(p, workers=query_workers(len(p)), distance_upper_bound=gate)
    ok = np.flatnonzero(np.isfinite(d))
    if len(ok) < 6:
        raise InputError("icp: the aligned clouds do not overlap")
    keep, _, _ = _weights(d[ok], trim, robust if robust != "none" else "tukey")
    idx = ok[keep]
    rmse = float(np.sqrt(np.mean(d[idx] ** 2)))
    return Alignment(T, rmse, float(len(idx) / len(src)), its, idx, j[idx])


@dataclass
class GlobalAlignment:
    """The result of :func:`align_pairs_global`.

    Attributes
    ----------
    poses : list of (4, 4) float64
        Per scan, the transform taking its points into the common frame (the first scan's,
        or ``init_poses[0]``'s).
    pairs : list of dict
        Per accepted pair: ``i``, ``j``, ``transform`` (scan i onto scan j), ``rmse``, ``fitness``.
    residual_before, residual_after : float
        RMS of the virtual correspondences' disagreement (metres) with the spanning-tree poses
        and after the relaxation.
    """

    poses: list
    pairs: list
    residual_before: float
    residual_after: float


def _skew(v):
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1),
                     np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def _residual(poses, links):
    tot, cnt = 0.0, 0
    for i, j, p, q in links:
        a = p @ poses[i][:3, :3].T + poses[i][:3, 3]
        b = q @ poses[j][:3, :3].T + poses[j][:3, 3]
        tot += float(np.sum((a - b) ** 2))
        cnt += len(p)
    return np.sqrt(tot / max(cnt, 1))


def align_pairs_global(clouds, pairs=None, init_poses=None, min_fitness=0.2, samples=2000,
                       iterations=20, progress=None, cancelled=None, **icp_params):
    """Align several overlapping scans at once.

    Parameters
    ----------
    clouds : list of (N_i, 3) arrays or PointClouds
        The scans, each in its own frame (metres).
    pairs : list of (i, j), optional
        Pairs to align (default every pair i < j); pairs whose ICP fitness is below
        ``min_fitness`` are dropped as not overlapping.
    init_poses : list of (4, 4), optional
        Rough poses of the scans in the common frame (default identity).
    samples : int
        Virtual correspondences kept per pair.
    iterations : int
        Gauss-Newton iterations of the relaxation.
    icp_params
        Passed to :func:`icp` (``method``, ``trim``, ``levels`` ...).

    Returns
    -------
    GlobalAlignment
    """
    n = len(clouds)
    if n < 2:
        raise InputError("align_pairs_global needs at least two scans")
    pts = [as_points(c, f"scan {k}", min_count=6) for k, c in enumerate(clouds)]
    nrms = [getattr(c, "normals", None) for c in clouds]
    init = [np.eye(4) if init_poses is None else np.asarray(init_poses[k], dtype=np.float64)
            for k in range(n)]
    if pairs is None:
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    rng = np.random.default_rng(0)
    accepted, links = [], []
    for c, (i, j) in enumerate(pairs):
        check_cancelled(cancelled)
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise InputError(f"align_pairs_global: pair ({i}, {j}) does not name two scans")
        guess = np.linalg.inv(init[j]) @ init[i]
        try:
            res = icp(pts[i], pts[j], init=guess, target_normals=nrms[j], **icp_params)
        except InputError:
            continue
        report(progress, 0.8 * (c + 1) / len(pairs), f"pair {i}-{j}")
        if res.fitness < min_fitness:
            continue
        accepted.append({"i": i, "j": j, "transform": res.transform, "rmse": res.rmse,
                         "fitness": res.fitness})
        sel = res.inliers if len(res.inliers) <= samples else \
            rng.choice(res.inliers, samples, replace=False)
        p = pts[i][sel]
        links.append((i, j, p, p @ res.transform[:3, :3].T + res.transform[:3, 3]))
    # spanning tree of the pairs from scan 0
    poses = [None] * n
    poses[0] = init[0]
    adj = {k: [] for k in range(n)}
    for a in accepted:
        adj[a["i"]].append((a["j"], np.linalg.inv(a["transform"])))
        adj[a["j"]].append((a["i"], a["transform"]))
    queue = deque([0])
    while queue:
        u = queue.popleft()
        for v, Tuv in adj[u]:
            # Tuv maps scan v's frame into scan u's (x_u = Tuv x_v), so P_v = P_u Tuv
            if poses[v] is None:
                poses[v] = poses[u] @ Tuv
                queue.append(v)
    missing = [k for k in range(n) if poses[k] is None]
    if missing:
        raise InputError(f"align_pairs_global: scan(s) {missing} overlap no other scan "
                         "connected to scan 0; give init_poses closer to the truth")
    before = _residual(poses, links)
    poses = relax_poses(poses, links, iterations, cancelled)
    after = _residual(poses, links)
    report(progress, 1.0, "global alignment done")
    return GlobalAlignment(poses, accepted, float(before), float(after))


def relax_poses(poses, links, iterations=20, cancelled=None):
    """Absolute poses that best agree with pairwise virtual correspondences.

    Parameters
    ----------
    poses : list of (4, 4) float64
        Starting poses (scan frame -> common frame); the first stays fixed.
    links : list of (i, j, p, q)
        Per pair, (M, 3) points ``p`` of scan i and their partners ``q`` in scan j's frame.
    iterations : int
        Gauss-Newton iterations on SE(3).

    Returns
    -------
    list of (4, 4) float64
        The relaxed poses, minimising ``sum |P_i p - P_j q|^2`` over every link.
    """
    poses = [np.asarray(P, dtype=np.float64).copy() for P in poses]
    n = len(poses)
    free = n - 1
    if free == 0 or not links:
        return poses
    for _ in range(int(iterations)):
        check_cancelled(cancelled)
        H = np.zeros((6 * n, 6 * n))
        g = np.zeros(6 * n)
        for i, j, p, q in links:
            a = p @ poses[i][:3, :3].T + poses[i][:3, 3]
            b = q @ poses[j][:3, :3].T + poses[j][:3, 3]
            r = (a - b).reshape(-1)
            m = len(p)
            J = np.zeros((m, 3, 12))
            J[:, :, 0:3] = -_skew(a)
            J[:, :, 3:6] = np.eye(3)
            J[:, :, 6:9] = _skew(b)
            J[:, :, 9:12] = -np.eye(3)
            J = J.reshape(3 * m, 12)
            blocks = [slice(6 * i, 6 * i + 6), slice(6 * j, 6 * j + 6)]
            JtJ = J.T @ J
            Jtr = J.T @ r
            for u in range(2):
                g[blocks[u]] += Jtr[6 * u:6 * u + 6]
                for v in range(2):
                    H[blocks[u], blocks[v]] += JtJ[6 * u:6 * u + 6, 6 * v:6 * v + 6]
        # scans with no link keep their pose (a tiny damping keeps the system regular)
        Hf = H[6:, 6:] + np.eye(6 * free) * 1e-12 * max(np.trace(H) / max(6 * free, 1), 1e-300)
        dx = -np.linalg.solve(Hf, g[6:])
        step = 0.0
        for k in range(1, n):
            w, t = dx[6 * (k - 1):6 * (k - 1) + 3], dx[6 * (k - 1) + 3:6 * k]
            poses[k] = rigid(rodrigues(w), t) @ poses[k]
            step = max(step, np.abs(dx[6 * (k - 1):6 * k]).max())
        if step < 1e-12:
            break
    return poses
