"""Triangulation: rectified pairs (Z = f b / (d + doffs)) and general rays (midpoint of the
common perpendicular)."""

import numpy as np

from ..errors import InputError
from .rectify import depth_resolution, disparity_to_depth  # noqa: F401  (re-exported)


def triangulate_rectified(disp, focal, baseline, cx, cy, doffs=0.0, fy=None):
    """3-D points of a rectified left view from its disparity.

    Parameters
    ----------
    disp : (H, W) float
        Disparity (pixels), NaN where none.
    focal : float
        Focal length fx (pixels); ``fy`` defaults to it.
    baseline : float
        Baseline (metres).
    cx, cy : float
        Principal point of the rectified left camera (pixels).
    doffs : float
        cx_right - cx_left (pixels).

    Returns
    -------
    (H, W, 3) float64 points in the rectified left camera frame (x right, y down, z forward),
    NaN where the disparity is missing.
    """
    d = np.asarray(disp, np.float64)
    if d.ndim != 2:
        raise InputError(f"disparity must be (H, W), got {d.shape}")
    fy = focal if fy is None else fy
    z = disparity_to_depth(d, focal, baseline, doffs).astype(np.float64)
    v, u = np.mgrid[0:d.shape[0], 0:d.shape[1]]
    return np.stack([(u - cx) * z / focal, (v - cy) * z / fy, z], axis=-1)


def triangulate_midpoint(o1, d1, o2, d2):
    """Midpoint of the common perpendicular of two (sets of) rays.

    Parameters
    ----------
    o1, d1, o2, d2 : (N, 3) or (3,) float
        Ray origins and directions (any length), world frame.

    Returns
    -------
    points : (N, 3) float64
        Midpoints; NaN for parallel rays or when the closest points are behind an origin.
    gap : (N,) float64
        Length of the common perpendicular (the residual of the triangulation, metres).
    """
    o1, d1, o2, d2 = (np.atleast_2d(np.asarray(a, np.float64)) for a in (o1, d1, o2, d2))
    w = o1 - o2
    a = np.einsum("ij,ij->i", d1, d1)
    b = np.einsum("ij,ij->i", d1, d2)
    c = np.einsum("ij,ij->i", d2, d2)
    dd = np.einsum("ij,ij->i", d1, w)
    e = np.einsum("ij,ij->i", d2, w)
    den = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (b * e - c * dd) / den
        t = (a * e - b * dd) / den
    p1 = o1 + s[:, None] * d1
    p2 = o2 + t[:, None] * d2
    pts = 0.5 * (p1 + p2)
    gap = np.linalg.norm(p1 - p2, axis=1)
    bad = ~(np.abs(den) > 1e-12 * a * c) | (s <= 0) | (t <= 0)
    pts[bad] = np.nan
    gap[bad] = np.nan
    return pts, gap


def triangulate_points(cam1, cam2, uv1, uv2):
    """World points from pixel correspondences in two calibrated cameras (midpoint method).

    Parameters
    ----------
    cam1, cam2 : Camera
    uv1, uv2 : (N, 2) float
        Corresponding pixels.

    Returns
    -------
    points : (N, 3) float64 world points; gap : (N,) float64 ray distance (metres).
    """
    o1, r1 = cam1.pixel_rays(np.asarray(uv1, np.float64).reshape(-1, 2))
    o2, r2 = cam2.pixel_rays(np.asarray(uv2, np.float64).reshape(-1, 2))
    return triangulate_midpoint(o1, r1, o2, r2)
