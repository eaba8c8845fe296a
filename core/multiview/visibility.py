"""Which cameras see a voxel, and its colour from those cameras.

A z-buffer per camera is splatted from the surface voxels (each voxel covers the box bounding
its projected cube); a voxel is visible in a camera when its centre's depth is within a
tolerance of the z-buffer at its centre pixel. Its colour is the mean of the bilinear samples
at its projected centre over the cameras that see it.
"""

import math

import numba
import numpy as np
from numba import prange

from ._project import cam_point, half_widths, pixel_span, to_pixel

_SQRT3_2 = 0.5 * math.sqrt(3.0)


@numba.njit(parallel=True, cache=True, nogil=True)
def _zbuffer(ijk, origin, vs, R, t, intr, ortho, size, zb):
    n = R.shape[0]
    rv = _SQRT3_2 * vs
    for c in prange(n):
        w = size[c, 0]
        h = size[c, 1]
        for m in range(ijk.shape[0]):
            X = origin[0] + ijk[m, 0] * vs
            Y = origin[1] + ijk[m, 1] * vs
            Z = origin[2] + ijk[m, 2] * vs
            x, y, z = cam_point(R, t, c, X, Y, Z)
            hu, hv = half_widths(intr, ortho, c, x, y, z, rv)
            if hu < 0.0:
                continue
            u, v = to_pixel(intr, ortho, c, x, y, z)
            a0, a1 = pixel_span(u - hu, u + hu, w)
            b0, b1 = pixel_span(v - hv, v + hv, h)
            zf = np.float32(z)
            for py in range(b0, b1 + 1):
                for px in range(a0, a1 + 1):
                    if zf < zb[c, py, px]:
                        zb[c, py, px] = zf


@numba.njit(inline="always", cache=True, nogil=True)
def bilinear(images, c, u, v, w, h):
    """Bilinear sample of ``images[c]`` at (u, v), clamped to the image; returns r, g, b."""
    if u < 0.0:
        u = 0.0
    if v < 0.0:
        v = 0.0
    if u > w - 1.0:
        u = w - 1.0
    if v > h - 1.0:
        v = h - 1.0
    x0 = int(u)
    y0 = int(v)
    x1 = min(x0 + 1, w - 1)
    y1 = min(y0 + 1, h - 1)
    fx = u - x0
    fy = v - y0
    w00 = (1.0 - fx) * (1.0 - fy)
    w01 = fx * (1.0 - fy)
    w10 = (1.0 - fx) * fy
    w11 = fx * fy
    r = (images[c, y0, x0, 0] * w00 + images[c, y0, x1, 0] * w01
         + images[c, y1, x0, 0] * w10 + images[c, y1, x1, 0] * w11)
    g = (images[c, y0, x0, 1] * w00 + images[c, y0, x1, 1] * w01
         + images[c, y1, x0, 1] * w10 + images[c, y1, x1, 1] * w11)
    b = (images[c, y0, x0, 2] * w00 + images[c, y0, x1, 2] * w01
         + images[c, y1, x0, 2] * w10 + images[c, y1, x1, 2] * w11)
    return r, g, b


@numba.njit(parallel=True, cache=True, nogil=True)
def _colors(ijk, origin, vs, R, t, intr, ortho, size, images, masks, zb, tol, out, nvis):
    n = R.shape[0]
    for m in prange(ijk.shape[0]):
        X = origin[0] + ijk[m, 0] * vs
        Y = origin[1] + ijk[m, 1] * vs
        Z = origin[2] + ijk[m, 2] * vs
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        cnt = 0
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        fcnt = 0
        for c in range(n):
            x, y, z = cam_point(R, t, c, X, Y, Z)
            if ortho[c] == 0 and z <= 1e-9:
                continue
            u, v = to_pixel(intr, ortho, c, x, y, z)
            w = size[c, 0]
            h = size[c, 1]
            px = int(math.floor(u + 0.5))
            py = int(math.floor(v + 0.5))
            if px < 0 or py < 0 or px >= w or py >= h:
                continue
            r, g, b = bilinear(images, c, u, v, w, h)
            if z <= zb[c, py, px] + tol:
                s0 += r
                s1 += g
                s2 += b
                cnt += 1
            elif masks[c, py, px]:
                f0 += r
                f1 += g
                f2 += b
                fcnt += 1
        if cnt > 0:
            out[m, 0] = s0 / cnt
            out[m, 1] = s1 / cnt
            out[m, 2] = s2 / cnt
        elif fcnt > 0:
            out[m, 0] = f0 / fcnt
            out[m, 1] = f1 / fcnt
            out[m, 2] = f2 / fcnt
        else:
            out[m, 0] = 0.5
            out[m, 1] = 0.5
            out[m, 2] = 0.5
        nvis[m] = cnt


def zbuffers(ijk, origin, voxel_size, views):
    """(n, H, W) float32 camera-z depth of the nearest voxel of ``ijk`` per pixel (inf = none).

    Parameters
    ----------
    ijk : (N, 3) int32
        Voxel indices (usually the surface voxels).
    origin : (3,) float
    voxel_size : float
    views : Views
    """
    h, w = views.masks.shape[1:]
    zb = np.full((views.n, h, w), np.inf, np.float32)
    R, t, intr, ortho, size = views.cams()
    _zbuffer(np.ascontiguousarray(ijk, np.int32), np.asarray(origin, np.float64),
             float(voxel_size), R, t, intr, ortho, size, zb)
    return zb


def surface_colors(ijk, origin, voxel_size, views, tolerance=2.0):
    """Colours of voxels from the cameras that see them.

    Parameters
    ----------
    ijk : (N, 3) int
        Voxel indices; visibility is judged against the z-buffer of these voxels, so pass the
        surface voxels of a grid.
    origin : (3,) float
    voxel_size : float
    views : Views
        Must carry images.
    tolerance : float
        Depth tolerance of the visibility test, in voxel sizes.

    Returns
    -------
    colors : (N, 3) float32
        Mean colour over the cameras that see each voxel (over the cameras whose silhouette
        it falls in when none sees it; grey 0.5 when neither).
    n_visible : (N,) int32
        Number of cameras that see each voxel.
    """
    ijk = np.ascontiguousarray(ijk, np.int32)
    zb = zbuffers(ijk, origin, voxel_size, views)
    out = np.zeros((len(ijk), 3), np.float32)
    nvis = np.zeros(len(ijk), np.int32)
    R, t, intr, ortho, size = views.cams()
    _colors(ijk, np.asarray(origin, np.float64), float(voxel_size), R, t, intr, ortho, size,
            views.images, views.masks, zb, float(tolerance) * float(voxel_size), out, nvis)
    return out, nvis


def surface_mask(occ):
    """(X, Y, Z) bool: occupied voxels of ``occ`` with an empty (or out-of-grid) 6-neighbour."""
    occ = np.asarray(occ, bool)
    inner = occ.copy()
    inner[1:] &= occ[:-1]
    inner[:-1] &= occ[1:]
    inner[:, 1:] &= occ[:, :-1]
    inner[:, :-1] &= occ[:, 1:]
    inner[:, :, 1:] &= occ[:, :, :-1]
    inner[:, :, :-1] &= occ[:, :, 1:]
    inner[0] = inner[-1] = False
    inner[:, 0] = inner[:, -1] = False
    inner[:, :, 0] = inner[:, :, -1] = False
    return occ & ~inner


def colored_grid(occ, origin, voxel_size, views, tolerance=2.0):
    """Dense (X, Y, Z, 3) float32 colours for the surface voxels of ``occ`` (0 elsewhere),
    with the surface mask and the per-voxel visible-camera count."""
    surf = surface_mask(occ)
    ijk = np.argwhere(surf).astype(np.int32)
    cols, nvis = surface_colors(ijk, origin, voxel_size, views, tolerance)
    dense = np.zeros(occ.shape + (3,), np.float32)
    dense[surf] = cols
    return dense, surf, nvis
