"""Shared checks and small geometry helpers of the surface family (no bpy, numpy + numba)."""

import numba
import numpy as np

from ..errors import InputError


def as_points(points, what="points", min_count=1):
    """(N, 3) float64 finite points from an array or a result with ``.points``.

    Raises :class:`InputError` for a wrong shape, NaN / inf, or fewer than ``min_count`` points.
    """
    if hasattr(points, "points"):
        points = points.points
    if points is None:
        raise InputError(f"{what}: no points given")
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be an (N, 3) array of numbers") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3), got {p.shape}")
    if len(p) < min_count:
        raise InputError(f"{what} has {len(p)} point(s); at least {min_count} are needed "
                         "(is the cloud empty or the scan missing?)")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{what} contains NaN or inf coordinates; drop the missing points first")
    return np.ascontiguousarray(p)


def as_normals(normals, n, what="normals"):
    """(N, 3) float64 unit normals; InputError for a wrong shape, NaN or zero vectors."""
    try:
        v = np.asarray(normals, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be an (N, 3) array of numbers") from None
    if v.shape != (n, 3):
        raise InputError(f"{what} must have shape ({n}, 3) like the points, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{what} contain NaN or inf")
    length = np.linalg.norm(v, axis=1)
    if np.any(length < 1e-12):
        raise InputError(f"{what}: {int(np.sum(length < 1e-12))} normal(s) have zero length")
    return np.ascontiguousarray(v / length[:, None])


def diagonal(points):
    """Bounding-box diagonal (metres) of (N, 3) points."""
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def kdtree(points):
    """scipy cKDTree of (N, 3) points; sliding-midpoint splits (``balanced_tree=False``) answer
    queries from far-away points several times faster than median splits."""
    from scipy.spatial import cKDTree
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def query_workers(n):
    """``workers`` for a k-d tree query of ``n`` points: all cores for large queries, one for
    small ones (starting threads costs more than a query of a few thousand points, and ICP
    queries small clouds hundreds of times)."""
    return -1 if n > 20000 else 1


@numba.njit(cache=True, nogil=True, parallel=True)
def _covariances(points, idx):
    n, k = idx.shape
    cov = np.zeros((n, 3, 3))
    for i in numba.prange(n):
        mx = 0.0
        my = 0.0
        mz = 0.0
        for j in range(k):
            q = idx[i, j]
            mx += points[q, 0]
            my += points[q, 1]
            mz += points[q, 2]
        mx /= k
        my /= k
        mz /= k
        for j in range(k):
            q = idx[i, j]
            dx = points[q, 0] - mx
            dy = points[q, 1] - my
            dz = points[q, 2] - mz
            cov[i, 0, 0] += dx * dx
            cov[i, 0, 1] += dx * dy
            cov[i, 0, 2] += dx * dz
            cov[i, 1, 1] += dy * dy
            cov[i, 1, 2] += dy * dz
            cov[i, 2, 2] += dz * dz
        cov[i, 1, 0] = cov[i, 0, 1]
        cov[i, 2, 0] = cov[i, 0, 2]
        cov[i, 2, 1] = cov[i, 1, 2]
    return cov


def estimate_normals(points, k=12, orient="outward", viewpoint=None, tree=None):
    """Unit normals by PCA of the ``k`` nearest neighbours (the smallest principal axis).

    Parameters
    ----------
    points : (N, 3) array
        World points (metres), N >= 3.
    k : int
        Neighbours per point (itself included), at least 3.
    orient : {"outward", "viewpoint", "none"}
        ``"outward"`` flips each normal to point away from the cloud's centroid (right for
        star-shaped closed objects); ``"viewpoint"`` toward ``viewpoint`` (a scanner position);
        ``"none"`` leaves the PCA sign.
    viewpoint : (3,) array, optional
        Sensor position for ``orient="viewpoint"``.
    tree : scipy.spatial.cKDTree, optional
        A tree of ``points`` already built.

    Returns
    -------
    normals : (N, 3) float64
    """
    p = as_points(points, "points", min_count=3)
    k = int(max(3, min(k, len(p))))
    tree = kdtree(p) if tree is None else tree
    _, idx = tree.query(p, k=k, workers=-1)
    cov = _covariances(p, np.ascontiguousarray(idx, dtype=np.int64))
    _, vecs = np.linalg.eigh(cov)
    nrm = np.ascontiguousarray(vecs[:, :, 0])
    if orient == "outward":
        ref = p - p.mean(axis=0)
    elif orient == "viewpoint":
        if viewpoint is None:
            raise InputError("estimate_normals: orient='viewpoint' needs a viewpoint")
        ref = np.asarray(viewpoint, dtype=np.float64).reshape(1, 3) - p
    elif orient == "none":
        return nrm
    else:
        raise InputError(f"estimate_normals: orient {orient!r} is not outward, viewpoint or none")
    flip = np.einsum("ij,ij->i", nrm, ref) < 0
    nrm[flip] *= -1.0
    return nrm


def rotation_angle_deg(R):
    """Angle (degrees) of a 3x3 rotation matrix."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def transform_points(T, points):
    """Apply a 4x4 rigid transform to (N, 3) points."""
    T = np.asarray(T, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def rodrigues(omega):
    """3x3 rotation matrix of the rotation vector ``omega`` (radians)."""
    w = np.asarray(omega, dtype=np.float64)
    th = np.linalg.norm(w)
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def rigid(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def vertex_normals(vertices, faces):
    """(N, 3) unit vertex normals: area-weighted sums of the incident faces' normals
    (faces wound counter-clockwise seen from outside give outward normals)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for c in range(3):
        idx = f[:, c]
        for a in range(3):
            out[:, a] += np.bincount(idx, weights=fn[:, a], minlength=len(v))
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return out / np.where(length > 0, length, 1.0)


def signed_volume(vertices, faces):
    """Signed volume (cubic metres) enclosed by a triangle mesh; positive when faces are wound
    counter-clockwise seen from outside."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def compact(vertices, faces, keep_vertices):
    """Drop vertices where ``keep_vertices`` is False and every face using one of them.

    Returns
    -------
    faces : (M', 3) int64
        Faces renumbered into the kept vertices.
    kept : (N',) int64
        Indices of the kept vertices in the input (to slice per-vertex arrays).
    """
    f = np.asarray(faces, dtype=np.int64)
    keep_f = np.all(keep_vertices[f], axis=1)
    f = f[keep_f]
    used = np.zeros(len(vertices), dtype=bool)
    used[f.ravel()] = True
    kept = np.flatnonzero(used)
    remap = -np.ones(len(vertices), dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    return remap[f], kept


def rgb_image(image, camera, what, dtype=np.float64):
    """``image`` as an (H, W, 3) array of ``dtype`` (a grey (H, W) image repeated on the three
    channels), checked against ``camera``'s size; ``what`` names it in the error
    (e.g. ``"tsdf_fuse: colour image 2"``)."""
    im = np.asarray(image, dtype=dtype)
    if im.ndim == 2:
        im = np.repeat(im[:, :, None], 3, axis=2)
    if im.shape != (camera.height, camera.width, 3):
        raise InputError(f"{what} has shape {im.shape}, camera {camera.name!r} is "
                         f"{camera.height}x{camera.width}")
    return im
