"""The voxel grid a volumetric method works on: bounds, resolution, memory."""

import numpy as np

from ..errors import CaptureError, InputError
from ..memory import check_allocation


def grid_from_bounds(lo, hi, resolution, margin=0.05):
    """Lay a cubic-voxel grid over a box.

    Parameters
    ----------
    lo, hi : (3,) array
        Box corners (world, metres).
    resolution : int
        Voxels along the longest side of the box (with its margin).
    margin : float
        Added on each side, as a fraction of the longest side.

    Returns
    -------
    origin : (3,) float64
        Centre of voxel (0, 0, 0) (metres).
    voxel_size : float
        Edge length (metres).
    dims : tuple of 3 int
    """
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or \
            not np.all(np.isfinite(hi)):
        raise InputError("grid bounds must be two finite 3-vectors")
    if np.any(hi <= lo):
        raise InputError(f"grid bounds {lo.tolist()} .. {hi.tolist()} are empty")
    if int(resolution) < 2:
        raise InputError(f"resolution {resolution} must be at least 2")
    side = float((hi - lo).max())
    pad = margin * side
    lo2, hi2 = lo - pad, hi + pad
    vs = (side + 2 * pad) / int(resolution)
    dims = tuple(int(max(1, np.ceil((b - a) / vs - 1e-9))) for a, b in zip(lo2, hi2))
    centre = 0.5 * (lo2 + hi2)
    origin = centre - 0.5 * (np.asarray(dims) - 1) * vs
    return origin, float(vs), dims


def capture_grid(capture, resolution, margin, bytes_per_voxel, method="method"):
    """Grid over ``capture.bounds`` with its memory checked up front.

    Parameters
    ----------
    capture : core.capture.Capture
    resolution : int
        Voxels along the longest side.
    margin : float
        Fraction of the longest side added on each side.
    bytes_per_voxel : int
        What the method allocates per voxel (occupancy, colours, work arrays).
    method : str

    Returns
    -------
    origin, voxel_size, dims
        As :func:`grid_from_bounds`.

    Raises
    ------
    CaptureError
        The capture records no object bounds.
    MemoryLimitError
        The grid would not fit the memory limit.
    """
    b = capture.bounds
    if b is None:
        raise CaptureError(f"{method}: the capture records no object bounds "
                           "(object.bounds_min / bounds_max in capture.json); add them so the "
                           "voxel grid can be placed")
    origin, vs, dims = grid_from_bounds(b[0], b[1], resolution, margin)
    check_grid(dims, bytes_per_voxel, resolution, method)
    return origin, vs, dims


#: What each method allocates per voxel (bytes): occupancy, colours and work arrays.
BYTES_PER_VOXEL = {"visual_hull": 14, "voxel_coloring": 67, "space_carving": 14}


def grid_estimate(lo, hi, method, resolution, margin=0.05):
    """Grid size and memory a method would need over bounds ``lo``, ``hi`` (for the panel).

    Returns
    -------
    dims : (3,) int
    voxel_size : float
        Metres.
    bytes : int
        Estimated allocation (``BYTES_PER_VOXEL`` of the method times the voxel count).
    """
    _, vs, dims = grid_from_bounds(lo, hi, resolution, margin)
    return dims, vs, int(np.prod(dims)) * BYTES_PER_VOXEL.get(method, 14)


def check_grid(dims, bytes_per_voxel, resolution, method="method"):
    """Refuse a grid whose arrays would exceed the memory limit (size and how to reduce it)."""
    lower = max(8, int(resolution * 0.75))
    return check_allocation(f"{method} voxel grid", tuple(dims), bytes_per_voxel,
                            hint=f"lower the resolution parameter (now {resolution}, e.g. "
                                 f"{lower}) or the margin")
