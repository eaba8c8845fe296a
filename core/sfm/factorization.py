"""Factorization methods: Tomasi-Kanade (affine, with metric constraints) and Sturm-Triggs.

Tomasi and Kanade (1992): under an affine camera the measurement matrix W (2F x N) of N points
tracked over F frames, centred on each frame's centroid, has rank 3: ``W = M S`` with M (2F x 3)
the camera rows and S (3 x N) the shape. The SVD gives M and S up to an invertible 3x3 A; the
metric upgrade asks the rows (i_f, j_f) of each camera to be orthogonal and of equal length,
which is linear in the symmetric ``G = A A^T`` (6 unknowns); A follows from G by its
eigen-decomposition. Missing data: factorize the largest complete block of frames x points,
then extend by resection (new affine cameras from known points) and intersection (new points
from known cameras), and refine everything by alternating least squares.

Sturm and Triggs (1996): perspective factorization of ``W = [lambda_fj x_fj]`` (3F x N) into a
rank-4 product, iterating the projective depths lambda; with known intrinsics the projective
frame is upgraded to a metric one through the absolute dual quadric.

Frames are one observation set each: ``uv`` (F, N, 2) pixels, NaN where a point is missing.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .geometry import nearest_rotation


@dataclass
class AffineReconstruction:
    """Affine cameras and shape of a track matrix.

    Attributes
    ----------
    M : (F, 2, 3)
        Camera rows (pixels per unit of shape); NaN for frames that could not be placed.
    a : (F, 2)
        Image translation of each camera (pixels): ``uv_fj = M_f S_j + a_f``.
    S : (N, 3)
        Shape; NaN for points that could not be placed.
    block : (frames (k,), points (n,))
        Indices of the complete block the factorization started from.
    rms : float
        RMS residual per image coordinate of the affine model over the observations (pixels).
    """

    M: np.ndarray
    a: np.ndarray
    S: np.ndarray
    block: tuple
    rms: float


def _validate(uv, min_frames=3, min_points=4):
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[2] != 2:
        raise InputError(f"the track matrix must have shape (frames, tracks, 2), got {uv.shape}")
    F, N, _ = uv.shape
    if F < min_frames:
        raise InputError(f"factorization needs at least {min_frames} frames, got {F}")
    vis = np.all(np.isfinite(uv), axis=2)
    if int((vis.sum(0) >= 2).sum()) < min_points:
        raise InputError(f"factorization needs at least {min_points} tracks seen in two or more "
                         f"frames, got {int((vis.sum(0) >= 2).sum())}; track more features")
    if np.any(np.isinf(uv)):
        raise InputError("the track matrix contains inf")
    return uv, vis


def tomasi_kanade(uv):
    """Affine factorization of a complete track matrix (no missing entries).

    Parameters
    ----------
    uv : (F, N, 2) array
        Pixel positions of N points in F frames, all finite; F >= 3, N >= 4.

    Returns
    -------
    M : (F, 2, 3) camera rows (up to an affine 3x3 ambiguity, see :func:`metric_upgrade`)
    a : (F, 2) centroids (pixels)
    S : (N, 3) shape
    singular_values : (min(2F, N),)
    """
    uv = np.asarray(uv, dtype=np.float64)
    F, N, _ = uv.shape
    if F < 2 or N < 4:
        raise InputError(f"tomasi_kanade needs at least 2 frames and 4 points, got {F} and {N}")
    if not np.all(np.isfinite(uv)):
        raise InputError("tomasi_kanade needs a complete track matrix (no NaN); use "
                         "affine_factorization for missing data")
    a = uv.mean(axis=1)
    W = (uv - a[:, None, :]).transpose(0, 2, 1).reshape(2 * F, N)
    U, sv, Vt = np.linalg.svd(W, full_matrices=False)
    if sv[0] <= 0 or sv[2] < 1e-9 * sv[0]:
        raise InputError("the tracks are degenerate (their measurement matrix has rank below "
                         "3: the points are collinear or coplanar with no motion)")
    r = np.sqrt(sv[:3])
    M = (U[:, :3] * r).reshape(F, 2, 3)
    S = (Vt[:3].T * r)
    return M, a, S, sv


def metric_upgrade(M, scale=None):
    """The affine correction A making every camera's rows orthogonal and of equal length.

    Solves ``i^T G i - j^T G j = 0`` and ``i^T G j = 0`` for every frame, plus a normalization
    (mean ``i^T G i`` = ``scale^2``, default 1), linearly for the symmetric ``G = A A^T``; A is
    ``V sqrt(D)`` of G's eigen-decomposition (negative eigenvalues from noise are clipped).

    Parameters
    ----------
    M : (F, 2, 3) camera rows, F >= 3
    scale : float, optional
        Wanted mean row length (e.g. the known pixels-per-metre of an orthographic camera).

    Returns
    -------
    A : (3, 3) so that ``M A`` are scaled-orthographic cameras and ``A^-1 S`` the metric shape.
    """
    M = np.asarray(M, dtype=np.float64)
    M = M[np.all(np.isfinite(M), axis=(1, 2))]
    if len(M) < 3:
        raise InputError(f"the metric upgrade needs at least 3 placed cameras, got {len(M)}")

    def row(p, q):  # coefficients of p^T G q in (g11, g12, g13, g22, g23, g33)
        return np.stack([p[:, 0] * q[:, 0], p[:, 0] * q[:, 1] + p[:, 1] * q[:, 0],
                         p[:, 0] * q[:, 2] + p[:, 2] * q[:, 0], p[:, 1] * q[:, 1],
                         p[:, 1] * q[:, 2] + p[:, 2] * q[:, 1], p[:, 2] * q[:, 2]], axis=1)

    i, j = M[:, 0], M[:, 1]
    norm = np.mean(np.sum(i * i + j * j, axis=1))
    A_eq = np.concatenate([row(i, i) - row(j, j), row(i, j),
                           (row(i, i) + row(j, j)).mean(0, keepdims=True) * len(M)]) / norm
    b = np.zeros(len(A_eq))
    b[-1] = 2.0 * len(M)
    g = np.linalg.lstsq(A_eq, b, rcond=None)[0]
    G = np.array([[g[0], g[1], g[2]], [g[1], g[3], g[4]], [g[2], g[4], g[5]]]) / norm
    w, V = np.linalg.eigh(G)
    if w[-1] <= 0:
        raise InputError("the metric upgrade failed (no positive-definite solution): the motion "
                         "is too small or the tracks are not affine")
    w = np.maximum(w, 1e-6 * w[-1])
    A = V * np.sqrt(w)
    if scale is not None:
        s_now = np.sqrt(np.mean(np.sum((M @ A) ** 2, axis=2)))
        A = A * (float(scale) / s_now)
    return A


def largest_complete_block(vis, min_frames=3, min_points=20):
    """Consecutive frames and the points seen in all of them, maximizing frames^2 x points.

    The square favours long blocks: the third singular value of a short block (little
    rotation) is small and noisy, so its shape is poorly determined in depth.

    Parameters
    ----------
    vis : (F, N) bool visibility

    Returns
    -------
    frames : (k,) int, points : (n,) int
    """
    vis = np.asarray(vis, dtype=bool)
    F, N = vis.shape
    best, best_score = None, -1
    for start in range(F):
        alive = vis[start].copy()
        for end in range(start + 1, F + 1):
            if end > start + 1:
                alive &= vis[end - 1]
            n = int(alive.sum())
            k = end - start
            if n < min_points:
                break
            if k >= min_frames and k * k * n > best_score:
                best_score, best = k * k * n, (np.arange(start, end), np.nonzero(alive)[0])
    if best is None:
        raise InputError(f"no block of {min_frames} consecutive frames shares {min_points} "
                         "tracks; the tracking is too short-lived for factorization")
    return best


def _intersect(M, a, uv, vis, known_cam):
    """Least-squares points from the known affine cameras that see them (vectorized)."""
    m = (vis & known_cam[:, None]).astype(np.float64)          # (F, N)
    Mz = np.where(known_cam[:, None, None], M, 0.0)
    az = np.where(known_cam[:, None], a, 0.0)
    MM = np.einsum("fki,fkj->fij", Mz, Mz).reshape(len(M), 9)
    MtM = (m.T @ MM).reshape(-1, 3, 3)
    r = (np.nan_to_num(uv) - az[:, None, :]) * m[..., None]
    Mtb = np.einsum("fki,fnk->ni", Mz, r, optimize=True)
    ok = (m.sum(0) >= 2) & (np.linalg.det(MtM) > 1e-12 * np.maximum(
        np.einsum("nii->n", MtM) ** 3, 1e-300))
    S = np.full((uv.shape[1], 3), np.nan)
    if ok.any():
        S[ok] = np.linalg.solve(MtM[ok], Mtb[ok][..., None])[..., 0]
    return S, ok


def _resect(S, uv, vis, known_pt, min_points=6):
    """Least-squares affine cameras (M_f, a_f) from the known points each frame sees."""
    F = uv.shape[0]
    M = np.full((F, 2, 3), np.nan)
    a = np.full((F, 2), np.nan)
    ok = np.zeros(F, dtype=bool)
    for f in range(F):  # loop over cameras (few); each solve is vectorized over points
        sel = vis[f] & known_pt
        if sel.sum() < min_points:
            continue
        A = np.hstack([S[sel], np.ones((int(sel.sum()), 1))])
        sol, *_ = np.linalg.lstsq(A, uv[f, sel], rcond=None)
        M[f], a[f] = sol[:3].T, sol[3]
        ok[f] = True
    return M, a, ok


def affine_factorization(uv, refine_iterations=20, min_points=6, outlier_px=2.0):
    """Tomasi-Kanade with missing data: largest complete block, then extension and refinement.

    Parameters
    ----------
    uv : (F, N, 2) array
        Track matrix in pixels, NaN where a track is missing.
    refine_iterations : int
        Rounds of alternating least squares (all cameras, then all points) at the end.
    min_points : int
        Known points a frame needs to be resected.
    outlier_px : float
        Observations off the affine model by more than this (and 3 robust standard
        deviations) are dropped between the refinement rounds (pixels).

    Returns
    -------
    AffineReconstruction
        Affine (not yet metric) cameras and shape.
    """
    uv, vis = _validate(uv)
    F, N, _ = uv.shape
    frames, pts = largest_complete_block(vis)
    Mb, ab, Sb, _ = tomasi_kanade(uv[np.ix_(frames, pts)])
    M = np.full((F, 2, 3), np.nan)
    a = np.full((F, 2), np.nan)
    S = np.full((N, 3), np.nan)
    M[frames], a[frames], S[pts] = Mb, ab, Sb
    known_cam = np.zeros(F, dtype=bool)
    known_cam[frames] = True
    known_pt = np.zeros(N, dtype=bool)
    known_pt[pts] = True
    while True:
        S_new, ok_pt = _intersect(M, a, uv, vis, known_cam)
        grow_pt = ok_pt & ~known_pt
        S[grow_pt] = S_new[grow_pt]
        known_pt |= grow_pt
        M_new, a_new, ok_cam = _resect(S, uv, vis, known_pt, min_points)
        grow_cam = ok_cam & ~known_cam
        M[grow_cam], a[grow_cam] = M_new[grow_cam], a_new[grow_cam]
        known_cam |= grow_cam
        if not grow_pt.any() and not grow_cam.any():
            break
    for rnd in range(3):
        for _ in range(int(refine_iterations)):
            M_new, a_new, ok_cam = _resect(S, uv, vis, known_pt, min_points)
            M[ok_cam], a[ok_cam] = M_new[ok_cam], a_new[ok_cam]
            S_new, ok_pt = _intersect(M, a, uv, vis, ok_cam & known_cam)
            S[ok_pt] = S_new[ok_pt]
        if rnd == 2:
            break
        # outliers (tracks that slid): observations off by more than 3 robust sigmas
        err = np.linalg.norm(np.einsum("fki,ni->fnk", M, S) + a[:, None, :] - uv, axis=2)
        e = err[vis & np.isfinite(err)]
        if not e.size:
            break
        thr = max(outlier_px, 3.0 * 1.4826 * np.median(e))
        bad = vis & ~(err <= thr)
        if not bad.any():
            break
        vis = vis & ~bad
        uv = np.where(vis[..., None], uv, np.nan)
        known_pt &= vis.sum(0) >= 2
        S[~known_pt] = np.nan
    rms = affine_rms(M, a, S, uv)
    return AffineReconstruction(M, a, S, (frames, pts), rms)


def affine_rms(M, a, S, uv):
    """RMS per image coordinate (pixels) of ``uv - (M S + a)`` over the finite entries."""
    pred = np.einsum("fki,ni->fnk", M, S) + a[:, None, :]
    r = pred - uv
    r = r[np.all(np.isfinite(r), axis=2)]
    return float(np.sqrt(np.mean(r * r))) if r.size else float("nan")


def affine_to_metric(rec, scale=None):
    """Metric upgrade of an :class:`AffineReconstruction` into scaled-orthographic cameras.

    Parameters
    ----------
    rec : AffineReconstruction
    scale : float, optional
        Known pixels-per-unit of the cameras (sets the shape's units).

    Returns
    -------
    Rs : (F, 3, 3) rotations (rows i, j, i x j); NaN for unplaced frames
    s : (F,) scales (pixels per unit of shape)
    a : (F, 2) image translations (pixels)
    S : (N, 3) metric shape (up to a rotation and the Necker reflection)
    """
    A = metric_upgrade(rec.M, scale)
    M = rec.M @ A
    S = rec.S @ np.linalg.inv(A).T
    F = len(M)
    Rs = np.full((F, 3, 3), np.nan)
    s = np.full(F, np.nan)
    ok = np.all(np.isfinite(M), axis=(1, 2))
    U, sv, Vt = np.linalg.svd(M[ok])                 # nearest pair of orthonormal rows
    rows = U @ Vt[:, :2, :]
    Rs[ok, :2] = rows
    Rs[ok, 2] = np.cross(rows[:, 0], rows[:, 1])
    s[ok] = sv.mean(axis=1)
    # a common gauge: the first placed camera looks down its own axes
    G = Rs[np.argmax(ok)].copy()
    Rs[ok] = Rs[ok] @ G.T
    S = S @ G.T
    return Rs, s, rec.a.copy(), S


def necker_reverse(Rs, S):
    """The other solution of an orthographic reconstruction (the Necker reversal).

    The shape mirrored in its plane z = 0 (``S H``, H = diag(1, 1, -1)) seen by cameras with
    rows ``(H i, H j)``, that is ``R' = diag(1, 1, -1) R H`` (a proper rotation), gives the same
    images.

    Parameters
    ----------
    Rs : (F, 3, 3), S : (N, 3)

    Returns
    -------
    Rs2 : (F, 3, 3), S2 : (N, 3)
    """
    H = np.diag([1.0, 1.0, -1.0])
    return H @ Rs @ H, S @ H


def sturm_triggs(x, iterations=20):
    """Projective factorization with iterated projective depths (Sturm and Triggs 1996).

    Parameters
    ----------
    x : (F, N, 2) array
        Complete tracks in normalized coordinates (``K^-1`` applied; or pixels, then the result
        is projective in pixel units).
    iterations : int

    Returns
    -------
    P : (F, 3, 4) projective cameras
    X : (N, 4) homogeneous points
    lam : (F, N) projective depths
    """
    x = np.asarray(x, dtype=np.float64)
    F, N, _ = x.shape
    if F < 2 or N < 8 or not np.all(np.isfinite(x)):
        raise InputError("sturm_triggs needs a complete block of at least 2 frames x 8 points")
    # isotropic normalization per frame (Hartley) for conditioning
    c = x.mean(axis=1)
    d = np.sqrt(np.mean(np.sum((x - c[:, None]) ** 2, axis=2), axis=1)) / np.sqrt(2)
    T = np.zeros((F, 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = 1.0 / d
    T[:, :2, 2] = -c / d[:, None]
    T[:, 2, 2] = 1.0
    xh = np.concatenate([x, np.ones((F, N, 1))], axis=2)
    xn = np.einsum("fij,fnj->fni", T, xh)
    lam = np.ones((F, N))
    for _ in range(int(iterations)):
        for _ in range(3):      # balance rows (frames) and columns (points)
            lam /= np.sqrt(np.sum(lam ** 2, axis=1, keepdims=True))
            lam /= np.sqrt(np.sum(lam ** 2, axis=0, keepdims=True))
        W = (lam[..., None] * xn).transpose(0, 2, 1).reshape(3 * F, N)
        U, sv, Vt = np.linalg.svd(W, full_matrices=False)
        Pn = (U[:, :4] * sv[:4]).reshape(F, 3, 4)
        X = Vt[:4].T
        PX = np.einsum("fik,nk->fni", Pn, X)
        # the depth that best explains the rank-4 fit: least squares along each image ray
        lam = np.sum(PX * xn, axis=2) / np.sum(xn * xn, axis=2)
    P = np.linalg.solve(T, Pn)                        # undo the normalization
    return P, X, lam


def projective_to_metric(P, X):
    """Upgrade a projective reconstruction of calibrated views (normalized coordinates).

    The absolute dual quadric Omega (4x4, rank 3) satisfies ``P_f Omega P_f^T ~ I`` for
    calibrated cameras: linear in Omega's 10 entries (off-diagonals zero, diagonal entries
    equal). ``H`` is built from Omega's eigen-decomposition and ``P H``, ``H^-1 X`` are metric.

    Returns
    -------
    Rs : (F, 3, 3), ts : (F, 3), Xe : (N, 3)
        Metric cameras and points (up to a similarity), points in front of the cameras.
    """
    P = np.asarray(P, float)
    X = np.asarray(X, float)
    iu = np.triu_indices(4)

    def coeff(p, q):  # p^T Omega q as a row over the 10 upper-triangular entries
        outer = np.einsum("fi,fj->fij", p, q)
        sym = outer + outer.transpose(0, 2, 1)
        sym[:, np.arange(4), np.arange(4)] /= 2.0
        return sym[:, iu[0], iu[1]]

    p0, p1, p2 = P[:, 0], P[:, 1], P[:, 2]
    A = np.concatenate([coeff(p0, p1), coeff(p0, p2), coeff(p1, p2),
                        coeff(p0, p0) - coeff(p1, p1), coeff(p0, p0) - coeff(p2, p2)])
    _, _, Vt = np.linalg.svd(A)
    o = Vt[-1]
    Om = np.zeros((4, 4))
    Om[iu] = o
    Om = Om + Om.T - np.diag(np.diag(Om))
    w, V = np.linalg.eigh(Om)
    if np.sum(w > 0) < np.sum(w < 0):
        w, V = -w[::-1], V[:, ::-1]
    order = np.argsort(-w)
    w, V = w[order], V[:, order]
    if w[2] <= 0:
        raise InputError("the projective-to-metric upgrade failed: no valid absolute quadric")
    H = np.hstack([V[:, :3] * np.sqrt(w[:3]), V[:, 3:4]])
    Pm = P @ H
    Xm = np.linalg.solve(H, X.T).T
    Xe = Xm[:, :3] / Xm[:, 3:4]
    Rs, ts = [], []
    for Pf in Pm:  # loop over cameras
        s = np.cbrt(np.linalg.det(Pf[:, :3]))
        R = nearest_rotation(Pf[:, :3] / s)
        Rs.append(R)
        ts.append(Pf[:, 3] / s)
    Rs, ts = np.array(Rs), np.array(ts)
    depth = np.einsum("fj,nj->fn", Rs[:, 2], Xe) + ts[:, 2:3]
    if np.mean(depth > 0) < 0.5:
        # the twin behind the cameras: x_cam -> -x_cam projects alike, i.e. X -> -X, t -> -t
        Xe, ts = -Xe, -ts
    return Rs, ts, Xe

