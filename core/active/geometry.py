"""Geometry shared by the active methods: planes, ray-plane triangulation, projector planes,
per-pixel normals.

A plane is a (4,) array ``(a, b, c, d)`` with unit normal ``(a, b, c)`` and ``a x + b y + c z + d
= 0`` (world metres); arrays of planes are (N, 4).
"""

import numpy as np

from ..camera import Camera
from ..errors import CaptureError, InputError


def as_plane(p, what="plane"):
    """A (4,) float64 plane with unit normal from any (4,) sequence."""
    a = np.asarray(p, dtype=np.float64).reshape(-1)
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be 4 finite numbers (a, b, c, d), got {p!r}")
    n = np.linalg.norm(a[:3])
    if n < 1e-12:
        raise InputError(f"{what} has a zero normal")
    return a / n


def plane_from_point_normal(point, normal):
    """(4,) plane through ``point`` (3,) with normal ``normal`` (3,)."""
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    return np.concatenate([n, [-float(n @ np.asarray(point, np.float64))]])


def fit_plane(points, through=None):
    """Least-squares plane of (N, 3) points (smallest singular vector of the centred points).

    Parameters
    ----------
    points : (N, 3) float
        N >= 3 points (N >= 2 when ``through`` is given).
    through : (3,) float, optional
        A point the plane is constrained to contain (e.g. the lamp).

    Returns
    -------
    plane : (4,) float64
    rms : float
        RMS distance of the points to the plane (metres).
    """
    P = np.asarray(points, np.float64).reshape(-1, 3)
    need = 2 if through is not None else 3
    if len(P) < need:
        raise InputError(f"fitting a plane needs at least {need} points, got {len(P)}")
    c = P.mean(axis=0) if through is None else np.asarray(through, np.float64)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    n = vt[-1]
    plane = np.concatenate([n, [-float(n @ c)]])
    rms = float(np.sqrt(np.mean((P @ n + plane[3]) ** 2)))
    return plane, rms


def plane_basis(plane):
    """(origin (3,), e1 (3,), e2 (3,)): the point of the (4,) unit-normal ``plane`` nearest
    the world origin and two orthonormal directions in the plane."""
    n = plane[:3]
    origin = -plane[3] * n
    a = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    e1 = a / np.linalg.norm(a)
    return origin, e1, np.cross(n, e1)


def ray_plane(origins, directions, planes):
    """Intersect rays with planes.

    Parameters
    ----------
    origins, directions : (N, 3) float
        Rays (directions of any length).
    planes : (4,) or (N, 4) float
        One plane for all rays or one per ray.

    Returns
    -------
    points : (N, 3) float64
        Intersections, NaN where the ray is parallel to the plane or meets it behind the origin.
    """
    o = np.atleast_2d(np.asarray(origins, np.float64))
    d = np.atleast_2d(np.asarray(directions, np.float64))
    pl = np.asarray(planes, np.float64)
    pl = np.broadcast_to(pl, (len(o), 4)) if pl.ndim == 1 else pl
    den = np.einsum("ij,ij->i", d, pl[:, :3])
    num = -(np.einsum("ij,ij->i", o, pl[:, :3]) + pl[:, 3])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = num / den
    bad = ~(np.abs(den) > 1e-12 * np.linalg.norm(d, axis=1)) | ~(s > 0)
    with np.errstate(invalid="ignore"):
        out = o + s[:, None] * d
    out[bad] = np.nan
    return out


def projector_camera(capture):
    """The projector of a capture (``capture.json`` field ``projector``) as a Camera."""
    if not capture.projector:
        raise CaptureError(f"the capture (rig {capture.rig!r}) has no projector; capture it "
                           "with a structured_light or spacetime rig")
    return Camera.from_dict(dict(capture.projector, name=capture.projector.get("name", "projector")),
                            where="projector")


def column_planes(projector, u):
    """World planes of projector columns.

    Parameters
    ----------
    projector : Camera
        The projector as a pinhole camera (pixel (0, 0) at the centre of the top-left pixel).
    u : (N,) float
        Projector column coordinates (pixels, sub-pixel allowed).

    Returns
    -------
    (N, 4) float64 planes through the projector centre containing every ray of column ``u``.
    """
    u = np.asarray(u, np.float64).reshape(-1)
    Kinv = np.linalg.inv(projector.K)
    a = np.stack([u, np.zeros_like(u), np.ones_like(u)], axis=1) @ Kinv.T
    b = np.stack([u, np.ones_like(u), np.ones_like(u)], axis=1) @ Kinv.T
    n = np.cross(a, b) @ projector.R  # projector frame -> world: R^T n
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = -(n @ projector.center)
    return np.concatenate([n, d[:, None]], axis=1)


def row_planes(projector, v):
    """World planes of projector rows (see :func:`column_planes`)."""
    v = np.asarray(v, np.float64).reshape(-1)
    Kinv = np.linalg.inv(projector.K)
    a = np.stack([np.zeros_like(v), v, np.ones_like(v)], axis=1) @ Kinv.T
    b = np.stack([np.ones_like(v), v, np.ones_like(v)], axis=1) @ Kinv.T
    n = np.cross(a, b) @ projector.R
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = -(n @ projector.center)
    return np.concatenate([n, d[:, None]], axis=1)


def grid_normals(points, viewpoint, max_jump=0.05):
    """Unit normals of an organised point grid by central differences.

    Parameters
    ----------
    points : (H, W, 3) float
        World points per pixel, NaN where none.
    viewpoint : (3,) float
        Camera centre; normals are turned to face it.
    max_jump : float
        A neighbour farther than this fraction of the point's distance to ``viewpoint`` is
        treated as across a discontinuity and not used.

    Returns
    -------
    (H, W, 3) float32 unit normals, NaN where a pixel lacks a usable neighbour on each axis.
    """
    P = np.asarray(points, np.float64)
    if P.ndim != 3 or P.shape[2] != 3:
        raise InputError(f"points must be an (H, W, 3) grid, got {P.shape}")
    vp = np.asarray(viewpoint, np.float64)
    dist = np.linalg.norm(P - vp, axis=2)
    pad = np.pad(P, ((1, 1), (1, 1), (0, 0)), constant_values=np.nan)

    def diff(a, b):
        g = a - b
        with np.errstate(invalid="ignore"):
            far = np.linalg.norm(g, axis=2) > 2 * max_jump * dist
        g[far] = np.nan
        return g

    gx = diff(pad[1:-1, 2:], pad[1:-1, :-2])
    gx_f = diff(pad[1:-1, 2:], P)
    gx_b = diff(P, pad[1:-1, :-2])
    gy = diff(pad[2:, 1:-1], pad[:-2, 1:-1])
    gy_f = diff(pad[2:, 1:-1], P)
    gy_b = diff(P, pad[:-2, 1:-1])
    for g, alt1, alt2 in ((gx, gx_f, gx_b), (gy, gy_f, gy_b)):
        miss = ~np.all(np.isfinite(g), axis=2)
        g[miss] = alt1[miss]
        miss = ~np.all(np.isfinite(g), axis=2)
        g[miss] = alt2[miss]
    n = np.cross(gx, gy)
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.linalg.norm(n, axis=2, keepdims=True)
        flip = np.einsum("ijk,ijk->ij", n, vp - P) < 0
    n[flip] *= -1
    return n.astype(np.float32)


def reference_planes(capture):
    """Known reference planes of a capture (``rig_params.reference_planes``: name -> (a, b, c,
    d)), as a dict of (4,) arrays (empty when the rig records none)."""
    ref = capture.rig_params.get("reference_planes") or {}
    if isinstance(ref, str):  # Blender rigs store nested values as JSON text
        import json
        try:
            ref = json.loads(ref)
        except ValueError:
            raise CaptureError("rig_params.reference_planes is not valid JSON") from None
    if not isinstance(ref, dict):
        raise CaptureError("rig_params.reference_planes must be an object name -> [a, b, c, d]")
    return {str(k): as_plane(v, f"rig_params.reference_planes.{k}") for k, v in ref.items()}


def off_reference(points, planes, tolerance):
    """(N,) bool: points farther than ``tolerance`` (metres) from every plane in ``planes``."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    keep = np.ones(len(P), bool)
    for pl in planes:
        with np.errstate(invalid="ignore"):
            keep &= ~(np.abs(P @ pl[:3] + pl[3]) <= tolerance)
    return keep
