"""Rectification of a calibrated stereo pair (converging / toe-in or general relative pose).

Both cameras are rotated about their centres (a homography of each image) onto a common
orientation whose x axis is the baseline (Fusiello, Trucco, Verri 2000), with one focal length
and one principal-point row, so corresponding points share an image row. Each rectified camera
keeps its own principal-point column, chosen to keep the original view centred; the disparity
offset ``doffs = cx_right - cx_left`` then enters the depth as ``Z = f b / (d + doffs)``
(the Middlebury convention).
"""

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..errors import InputError


@dataclass
class RectifiedPair:
    """A rectified pair and the maps back to the original cameras.

    Attributes
    ----------
    left, right : (H, W[, C]) float32
        Rectified images.
    camera_left, camera_right : Camera
        The rectified cameras (same R, K up to the principal-point column).
    H_left, H_right : (3, 3) float64
        Homographies original pixel -> rectified pixel.
    baseline : float
        Distance between the centres (metres).
    focal : float
        Rectified focal length (pixels).
    doffs : float
        ``cx_right - cx_left`` of the rectified cameras (pixels).
    applied : bool
        False when the cameras were already a rectified pair (the images are unchanged).
    original_left : Camera
        The left camera before rectification.
    """

    left: np.ndarray
    right: np.ndarray
    camera_left: Camera
    camera_right: Camera
    H_left: np.ndarray
    H_right: np.ndarray
    baseline: float
    focal: float
    doffs: float
    applied: bool
    original_left: Camera = None

    def depth_from_disparity(self, disp):
        """(H, W) float32 rectified-left depth Z = f b / (d + doffs) (NaN where d + doffs <= 0)."""
        return disparity_to_depth(disp, self.focal, self.baseline, self.doffs)


def is_rectified(cam_left, cam_right, tol=1e-4):
    """True when the two cameras already form a rectified pair with the right camera to the
    right: equal rotations, equal intrinsics but for the principal-point column (a Middlebury
    pair's ``doffs``, which only shifts the disparity) and a baseline along the camera x axis."""
    if cam_left.model != "perspective" or cam_right.model != "perspective":
        return False
    if (cam_left.width, cam_left.height) != (cam_right.width, cam_right.height):
        return False
    if np.abs(cam_left.R - cam_right.R).max() > tol:
        return False
    dK = np.abs(cam_left.K - cam_right.K)
    dK[0, 2] = 0.0
    if dK.max() > tol * max(1.0, cam_left.K[0, 0]):
        return False
    base = cam_left.R @ (cam_right.center - cam_left.center)
    b = np.linalg.norm(base)
    return bool(b > 0 and base[0] > 0 and abs(base[1]) <= tol * b and abs(base[2]) <= tol * b)


def rectification(cam_left, cam_right):
    """Rectifying rotation and cameras of a calibrated pair.

    Returns
    -------
    camera_left, camera_right : Camera
        Rectified cameras (names ``left_rectified`` / ``right_rectified``).
    H_left, H_right : (3, 3) float64
        Homographies original pixel -> rectified pixel.
    """
    for c in (cam_left, cam_right):
        if c.model != "perspective":
            raise InputError(f"camera {c.name!r} is {c.model}; stereo rectification needs "
                             "perspective cameras")
    c1, c2 = cam_left.center, cam_right.center
    base = c2 - c1
    b = float(np.linalg.norm(base))
    # relative to the centres' magnitude: rounding leaves ~1e-16 m between equal centres
    if b <= 1e-9 * max(1.0, float(np.linalg.norm(c1)), float(np.linalg.norm(c2))):
        raise InputError("the two cameras have the same centre; a stereo pair needs a baseline")
    x = base / b
    z_mean = cam_left.R[2] + cam_right.R[2]
    y = np.cross(z_mean, x)
    if np.linalg.norm(y) < 1e-9:
        raise InputError("the cameras look along the baseline; such a pair cannot be "
                         "rectified to horizontal epipolar lines")
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    Rn = np.stack([x, y, z])
    W, H = cam_left.width, cam_left.height
    f = 0.5 * (cam_left.K[0, 0] + cam_left.K[1, 1] + cam_right.K[0, 0] + cam_right.K[1, 1]) / 2

    def centre(cam):
        # where the original principal axis lands in the rectified camera (principal point 0)
        ray = Rn @ cam.R.T @ np.array([0.0, 0.0, 1.0])
        return f * ray[0] / ray[2], f * ray[1] / ray[2]

    (u1, v1), (u2, v2) = centre(cam_left), centre(cam_right)
    cy = (H - 1) / 2.0 - 0.5 * (v1 + v2)
    K1 = np.array([[f, 0, (W - 1) / 2.0 - u1], [0, f, cy], [0, 0, 1]])
    K2 = np.array([[f, 0, (cam_right.width - 1) / 2.0 - u2], [0, f, cy], [0, 0, 1]])
    camL = Camera("left_rectified", W, H, K1, Rn, -Rn @ c1)
    camR = Camera("right_rectified", cam_right.width, cam_right.height, K2, Rn, -Rn @ c2)
    H1 = K1 @ Rn @ cam_left.R.T @ np.linalg.inv(cam_left.K)
    H2 = K2 @ Rn @ cam_right.R.T @ np.linalg.inv(cam_right.K)
    return camL, camR, H1, H2


def warp(image, Hmat, width, height):
    """Resample ``image`` by the homography ``Hmat`` (source pixel -> destination pixel),
    bilinear, black outside; (height, width[, C]) float32."""
    import cv2
    img = np.ascontiguousarray(np.asarray(image, np.float32))
    out = cv2.warpPerspective(img, Hmat, (int(width), int(height)), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)
    return out.astype(np.float32)


def rectify_pair(cam_left, cam_right, left, right, force=False):
    """Rectify a calibrated pair (no-op when it already is rectified, unless ``force``).

    Parameters
    ----------
    cam_left, cam_right : Camera
        Calibrated cameras, OpenCV convention (x_cam = R X + t), no lens distortion.
    left, right : (H, W[, C]) float
        Their images.

    Returns
    -------
    RectifiedPair
    """
    b = float(np.linalg.norm(cam_right.center - cam_left.center))
    if not force and is_rectified(cam_left, cam_right):
        f = float(cam_left.K[0, 0])
        return RectifiedPair(np.asarray(left, np.float32), np.asarray(right, np.float32),
                             cam_left, cam_right, np.eye(3), np.eye(3), b, f,
                             float(cam_right.K[0, 2] - cam_left.K[0, 2]), False, cam_left)
    camL, camR, H1, H2 = rectification(cam_left, cam_right)
    L = warp(left, H1, camL.width, camL.height)
    R = warp(right, H2, camR.width, camR.height)
    return RectifiedPair(L, R, camL, camR, H1, H2, b, float(camL.K[0, 0]),
                         float(camR.K[0, 2] - camL.K[0, 2]), True, cam_left)


def disparity_to_depth(disp, focal, baseline, doffs=0.0):
    """Depth of a rectified pair, Z = f b / (d + doffs).

    Parameters
    ----------
    disp : (H, W) float
        Disparity (pixels), NaN where none.
    focal : float
        Focal length (pixels).
    baseline : float
        Baseline (metres).
    doffs : float
        Principal-point offset cx_right - cx_left (pixels).

    Returns
    -------
    (H, W) float32 depth in metres, NaN where the disparity is missing or d + doffs <= 0.
    """
    d = np.asarray(disp, np.float64) + doffs
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(d > 0, focal * baseline / d, np.nan)
    return z.astype(np.float32)


def depth_resolution(depth, focal, baseline, disparity_step=1.0):
    """Depth error model of a rectified pair: dZ = Z^2 / (b f) * dd.

    Parameters
    ----------
    depth : float or array
        Depth Z (metres).
    focal : float
        Focal length (pixels).
    baseline : float
        Baseline b (metres).
    disparity_step : float
        Disparity error dd (pixels), e.g. 1 for integer disparities, 0.25 for sub-pixel.

    Returns
    -------
    dZ in metres (same shape as ``depth``).
    """
    if focal <= 0 or baseline <= 0:
        raise InputError(f"focal ({focal}) and baseline ({baseline}) must be positive")
    z = np.asarray(depth, np.float64)
    return z * z / (baseline * focal) * disparity_step


def to_original_left(pair, disp):
    """Map a rectified-left disparity back onto the original left camera.

    Each original pixel looks up (nearest neighbour) the disparity where its ray lands in the
    rectified image; the depth is the camera-z of that 3-D point in the original camera.

    Returns
    -------
    depth : (H, W) float32
        Depth in the original left camera (metres), NaN where none.
    disp_orig : (H, W) float32
        The rectified disparity looked up at each original pixel.
    """
    camL = pair.camera_left
    if not pair.applied:
        d = np.asarray(disp, np.float32)
        return pair.depth_from_disparity(d), d
    Hs, Ws = np.asarray(disp).shape
    h0, w0 = pair.original_left.height, pair.original_left.width
    vv, uu = np.mgrid[0:h0, 0:w0]
    p = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)]).astype(np.float64)
    q = pair.H_left @ p
    with np.errstate(divide="ignore", invalid="ignore"):
        ur, vr = q[0] / q[2], q[1] / q[2]
    ok = (q[2] > 0) & (ur > -0.5) & (ur < Ws - 0.5) & (vr > -0.5) & (vr < Hs - 0.5)
    iu = np.clip(np.round(ur), 0, Ws - 1).astype(np.int64)
    iv = np.clip(np.round(vr), 0, Hs - 1).astype(np.int64)
    d = np.where(ok, np.asarray(disp, np.float32)[iv, iu], np.nan)
    zr = disparity_to_depth(d, pair.focal, pair.baseline, pair.doffs).astype(np.float64)
    # point in the rectified camera, then its z in the original left camera
    ray = np.linalg.inv(camL.K) @ np.stack([ur, vr, np.ones_like(ur)])
    zo = (pair.original_left.R @ camL.R.T @ ray)[2] * zr
    depth = np.where(np.isfinite(zo) & (zo > 0), zo, np.nan).reshape(h0, w0)
    return depth.astype(np.float32), d.reshape(h0, w0).astype(np.float32)
