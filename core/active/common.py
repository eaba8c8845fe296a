"""Capture access and result building shared by the active methods."""

import numpy as np

from ..errors import CaptureError
from ..registry import Param
from ..results import PointCloud
from .geometry import grid_normals, off_reference, reference_planes

#: Parameters every per-pixel active method takes.
OUTPUT_PARAMS = (
    Param("use_mask", bool, True, "keep only pixels of the capture's object mask (its ground "
          "truth) when it has one"),
    Param("drop_reference", bool, True, "drop points lying on the rig's known reference planes "
          "(desk, back wall)"),
    Param("reference_tolerance", float, 0.002, "points within this fraction of the object's "
          "bounding-box diagonal of a reference plane count as on it", min=0.0, max=0.5),
    Param("crop_margin", float, 0.05, "drop points outside the object's bounds grown by this "
          "fraction of its diagonal (negative = no cropping)", min=-1.0, max=10.0),
)


def gray_stack(capture, indices):
    """(N, H, W) float32 luminance images of the frames ``indices``."""
    if len(indices) == 0:
        raise CaptureError("no frames selected")
    return np.stack([capture.image(i, gray=True) for i in indices]).astype(np.float32)


def frame_indices(capture, camera, **match):
    """Frames of ``camera`` whose keys equal ``match``, with a clear error when there is none."""
    idx = capture.frames_of(camera, **match)
    if not idx:
        what = ", ".join(f"{k}={v!r}" for k, v in match.items())
        raise CaptureError(f"the capture has no frame of camera {camera!r} with {what}; capture "
                           f"it with the rig this method expects")
    return idx


def object_mask(capture, camera, use_mask):
    """(H, W) bool mask of the ground-truth object pixels, or None."""
    if use_mask and capture.has_ground_truth(camera.name, "mask"):
        return capture.gt(camera.name, "mask")
    return None


def keep_points(capture, points, params):
    """(N,) bool: finite points off the reference planes and inside the grown bounds."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    keep = np.all(np.isfinite(P), axis=1)
    diag = capture.diagonal
    if params.get("drop_reference", True) and diag:
        planes = list(reference_planes(capture).values())
        if planes:
            keep &= off_reference(P, planes, params.get("reference_tolerance", 0.002) * diag)
    margin = params.get("crop_margin", 0.05)
    b = capture.bounds
    if b is not None and margin is not None and margin >= 0 and diag:
        lo, hi = b[0] - margin * diag, b[1] + margin * diag
        with np.errstate(invalid="ignore"):
            keep &= np.all((P >= lo) & (P <= hi), axis=1)
    return keep


def grid_cloud(capture, camera, points, valid, colors, params, extras=None):
    """A PointCloud of an organised (H, W, 3) point grid with normals and colours.

    Parameters
    ----------
    points : (H, W, 3) float
        World points per camera pixel (NaN where none).
    valid : (H, W) bool
    colors : (H, W) or (H, W, 3) float, optional
    """
    P = np.where(valid[:, :, None], points, np.nan)
    keep = keep_points(capture, P.reshape(-1, 3), params).reshape(valid.shape)
    P[~keep] = np.nan
    normals = grid_normals(P, camera.center)
    pts = P[keep]
    nrm = normals[keep].astype(np.float64)
    bad = ~np.all(np.isfinite(nrm), axis=1)
    nrm[bad] = 0.0
    cols = None
    if colors is not None:
        c = np.asarray(colors, np.float32)
        if c.ndim == 2:
            c = np.repeat(c[:, :, None], 3, axis=2)
        scale = float(np.nanpercentile(c[keep], 99)) if keep.any() else 1.0
        cols = np.clip(c[keep] / max(scale, 1e-9), 0.0, 1.0)
    attrs = {"pixel_u": np.nonzero(keep)[1].astype(np.float32),
             "pixel_v": np.nonzero(keep)[0].astype(np.float32)}
    cloud = PointCloud(pts, cols, nrm, attrs)
    cloud.extras = dict(extras or {}, camera=camera, valid=keep)
    return cloud
