"""Geometry shared by the structure-from-motion steps.

Rotations as angle-axis vectors (Rodrigues), linear triangulation, and the similarity
(Umeyama) that aligns a reconstruction to the true cameras for evaluation. Cameras follow the
OpenCV convention of :mod:`core.camera`: ``x_cam = R X + t``.
"""

import numpy as np
import numba

from ..errors import InputError


@numba.njit(cache=True, nogil=True)
def rodrigues(w):
    """(3,) angle-axis vector (radians) -> (3, 3) rotation matrix ``exp([w]_x)``."""
    th = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 2] = -w[2], w[1], -w[0]
    K[1, 0], K[2, 0], K[2, 1] = w[2], -w[1], w[0]
    R = np.eye(3)
    if th < 1e-12:
        return R + K
    a = np.sin(th) / th
    b = (1.0 - np.cos(th)) / (th * th)
    return R + a * K + b * (K @ K)


def rotation_to_axis_angle(R):
    """(3, 3) rotation -> (3,) angle-axis vector (radians)."""
    R = np.asarray(R, dtype=np.float64)
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-8:
        return v / 2.0
    if np.pi - th < 1e-4:  # near 180 degrees: axis from the symmetric part
        A = (R + np.eye(3)) / 2.0
        axis = A[int(np.argmax(np.diag(A)))]
        axis = axis / np.linalg.norm(axis)
        if axis @ v < 0:
            axis = -axis
        return axis * th
    return v * th / (2.0 * np.sin(th))


def nearest_rotation(M):
    """(3, 3) matrix -> the closest rotation in the Frobenius norm (det = +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def rotation_angle_deg(Ra, Rb):
    """Angle (degrees) of the rotation ``Ra Rb^T``; arrays of shape (..., 3, 3) broadcast."""
    Ra, Rb = np.asarray(Ra, float), np.asarray(Rb, float)
    tr = np.einsum("...ij,...ij->...", Ra, Rb)
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def triangulate(P, uv, mask=None):
    """Linear (DLT) triangulation of many points from many views.

    Parameters
    ----------
    P : (F, 3, 4) array
        Projection matrices (pixels).
    uv : (F, N, 2) array
        Observations in pixels, NaN where a point is not seen.
    mask : (F, N) bool, optional
        Observations to use (default: the finite ones).

    Returns
    -------
    X : (N, 3) float64
        World points; NaN for points seen in fewer than two views.
    """
    P = np.asarray(P, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    if mask is None:
        mask = np.all(np.isfinite(uv), axis=2)
    return _triangulate(P, np.nan_to_num(uv), mask.astype(np.bool_))


@numba.njit(cache=True, nogil=True)
def _triangulate(P, uv, mask):
    F, N = mask.shape
    X = np.full((N, 3), np.nan)
    for j in range(N):
        A = np.zeros((4, 4))
        n = 0
        for f in range(F):
            if not mask[f, j]:
                continue
            n += 1
            r0 = uv[f, j, 0] * P[f, 2] - P[f, 0]
            r1 = uv[f, j, 1] * P[f, 2] - P[f, 1]
            r0 = r0 / (np.sqrt(np.sum(r0 * r0)) + 1e-300)
            r1 = r1 / (np.sqrt(np.sum(r1 * r1)) + 1e-300)
            A += np.outer(r0, r0) + np.outer(r1, r1)
        if n < 2:
            continue
        w, V = np.linalg.eigh(A)
        h = V[:, 0]
        if abs(h[3]) > 1e-12:
            X[j] = h[:3] / h[3]
    return X


def umeyama(src, dst, with_scale=True):
    """Similarity ``dst ~ s R src + t`` by least squares (Umeyama 1991).

    Parameters
    ----------
    src, dst : (N, 3) arrays
        Corresponding points, N >= 3 and not collinear.
    with_scale : bool
        Estimate the scale (otherwise s = 1).

    Returns
    -------
    s : float
    R : (3, 3) float64 rotation
    t : (3,) float64
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise InputError("umeyama: src and dst must be matching (N, 3) arrays with N >= 3")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    var = np.mean(np.sum(a * a, axis=1))
    if var <= 1e-300:
        raise InputError("umeyama: the source points coincide")
    C = b.T @ a / len(src)
    U, D, Vt = np.linalg.svd(C)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0])
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / var) if with_scale else 1.0
    return s, R, mu_d - s * R @ mu_s


def transform_cameras(Rs, ts, s, G, T):
    """Move cameras into the frame where world points become ``s G X + T``.

    Parameters
    ----------
    Rs : (F, 3, 3), ts : (F, 3)
        World-to-camera poses in the old frame.
    s, G, T : float, (3, 3), (3,)
        The similarity applied to the world.

    Returns
    -------
    Rs2 : (F, 3, 3), ts2 : (F, 3)
        Poses in the new frame (same images: ``x_cam`` scaled by ``s``).
    """
    Rs2 = Rs @ G.T
    ts2 = s * ts - np.einsum("fij,j->fi", Rs2, T)
    return Rs2, ts2


def similarity_to_truth(Rs, ts, Rs_true, ts_true, orthographic=False, scale=1.0):
    """The similarity that best maps an estimated set of cameras onto the true ones.

    Perspective cameras: Umeyama on the camera centres. Orthographic cameras have no centre
    and their images do not fix the scale of the world: the rotation is the mean rotation offset,
    the scale is ``scale`` (the ratio of estimated to true pixels per metre) and T fits the
    x, y parts of the translations.

    Returns
    -------
    dict
        ``scale`` s, ``rotation`` G (3, 3), ``translation`` T (3,) such that a reconstructed
        point X maps to ``s G X + T`` in the world, and ``matrix`` (4, 4) of that transform.
    """
    Rs, ts = np.asarray(Rs, float), np.asarray(ts, float)
    Rs_true, ts_true = np.asarray(Rs_true, float), np.asarray(ts_true, float)
    if not orthographic:
        c_est = -np.einsum("fji,fj->fi", Rs, ts)
        c_true = -np.einsum("fji,fj->fi", Rs_true, ts_true)
        s, G, T = umeyama(c_est, c_true)
    else:
        # R_true ~ R_est G^T  =>  G ~ R_true^T R_est, averaged over frames
        G = nearest_rotation(np.einsum("fji,fjk->ik", Rs_true, Rs))
        Rn = Rs @ G.T
        # t_true_xy = s t_est_xy - (Rn T)_xy  : linear in T
        s = float(scale)
        A = -Rn[:, :2, :].reshape(-1, 3)
        T = np.linalg.lstsq(A, (ts_true[:, :2] - s * ts[:, :2]).reshape(-1), rcond=None)[0]
    M = np.eye(4)
    M[:3, :3] = s * G
    M[:3, 3] = T
    return {"scale": float(s), "rotation": G, "translation": np.asarray(T, float), "matrix": M}


def pose_errors(Rs, ts, Rs_true, ts_true, sim, orthographic=False):
    """Camera errors after applying ``sim`` (from :func:`similarity_to_truth`).

    Returns
    -------
    rot_deg : (F,) rotation errors (degrees)
    center_err : (F,) centre distances (metres; for orthographic: x, y translation errors)
    """
    Rs2, ts2 = transform_cameras(np.asarray(Rs, float), np.asarray(ts, float), sim["scale"],
                                 sim["rotation"], sim["translation"])
    rot = rotation_angle_deg(Rs2, np.asarray(Rs_true, float))
    if orthographic:
        err = np.linalg.norm(ts2[:, :2] - np.asarray(ts_true, float)[:, :2], axis=1)
    else:
        c2 = -np.einsum("fji,fj->fi", Rs2, ts2)
        ct = -np.einsum("fji,fj->fi", np.asarray(Rs_true, float), np.asarray(ts_true, float))
        err = np.linalg.norm(c2 - ct, axis=1)
    return rot, err
