"""Silhouette carving: the visual hull, voxels whose projection lies inside every silhouette.

Coarse to fine: blocks of ``block`` ^ 3 voxels are first classified per view with box sums on
integral images of the silhouettes (entirely outside one silhouette -> the whole block is
empty; entirely inside a silhouette -> that view needs no voxel test); only the views left
undecided are tested voxel by voxel, so the work concentrates near the hull's surface.

Two tests:

- ``conservative=True`` (default): a voxel stays when, in every view, the box that bounds the
  projection of the voxel cube (plus ``dilate`` pixels) touches a silhouette pixel. This keeps
  every voxel the object passes through (the hull contains the true object), and is the right
  start for photo-consistency carving.
- ``conservative=False``: the classic test, the pixel under the voxel centre (dilated by
  ``dilate`` pixels) is in the silhouette.

A voxel that projects outside an image counts as outside that silhouette.
"""

import math

import numba
import numpy as np
from numba import prange

from ..progress import check_cancelled, report
from ._project import box_sum, cam_point, half_widths, integral_images, pixel_span, to_pixel

_SQRT3_2 = 0.5 * math.sqrt(3.0)


@numba.njit(parallel=True, cache=True, nogil=True)
def _classify_blocks(dims, origin, vs, B, R, t, intr, ortho, size, sat, conservative, dilate,
                     state, undecided):
    nx, ny, nz = dims[0], dims[1], dims[2]
    nbx = (nx + B - 1) // B
    nby = (ny + B - 1) // B
    nbz = (nz + B - 1) // B
    n = R.shape[0]
    rv = _SQRT3_2 * vs if conservative else 0.0
    for b in prange(nbx * nby * nbz):
        bi = b // (nby * nbz)
        bj = (b // nbz) % nby
        bk = b % nbz
        i0 = bi * B
        j0 = bj * B
        k0 = bk * B
        i1 = min(i0 + B, nx) - 1
        j1 = min(j0 + B, ny) - 1
        k1 = min(k0 + B, nz) - 1
        X = origin[0] + 0.5 * (i0 + i1) * vs
        Y = origin[1] + 0.5 * (j0 + j1) * vs
        Z = origin[2] + 0.5 * (k0 + k1) * vs
        rc = 0.5 * vs * math.sqrt((i1 - i0) ** 2 + (j1 - j0) ** 2 + (k1 - k0) ** 2)
        st = 1
        for c in range(n):
            x, y, z = cam_point(R, t, c, X, Y, Z)
            hu, hv = half_widths(intr, ortho, c, x, y, z, rc)
            if hu < 0.0:
                undecided[b, c] = 1
                st = 2
                continue
            if rv > 0.0:
                eu, ev = half_widths(intr, ortho, c, abs(x) + rc, abs(y) + rc, z - rc, rv)
                if eu < 0.0:
                    undecided[b, c] = 1
                    st = 2
                    continue
            else:
                eu, ev = 0.0, 0.0
            u, v = to_pixel(intr, ortho, c, x, y, z)
            w = size[c, 0]
            h = size[c, 1]
            du = hu + eu + dilate
            dv = hv + ev + dilate
            a0, a1 = pixel_span(u - du, u + du, w)
            b0, b1 = pixel_span(v - dv, v + dv, h)
            if box_sum(sat, c, a0, a1, b0, b1) == 0:
                st = 0
                break
            f0 = int(math.floor(u - hu + 0.5))
            f1 = int(math.floor(u + hu + 0.5))
            g0 = int(math.floor(v - hv + 0.5))
            g1 = int(math.floor(v + hv + 0.5))
            if f0 >= 0 and g0 >= 0 and f1 < w and g1 < h and \
                    box_sum(sat, c, f0, f1, g0, g1) == (f1 - f0 + 1) * (g1 - g0 + 1):
                continue
            undecided[b, c] = 1
            st = 2
        state[b] = st


@numba.njit(parallel=True, cache=True, nogil=True)
def _carve_voxels(dims, origin, vs, B, R, t, intr, ortho, size, sat, conservative, dilate,
                  state, undecided, occ):
    nx, ny, nz = dims[0], dims[1], dims[2]
    nbx = (nx + B - 1) // B
    nby = (ny + B - 1) // B
    nbz = (nz + B - 1) // B
    n = R.shape[0]
    rv = _SQRT3_2 * vs if conservative else 0.0
    for b in prange(nbx * nby * nbz):
        st = state[b]
        if st == 0:
            continue
        bi = b // (nby * nbz)
        bj = (b // nbz) % nby
        bk = b % nbz
        for i in range(bi * B, min(bi * B + B, nx)):
            X = origin[0] + i * vs
            for j in range(bj * B, min(bj * B + B, ny)):
                Y = origin[1] + j * vs
                for k in range(bk * B, min(bk * B + B, nz)):
                    if st == 1:
                        occ[i, j, k] = 1
                        continue
                    Z = origin[2] + k * vs
                    keep = 1
                    for c in range(n):
                        if undecided[b, c] == 0:
                            continue
                        x, y, z = cam_point(R, t, c, X, Y, Z)
                        hu, hv = half_widths(intr, ortho, c, x, y, z, rv)
                        if hu < 0.0:
                            continue  # the voxel reaches the camera plane: no verdict
                        u, v = to_pixel(intr, ortho, c, x, y, z)
                        a0, a1 = pixel_span(u - hu - dilate, u + hu + dilate, size[c, 0])
                        b0, b1 = pixel_span(v - hv - dilate, v + hv + dilate, size[c, 1])
                        if box_sum(sat, c, a0, a1, b0, b1) == 0:
                            keep = 0
                            break
                    occ[i, j, k] = keep


def carve_silhouettes(views, origin, voxel_size, dims, conservative=True, dilate=0.0, block=8,
                      progress=None, cancelled=None):
    """Occupancy of the visual hull on a grid.

    Parameters
    ----------
    views : Views
        Cameras and silhouettes (:func:`.views.load_views`).
    origin : (3,) float
        Centre of voxel (0, 0, 0) (metres).
    voxel_size : float
        Edge length (metres).
    dims : (3,) int
        Grid size.
    conservative : bool
        Keep voxels whose projected cube touches every silhouette (True) or whose centre
        projects inside every silhouette (False).
    dilate : float
        Grow each test box by this many pixels (tolerance to calibration and mask errors).
    block : int
        Edge of the coarse blocks (voxels).

    Returns
    -------
    (X, Y, Z) uint8
        1 inside the visual hull.
    """
    dims = np.asarray(dims, np.int64)
    origin = np.asarray(origin, np.float64)
    sat = integral_images(views.masks)
    B = int(block)
    nb = int(np.prod((dims + B - 1) // B))
    state = np.zeros(nb, np.uint8)
    undecided = np.zeros((nb, views.n), np.uint8)
    R, t, intr, ortho, size = views.cams()
    report(progress, 0.0, "visual hull: blocks")
    check_cancelled(cancelled)
    _classify_blocks(dims, origin, float(voxel_size), B, R, t, intr, ortho, size, sat,
                     bool(conservative), float(dilate), state, undecided)
    check_cancelled(cancelled)
    report(progress, 0.3, "visual hull: voxels")
    occ = np.zeros(tuple(int(d) for d in dims), np.uint8)
    _carve_voxels(dims, origin, float(voxel_size), B, R, t, intr, ortho, size, sat,
                  bool(conservative), float(dilate), state, undecided, occ)
    report(progress, 1.0, "visual hull: done")
    return occ


def visual_hull(capture, params, progress=None, cancelled=None):
    """Registered method ``visual_hull``: the silhouette-carved grid of a capture.

    Parameters
    ----------
    capture : core.capture.Capture
        Views all around the object, object bounds, silhouettes (ground-truth masks, frame
        masks, or a plain background).
    params : dict
        ``resolution``, ``margin``, ``silhouette``, ``background_threshold``, ``conservative``,
        ``dilate``, ``colors``, ``mesh`` (see the registry).

    Returns
    -------
    VoxelGrid
        Occupancy (X, Y, Z) bool; colours (X, Y, Z, 3) float32 on the surface voxels (mean over
        the cameras that see each one); ``extras``: ``surface`` (X, Y, Z) bool, ``views``,
        ``mesh`` (a coloured marching-cubes Mesh when ``mesh`` is set).
    """
    from ..errors import InputError
    from ..progress import subrange
    from ..results import VoxelGrid
    from .grid import BYTES_PER_VOXEL, capture_grid
    from .views import load_views
    from .visibility import colored_grid

    name = "visual_hull"
    colors = bool(params.get("colors", True))
    origin, vs, dims = capture_grid(capture, params["resolution"], params["margin"],
                                    BYTES_PER_VOXEL[name] if colors else 2, name)
    views = load_views(capture, params["silhouette"], params["background_threshold"],
                       need_images=colors, method=name)
    occ = carve_silhouettes(views, origin, vs, dims, params["conservative"], params["dilate"],
                            progress=subrange(progress, 0.0, 0.6), cancelled=cancelled)
    if not occ.any():
        raise InputError(f"{name}: the visual hull is empty: no voxel projects inside every "
                         "silhouette. Check the calibration, the object bounds (grid) and "
                         "the silhouettes, or raise dilate")
    occ = occ.view(bool)
    extras = {"views": views.n, "method": name}
    dense = None
    if colors:
        report(progress, 0.6, f"{name}: colours")
        check_cancelled(cancelled)
        dense, surf, _ = colored_grid(occ, origin, vs, views)
        extras["surface"] = surf
    grid = VoxelGrid(occ, origin, vs, dense, extras=extras)
    if params.get("mesh"):
        from .mesh import grid_mesh
        report(progress, 0.9, f"{name}: mesh")
        extras["mesh"] = grid_mesh(grid)
    report(progress, 1.0, f"{name}: {int(occ.sum())} voxels")
    return grid
