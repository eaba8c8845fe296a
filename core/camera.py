"""Pinhole (and orthographic) cameras in the OpenCV convention.

x right, y down, z forward; ``x_cam = R @ X + t`` maps world points X (Blender world, metres,
Z up) to the camera frame; pixel (0, 0) is the centre of the top-left pixel.
Perspective: ``u = fx x/z + cx``. Orthographic: ``u = fx x + cx`` (``fx`` in pixels per metre).
"""

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError


def _matrix(value, shape, what):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a {shape} array of numbers") from None
    if a.shape != shape:
        raise InputError(f"{what} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} contains NaN or inf")
    return a


@dataclass
class Camera:
    """A calibrated camera.

    Attributes
    ----------
    name : str
        Unique name within a capture (also the image name in COLMAP exports).
    width, height : int
        Image size in pixels.
    K : (3, 3) float64
        Intrinsics (fx, fy, cx, cy in pixels; skew allowed).
    R : (3, 3) float64
        World-to-camera rotation.
    t : (3,) float64
        World-to-camera translation (metres).
    model : str
        ``"perspective"`` or ``"orthographic"``.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    model: str = "perspective"
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.name = str(self.name)
        try:
            self.width, self.height = int(self.width), int(self.height)
        except (TypeError, ValueError):
            raise InputError(f"camera {self.name!r}: width and height must be integers") from None
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera {self.name!r}: size {self.width}x{self.height} is not positive")
        self.K = _matrix(self.K, (3, 3), f"camera {self.name!r} K")
        self.R = _matrix(self.R, (3, 3), f"camera {self.name!r} R")
        self.t = _matrix(self.t, (3,), f"camera {self.name!r} t")
        if self.model not in ("perspective", "orthographic"):
            raise InputError(f"camera {self.name!r}: model {self.model!r} is not "
                             "'perspective' or 'orthographic'")
        if abs(np.linalg.det(self.R) - 1.0) > 1e-3 or \
                np.abs(self.R @ self.R.T - np.eye(3)).max() > 1e-3:
            raise InputError(f"camera {self.name!r}: R is not a rotation matrix")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise InputError(f"camera {self.name!r}: focal lengths in K must be positive")
        # a singular K (e.g. a last row of zeros) cannot be inverted to cast rays
        if not abs(np.linalg.det(self.K)) > 1e-12 * np.abs(self.K).max() ** 3:
            raise InputError(f"camera {self.name!r}: K is singular (determinant "
                             f"{np.linalg.det(self.K):.3g}); its last row should be [0, 0, 1]")

    # --- geometry -------------------------------------------------------------------------
    @property
    def center(self):
        """(3,) camera centre in world coordinates (for orthographic: a point on the axis)."""
        return -self.R.T @ self.t

    @property
    def forward(self):
        """(3,) unit viewing direction (camera +z) in world coordinates."""
        return self.R[2].copy()

    @property
    def P(self):
        """(3, 4) projection matrix K [R | t] (perspective cameras)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def world_to_camera(self, X):
        """(N, 3) world points -> (N, 3) camera-frame points."""
        X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
        return X @ self.R.T + self.t

    def project(self, X):
        """Project world points.

        Parameters
        ----------
        X : (N, 3) array
            World points (metres).

        Returns
        -------
        uv : (N, 2) float64
            Pixel coordinates (NaN for points at or behind a perspective camera).
        z : (N,) float64
            Depth along the camera z axis (metres).
        """
        Xc = self.world_to_camera(X)
        z = Xc[:, 2]
        if self.model == "orthographic":
            xy = Xc[:, :2]
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                xy = Xc[:, :2] / z[:, None]
            xy[z <= 0] = np.nan
        uv = xy @ self.K[:2, :2].T + self.K[:2, 2]
        return uv, z

    def pixel_rays(self, uv=None):
        """Rays through pixels.

        Parameters
        ----------
        uv : (N, 2) array, optional
            Pixel coordinates; default every pixel in row-major order (N = H W).

        Returns
        -------
        origins : (N, 3) float64
            Ray origins in world coordinates.
        directions : (N, 3) float64
            Directions in world coordinates, scaled so that a step of 1 advances camera z by 1
            (so ``origin + depth * direction`` is the point at that depth).
        """
        if uv is None:
            vv, uu = np.mgrid[0:self.height, 0:self.width]
            uv = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        Kinv = np.linalg.inv(self.K)
        homog = np.hstack([uv, np.ones((len(uv), 1))]) @ Kinv.T
        if self.model == "orthographic":
            local = np.hstack([homog[:, :2], np.zeros((len(uv), 1))])
            origins = (local - self.t) @ self.R
            directions = np.broadcast_to(self.R[2], origins.shape).copy()
        else:
            origins = np.broadcast_to(self.center, (len(uv), 3)).copy()
            directions = homog @ self.R
        return origins, directions

    def backproject(self, depth):
        """Lift a depth map to world points.

        Parameters
        ----------
        depth : (H, W) float
            Camera-z depth in metres; NaN / inf / <= 0 mark missing pixels.

        Returns
        -------
        points : (H, W, 3) float64
            World points, NaN where the depth is missing.
        """
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != (self.height, self.width):
            raise InputError(f"depth map of shape {depth.shape} does not match camera "
                             f"{self.name!r} of {self.height}x{self.width}")
        origins, directions = self.pixel_rays()
        d = depth.ravel().copy()
        d[~np.isfinite(d) | (d <= 0)] = np.nan
        pts = origins + directions * d[:, None]
        return pts.reshape(self.height, self.width, 3)

    # --- serialisation --------------------------------------------------------------------
    def to_dict(self):
        """The ``capture.json`` form of this camera."""
        d = {"name": self.name, "width": self.width, "height": self.height,
             "K": self.K.tolist(), "R": self.R.tolist(), "t": self.t.tolist(),
             "model": self.model}
        if self.extra:
            d["extra"] = self.extra
        return d

    @classmethod
    def from_dict(cls, d, where="camera"):
        """Build from the ``capture.json`` form; errors name ``where`` and the field."""
        if not isinstance(d, dict):
            raise InputError(f"{where} must be an object with name, width, height, K, R, t")
        missing = [k for k in ("name", "width", "height", "K", "R", "t") if k not in d]
        if missing:
            raise InputError(f"{where} is missing field(s) {', '.join(missing)}")
        for key in ("width", "height"):
            if not isinstance(d[key], int) or isinstance(d[key], bool):
                raise InputError(f"{where} field {key!r} must be an integer, got {d[key]!r}")
        if not isinstance(d["name"], str) or not d["name"]:
            raise InputError(f"{where} field 'name' must be a non-empty string")
        extra = d.get("extra", {})
        if not isinstance(extra, dict):
            raise InputError(f"{where} field 'extra' must be an object")
        try:
            return cls(d["name"], d["width"], d["height"], d["K"], d["R"], d["t"],
                       d.get("model", "perspective"), extra)
        except InputError as err:
            raise InputError(f"{where}: {err}") from None


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """World-to-camera (R, t) of a camera at ``eye`` looking at ``target`` (OpenCV axes, y down).

    Parameters
    ----------
    eye, target : (3,) array
        Camera centre and the point it looks at (world, metres).
    up : (3,) array
        World direction that appears up in the image.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    n = np.linalg.norm(z)
    if n == 0:
        raise InputError("look_at: eye and target coincide")
    z /= n
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def intrinsics(width, height, focal_px, cx=None, cy=None):
    """(3, 3) K of a camera with square pixels and the principal point at the image centre."""
    cx = (width - 1) / 2.0 if cx is None else cx
    cy = (height - 1) / 2.0 if cy is None else cy
    return np.array([[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]])
