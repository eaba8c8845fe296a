"""Result types: what a method returns and what ``addon/importers/`` turns into objects.

Each type saves itself: geometry as PLY, disparity / depth as PFM, images as EXR or PNG,
voxel grids as NPZ (no pickle).
"""

import os
from dataclasses import dataclass, field

import numpy as np

from .camera import Camera
from .errors import InputError
from .io.images import write_exr
from .io.pfm import write_pfm
from .io.ply import write_ply


@dataclass
class PointCloud:
    """Points (N, 3) float64 in world metres, optional colors (N, 3) in [0, 1], unit normals
    (N, 3), named per-point scalars, and method-specific ``extras`` (not saved in the PLY)."""

    points: np.ndarray
    colors: np.ndarray = None
    normals: np.ndarray = None
    attributes: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)

    kind = "points"

    def save(self, path):
        write_ply(path, self.points, colors=self.colors, normals=self.normals,
                  attributes=self.attributes)

    def __len__(self):
        return len(self.points)


@dataclass
class Mesh:
    """Triangle mesh: vertices (N, 3) world metres, faces (M, 3) int, optional vertex colors
    and normals, and named per-vertex scalars."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray = None
    normals: np.ndarray = None
    attributes: dict = field(default_factory=dict)

    kind = "mesh"

    def save(self, path):
        write_ply(path, self.vertices, colors=self.colors, normals=self.normals,
                  faces=self.faces, attributes=self.attributes)

    @property
    def points(self):
        return self.vertices


@dataclass
class DepthMap:
    """A depth map of one camera.

    Attributes
    ----------
    depth : (H, W) float32
        Camera-z depth in metres, NaN where there is no estimate.
    camera : Camera
        The camera the depth belongs to (for stereo: the rectified left camera).
    disparity : (H, W) float32, optional
        Disparity in pixels of that camera (x_left - x_right), NaN where none.
    colors : (H, W, 3) float32, optional
        Colour of each pixel (for the imported mesh / points).
    mask : (H, W) bool, optional
        Pixels that belong to the object (the capture's object mask).
    extras : dict
        Method-specific arrays (e.g. ``cost`` (H, W), ``dsi`` (H, W, D)) and scalars.
    """

    depth: np.ndarray
    camera: Camera
    disparity: np.ndarray = None
    colors: np.ndarray = None
    mask: np.ndarray = None
    extras: dict = field(default_factory=dict)

    kind = "depth"

    def __post_init__(self):
        self.depth = np.asarray(self.depth, dtype=np.float32)
        if self.depth.shape != (self.camera.height, self.camera.width):
            raise InputError(f"depth of shape {self.depth.shape} does not match camera "
                             f"{self.camera.name!r} ({self.camera.height}x{self.camera.width})")

    def valid(self):
        """(H, W) bool: pixels with a finite positive depth (and inside the mask, if any)."""
        v = np.isfinite(self.depth) & (self.depth > 0)
        if self.mask is not None:
            v &= self.mask
        return v

    def to_points(self):
        """PointCloud of the valid pixels, in world coordinates."""
        v = self.valid()
        pts = self.camera.backproject(np.where(v, self.depth, np.nan))[v]
        cols = None if self.colors is None else _rgb(self.colors)[v]
        return PointCloud(pts, cols)

    def to_mesh(self, max_jump=0.05):
        """Triangulate the pixel grid without bridging depth discontinuities.

        Parameters
        ----------
        max_jump : float
            A triangle is dropped when the depths of its corners differ by more than this
            fraction of their mean depth (a discontinuity, not a surface).
        """
        v = self.valid()
        h, w = v.shape
        idx = -np.ones((h, w), dtype=np.int64)
        idx[v] = np.arange(int(v.sum()))
        verts = self.camera.backproject(np.where(v, self.depth, np.nan))[v]
        d = np.where(v, self.depth, np.nan)
        a, b, c, e = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
        da, db, dc, de = d[:-1, :-1], d[:-1, 1:], d[1:, :-1], d[1:, 1:]
        faces = []
        for (i0, i1, i2), (d0, d1, d2) in (((a, c, b), (da, dc, db)), ((b, c, e), (db, dc, de))):
            with np.errstate(invalid="ignore"):
                lo = np.fmin(np.fmin(d0, d1), d2)
                hi = np.fmax(np.fmax(d0, d1), d2)
                ok = (i0 >= 0) & (i1 >= 0) & (i2 >= 0) & ((hi - lo) <= max_jump * (hi + lo) / 2)
            faces.append(np.stack([i0[ok], i1[ok], i2[ok]], axis=1))
        faces = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        cols = None if self.colors is None else _rgb(self.colors)[v]
        return Mesh(verts, faces, cols)

    def save(self, folder):
        """Write ``depth.pfm`` (and ``disparity.pfm`` when present) into ``folder``."""
        os.makedirs(folder, exist_ok=True)
        write_pfm(os.path.join(folder, "depth.pfm"), self.depth)
        if self.disparity is not None:
            write_pfm(os.path.join(folder, "disparity.pfm"), self.disparity)


@dataclass
class VoxelGrid:
    """A dense voxel grid.

    Attributes
    ----------
    occupancy : (X, Y, Z) bool
        Occupied voxels; index (i, j, k) has its centre at ``origin + (i, j, k) * voxel_size``.
    origin : (3,) float64
        World position of voxel (0, 0, 0)'s centre (metres).
    voxel_size : float
        Edge length (metres).
    colors : (X, Y, Z, 3) float32, optional
    """

    occupancy: np.ndarray
    origin: np.ndarray
    voxel_size: float
    colors: np.ndarray = None
    extras: dict = field(default_factory=dict)

    kind = "voxels"

    def centers(self, mask=None):
        """(N, 3) world centres of the voxels where ``mask`` (default: occupancy) is set."""
        ijk = np.argwhere(self.occupancy if mask is None else mask)
        return np.asarray(self.origin) + ijk * float(self.voxel_size)

    def surface_mask(self):
        """(X, Y, Z) bool: occupied voxels with at least one empty 6-neighbour."""
        occ = self.occupancy
        pad = np.pad(occ, 1, constant_values=False)
        inner = np.ones_like(occ)
        for axis in range(3):
            for shift in (-1, 1):
                inner &= np.roll(pad, shift, axis=axis)[1:-1, 1:-1, 1:-1]
        return occ & ~inner

    def surface_points(self):
        """PointCloud of surface voxel centres with their colors."""
        m = self.surface_mask()
        cols = None if self.colors is None else self.colors[m]
        return PointCloud(self.centers(m), cols)

    def save(self, path):
        """Write the dense grid as NPZ: occupancy, origin, voxel_size (and colors)."""
        from .io.atomic import atomic_write_bytes
        import io
        buf = io.BytesIO()
        arrays = {"occupancy": self.occupancy.astype(bool),
                  "origin": np.asarray(self.origin, np.float64),
                  "voxel_size": np.float64(self.voxel_size)}
        if self.colors is not None:
            arrays["colors"] = self.colors.astype(np.float32)
        np.savez_compressed(buf, **arrays)
        atomic_write_bytes(path, buf.getvalue())


@dataclass
class NormalMap:
    """Per-pixel normals of one camera.

    Attributes
    ----------
    normals : (H, W, 3) float32
        World-frame unit normals, zero outside the object.
    camera : Camera
    albedo : (H, W) or (H, W, 3) float32, optional
    mask : (H, W) bool, optional
    depth : (H, W) float32, optional
        Integrated depth (metres), NaN outside.
    """

    normals: np.ndarray
    camera: Camera
    albedo: np.ndarray = None
    mask: np.ndarray = None
    depth: np.ndarray = None
    extras: dict = field(default_factory=dict)

    kind = "normals"

    def save(self, folder):
        """Write ``normals.exr`` (and ``albedo.exr``, ``depth.pfm``) into ``folder``."""
        os.makedirs(folder, exist_ok=True)
        write_exr(os.path.join(folder, "normals.exr"), self.normals)
        if self.albedo is not None:
            write_exr(os.path.join(folder, "albedo.exr"), self.albedo)
        if self.depth is not None:
            write_pfm(os.path.join(folder, "depth.pfm"), self.depth)


@dataclass
class CameraSet:
    """Recovered cameras (structure from motion) with their sparse points."""

    cameras: list
    points: PointCloud
    extras: dict = field(default_factory=dict)

    kind = "cameras"


def _rgb(colors):
    c = np.asarray(colors, dtype=np.float32)
    if c.ndim == 2:
        c = np.repeat(c[:, :, None], 3, axis=2)
    return c
