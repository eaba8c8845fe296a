"""Depth-map fusion: the depth maps of several reference views checked against each other and
merged into one oriented, coloured point cloud.

A pixel of depth map i is *consistent* with map j when its 3D point, projected into camera j,
lands on a pixel whose depth agrees with the point's depth in j (relative difference below
``depth_tolerance``) and whose own 3D point projects back to within ``reprojection_px`` of the
first pixel (the forward-backward check of Merrell et al. 2007 and COLMAP's fusion). A pixel
consistent with at least ``min_consistent`` other maps becomes one fused point, the mean of its
point and the consistent points; those pixels are marked as used, so a surface seen by many
maps gives one point per pixel of the first map that sees it, not one per map. Normals come
from the depth-map gradients (cross product of the neighbouring 3D points, oriented towards the
camera), colours from the images.
"""

import numpy as np
from numba import njit, prange

from ..errors import InputError
from ..progress import check_cancelled, report
from ..results import DepthMap, PointCloud
from ._project import cam_point, to_pixel
from .views import pack_cameras


@njit(cache=True, nogil=True, parallel=True)
def _gradient_normals(points, centre, out):
    """Unit normals (H, W, 3) of a grid of world points (H, W, 3) (NaN = missing) from the
    cross product of central (or one-sided) differences, turned towards ``centre``."""
    H, W, _ = points.shape
    for yp in prange(H):
        y = np.int64(yp)  # one integer type for the index arithmetic below
        for x in range(W):
            out[y, x, 0] = np.nan
            out[y, x, 1] = np.nan
            out[y, x, 2] = np.nan
            if not np.isfinite(points[y, x, 0]):
                continue
            # horizontal and vertical tangents: central differences where both sides exist
            xa, xb = x, x
            if x + 1 < W and np.isfinite(points[y, x + 1, 0]):
                xb = x + 1
            if x > 0 and np.isfinite(points[y, x - 1, 0]):
                xa = x - 1
            ya, yb = y, y
            if y + 1 < H and np.isfinite(points[y + 1, x, 0]):
                yb = y + 1
            if y > 0 and np.isfinite(points[y - 1, x, 0]):
                ya = y - 1
            if xa == xb or ya == yb:
                continue
            ax = points[y, xb, 0] - points[y, xa, 0]
            ay = points[y, xb, 1] - points[y, xa, 1]
            az = points[y, xb, 2] - points[y, xa, 2]
            bx = points[yb, x, 0] - points[ya, x, 0]
            by = points[yb, x, 1] - points[ya, x, 1]
            bz = points[yb, x, 2] - points[ya, x, 2]
            nx = ay * bz - az * by
            ny = az * bx - ax * bz
            nz = ax * by - ay * bx
            n = np.sqrt(nx * nx + ny * ny + nz * nz)
            if n < 1e-20:
                continue
            vx = centre[0] - points[y, x, 0]
            vy = centre[1] - points[y, x, 1]
            vz = centre[2] - points[y, x, 2]
            if nx * vx + ny * vy + nz * vz < 0:
                n = -n
            out[y, x, 0] = nx / n
            out[y, x, 1] = ny / n
            out[y, x, 2] = nz / n


def depth_normals(depth_map):
    """World-frame unit normals (H, W, 3) float64 of a :class:`DepthMap` from its depth
    gradients, oriented towards its camera; NaN where the depth or both neighbours along a
    direction are missing."""
    pts = depth_map.camera.backproject(np.where(depth_map.valid(), depth_map.depth, np.nan))
    out = np.empty_like(pts)
    _gradient_normals(np.ascontiguousarray(pts), np.asarray(depth_map.camera.center, np.float64),
                      out)
    return out


@njit(cache=True, nogil=True)
def _fuse(depth, points, normals, colors, R, t, intr, ortho, size, min_consistent, tol,
          reproj, out_p, out_n, out_c, out_k):
    """Sequential fusion over maps (pixels of later maps that an earlier one used are skipped).

    depth (M, H, W) float32 (NaN = none), points / normals / colors (M, H, W, 3) float64.
    Returns the number of fused points written to out_* (out_k: consistent views per point).
    """
    M, H, W = depth.shape
    used = np.zeros((M, H, W), np.uint8)
    cons_j = np.empty(M, np.int64)
    cons_y = np.empty(M, np.int64)
    cons_x = np.empty(M, np.int64)
    n_out = 0
    r2 = reproj * reproj
    for i in range(M):
        wi, hi = size[i, 0], size[i, 1]
        for y in range(hi):
            for x in range(wi):
                d = depth[i, y, x]
                if not (d > 0) or used[i, y, x]:
                    continue
                X = points[i, y, x, 0]
                Y = points[i, y, x, 1]
                Z = points[i, y, x, 2]
                nc = 0
                for j in range(M):
                    if j == i:
                        continue
                    xc, yc, zc = cam_point(R, t, j, X, Y, Z)
                    if zc <= 0 and not ortho[j]:
                        continue
                    u, v = to_pixel(intr, ortho, j, xc, yc, zc)
                    qx = int(np.floor(u + 0.5))
                    qy = int(np.floor(v + 0.5))
                    if qx < 0 or qy < 0 or qx >= size[j, 0] or qy >= size[j, 1]:
                        continue
                    dj = depth[j, qy, qx]
                    if not (dj > 0) or abs(zc - dj) > tol * dj:
                        continue
                    # back from j's pixel into i: the forward-backward reprojection error
                    xi, yi, zi = cam_point(R, t, i, points[j, qy, qx, 0], points[j, qy, qx, 1],
                                           points[j, qy, qx, 2])
                    if zi <= 0 and not ortho[i]:
                        continue
                    ui, vi = to_pixel(intr, ortho, i, xi, yi, zi)
                    if (ui - x) * (ui - x) + (vi - y) * (vi - y) > r2:
                        continue
                    cons_j[nc] = j
                    cons_y[nc] = qy
                    cons_x[nc] = qx
                    nc += 1
                if nc < min_consistent:
                    continue
                px, py, pz = X, Y, Z
                nx, ny, nz = normals[i, y, x, 0], normals[i, y, x, 1], normals[i, y, x, 2]
                if not np.isfinite(nx):
                    nx, ny, nz = 0.0, 0.0, 0.0
                cr, cg, cb = colors[i, y, x, 0], colors[i, y, x, 1], colors[i, y, x, 2]
                for c in range(nc):
                    j, qy, qx = cons_j[c], cons_y[c], cons_x[c]
                    px += points[j, qy, qx, 0]
                    py += points[j, qy, qx, 1]
                    pz += points[j, qy, qx, 2]
                    if np.isfinite(normals[j, qy, qx, 0]):
                        nx += normals[j, qy, qx, 0]
                        ny += normals[j, qy, qx, 1]
                        nz += normals[j, qy, qx, 2]
                    cr += colors[j, qy, qx, 0]
                    cg += colors[j, qy, qx, 1]
                    cb += colors[j, qy, qx, 2]
                    used[j, qy, qx] = 1
                used[i, y, x] = 1
                s = 1.0 / (nc + 1)
                out_p[n_out, 0] = px * s
                out_p[n_out, 1] = py * s
                out_p[n_out, 2] = pz * s
                nn = np.sqrt(nx * nx + ny * ny + nz * nz)
                if nn > 0:
                    out_n[n_out, 0] = nx / nn
                    out_n[n_out, 1] = ny / nn
                    out_n[n_out, 2] = nz / nn
                else:
                    out_n[n_out, 0] = 0.0
                    out_n[n_out, 1] = 0.0
                    out_n[n_out, 2] = 0.0
                out_c[n_out, 0] = cr * s
                out_c[n_out, 1] = cg * s
                out_c[n_out, 2] = cb * s
                out_k[n_out] = nc
                n_out += 1
    return n_out


def fuse_depth_maps(depth_maps, min_consistent=2, depth_tolerance=0.01, reprojection_px=1.0,
                    progress=None, cancelled=None):
    """Merge depth maps of several cameras into one oriented point cloud.

    Parameters
    ----------
    depth_maps : list of DepthMap
        Depth maps with their cameras (world metres; NaN = none); ``mask`` and ``colors``
        are used when present.
    min_consistent : int
        Other maps a pixel must agree with to be kept (>= 1).
    depth_tolerance : float
        Largest relative depth difference ``|z - z_j| / z_j`` of an agreeing map.
    reprojection_px : float
        Largest forward-backward reprojection error (pixels) of an agreeing map.

    Returns
    -------
    PointCloud
        Fused points (N, 3) world metres, unit normals (N, 3) from the depth gradients
        (oriented towards the cameras), colours (N, 3) (grey 0.5 without images), and the
        attribute ``consistent`` (N,) float32: how many other maps agreed.
    """
    maps = list(depth_maps)
    if len(maps) < 2:
        raise InputError(f"depth-map fusion needs at least 2 depth maps, got {len(maps)}; "
                         "reconstruct more reference views")
    for k, dm in enumerate(maps):
        if not isinstance(dm, DepthMap):
            raise InputError(f"depth_maps[{k}] is a {type(dm).__name__}, not a DepthMap")
    if int(min_consistent) < 1 or int(min_consistent) > len(maps) - 1:
        raise InputError(f"min_consistent must be between 1 and {len(maps) - 1} (the other "
                         f"maps), got {min_consistent}")
    if not depth_tolerance > 0 or not reprojection_px > 0:
        raise InputError("depth_tolerance and reprojection_px must be positive, got "
                         f"{depth_tolerance} and {reprojection_px}")
    H = max(dm.camera.height for dm in maps)
    W = max(dm.camera.width for dm in maps)
    M = len(maps)
    from ..memory import check_allocation
    check_allocation("depth-map fusion stack", (M, H, W, 10), 8,
                     "fuse fewer or smaller depth maps")
    depth = np.full((M, H, W), np.nan, np.float32)
    points = np.full((M, H, W, 3), np.nan)
    normals = np.full((M, H, W, 3), np.nan)
    colors = np.full((M, H, W, 3), 0.5)
    for k, dm in enumerate(maps):
        check_cancelled(cancelled)
        h, w = dm.camera.height, dm.camera.width
        v = dm.valid()
        depth[k, :h, :w] = np.where(v, dm.depth, np.nan)
        points[k, :h, :w] = dm.camera.backproject(depth[k, :h, :w])
        _gradient_normals(np.ascontiguousarray(points[k, :h, :w]), dm.camera.center,
                          normals[k, :h, :w])
        if dm.colors is not None:
            c = np.asarray(dm.colors, np.float64)
            colors[k, :h, :w] = c[:, :, None] if c.ndim == 2 else c[:, :, :3]
        report(progress, 0.3 * (k + 1) / M, "fusion: normals from depth gradients")
    R, t, intr, ortho, size = pack_cameras([dm.camera for dm in maps])
    n_max = int(np.isfinite(depth).sum())
    out_p = np.empty((n_max, 3))
    out_n = np.empty((n_max, 3))
    out_c = np.empty((n_max, 3))
    out_k = np.empty(n_max, np.int64)
    report(progress, 0.3, "fusion: consistency checks")
    n = _fuse(depth, points, normals, colors, R, t, intr, ortho, size, int(min_consistent),
              float(depth_tolerance), float(reprojection_px), out_p, out_n, out_c, out_k)
    report(progress, 1.0, f"fusion: {n} points")
    return PointCloud(out_p[:n].copy(), np.clip(out_c[:n], 0.0, 1.0).astype(np.float32),
                      out_n[:n].copy(), {"consistent": out_k[:n].astype(np.float32)})
