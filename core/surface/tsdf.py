"""Volumetric fusion of depth maps after Curless and Levoy (1996).

Each voxel centre is projected into every depth map; the signed distance along the camera
ray from the voxel to the measured surface, ``sdf = (d - z) |x_cam| / z`` (positive in front
of the surface), is truncated to ``[-mu, mu]``, scaled to ``[-1, 1]`` and merged into a
weighted running average

    ``D <- (W D + w d) / (W + w)``, ``W <- min(W + w, max_weight)``

with the per-pixel weight ``w`` the cosine between the viewing ray and the surface normal of
the depth map (Curless and Levoy's angle weighting) or 1. Voxels more than ``mu`` behind the
surface are not touched (unseen). Colour is averaged with the same weights. The surface is the
zero level of ``D`` (scikit-image's marching cubes); vertices on an edge touching an unseen
voxel are dropped, so the mesh covers what the scans saw. The vertex attribute ``weight``
holds the accumulated weight (the fusion's confidence).

:func:`tsdf_from_points` builds the same volume from oriented points (signed distances along
each point's normal, Gaussian-weighted), for point clouds without depth maps.
"""

import numba
import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..memory import check_allocation
from ..progress import check_cancelled, report
from ..results import DepthMap, Mesh
from ._common import as_normals, as_points, compact, rgb_image, vertex_normals

WEIGHTINGS = ("angle", "constant")


@numba.njit(cache=True, nogil=True, parallel=True)
def _integrate(tsdf, weight, color, origin, voxel, R, t, K, ortho, depth, pw, image, trunc,
               max_weight, jump):
    nx, ny, nz = tsdf.shape
    h, w = depth.shape
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    use_color = image.shape[0] == h
    zmax = depth.max() + 2.0 * trunc  # voxels further than every pixel's band are untouched
    for i in numba.prange(nx):
        X = origin[0] + i * voxel
        for j in range(ny):
            Y = origin[1] + j * voxel
            bx = R[0, 0] * X + R[0, 1] * Y + t[0]
            by = R[1, 0] * X + R[1, 1] * Y + t[1]
            bz = R[2, 0] * X + R[2, 1] * Y + t[2]
            for k in range(nz):
                Z = origin[2] + k * voxel
                xc = bx + R[0, 2] * Z
                yc = by + R[1, 2] * Z
                zc = bz + R[2, 2] * Z
                if ortho:
                    u = fx * xc + s * yc + cx
                    v = fy * yc + cy
                    scale = 1.0
                else:
                    if zc <= 1e-9:
                        continue
                    if zc > zmax:
                        continue
                    u = (fx * xc + s * yc) / zc + cx
                    v = fy * yc / zc + cy
                    scale = 1.0
                if not (u > -0.5 and v > -0.5 and u < w - 0.5 and v < h - 0.5):
                    continue
                ui = int(u + 0.5)
                vi = int(v + 0.5)
                d = depth[vi, ui]
                if not (d > 0):
                    continue
                diff = d - zc
                if diff < -trunc:  # sdf = diff * scale with scale >= 1: behind the band
                    continue
                if diff > 2.0 * trunc:  # free space: the truncated value is 1 whatever the scale
                    val = 1.0
                else:
                    u0 = int(np.floor(u))
                    v0 = int(np.floor(v))
                    if u0 >= 0 and v0 >= 0 and u0 + 1 < w and v0 + 1 < h:
                        d00 = depth[v0, u0]
                        d01 = depth[v0, u0 + 1]
                        d10 = depth[v0 + 1, u0]
                        d11 = depth[v0 + 1, u0 + 1]
                        if d00 > 0 and d01 > 0 and d10 > 0 and d11 > 0:
                            lo = min(min(d00, d01), min(d10, d11))
                            hi = max(max(d00, d01), max(d10, d11))
                            if hi - lo < jump:
                                a = u - u0
                                b = v - v0
                                d = (1 - b) * ((1 - a) * d00 + a * d01) + b * ((1 - a) * d10
                                                                              + a * d11)
                    if not ortho:
                        scale = np.sqrt(xc * xc + yc * yc + zc * zc) / zc
                    sdf = (d - zc) * scale
                    if sdf < -trunc:
                        continue
                    val = sdf / trunc
                    if val > 1.0:
                        val = 1.0
                wi = pw[vi, ui]
                if wi <= 0:
                    continue
                w0 = weight[i, j, k]
                w1 = w0 + wi
                tsdf[i, j, k] = (tsdf[i, j, k] * w0 + val * wi) / w1
                if use_color:
                    for c in range(3):
                        color[i, j, k, c] = (color[i, j, k, c] * w0 + image[vi, ui, c] * wi) / w1
                weight[i, j, k] = min(w1, max_weight)


@numba.njit(cache=True, nogil=True, parallel=True)
def _angle_weights_kernel(depth, K, ortho, floor, out):
    h, w = depth.shape
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    for v in numba.prange(h):
        for u in range(w):
            d = depth[v, u]
            if not (d > 0):
                out[v, u] = 0.0
                continue
            # camera-frame points of the pixel and its neighbours (one-sided at gaps)
            pts = np.zeros((5, 3))
            ok = np.zeros(5, np.bool_)
            for n in range(5):
                uu = u + (1 if n == 1 else -1 if n == 2 else 0)
                vv = v + (1 if n == 3 else -1 if n == 4 else 0)
                if uu < 0 or vv < 0 or uu >= w or vv >= h:
                    continue
                dd = depth[vv, uu]
                if not (dd > 0):
                    continue
                y = (vv - cy) / fy
                x = (uu - cx - s * y) / fx
                if ortho:
                    pts[n, 0], pts[n, 1], pts[n, 2] = x, y, dd
                else:
                    pts[n, 0], pts[n, 1], pts[n, 2] = x * dd, y * dd, dd
                ok[n] = True
            a0 = 1 if ok[1] else 0
            a1 = 2 if ok[2] else 0
            b0 = 3 if ok[3] else 0
            b1 = 4 if ok[4] else 0
            if a0 == a1 or b0 == b1:
                out[v, u] = floor
                continue
            ex = pts[a0] - pts[a1]
            ey = pts[b0] - pts[b1]
            nx = ex[1] * ey[2] - ex[2] * ey[1]
            ny = ex[2] * ey[0] - ex[0] * ey[2]
            nz = ex[0] * ey[1] - ex[1] * ey[0]
            if ortho:
                rx, ry, rz = 0.0, 0.0, 1.0
            else:
                rx, ry, rz = pts[0, 0], pts[0, 1], pts[0, 2]
            nn = np.sqrt(nx * nx + ny * ny + nz * nz) * np.sqrt(rx * rx + ry * ry + rz * rz)
            c = abs(nx * rx + ny * ry + nz * rz) / nn if nn > 0 else floor
            out[v, u] = min(1.0, max(floor, c))


def _angle_weights(camera, depth, floor=0.05):
    """(H, W) float32 cosine between the viewing ray and the depth map's surface normal
    (central differences of the back-projected pixels), at least ``floor``; 0 where no depth."""
    out = np.zeros(depth.shape, np.float32)
    d = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    _angle_weights_kernel(d, camera.K, camera.model == "orthographic", floor, out)
    return out


def _inputs(depth_maps, cameras, colors):
    if isinstance(depth_maps, DepthMap) or (hasattr(depth_maps, "ndim") and depth_maps.ndim == 2):
        depth_maps = [depth_maps]
    depth_maps = list(depth_maps)
    if not depth_maps:
        raise InputError("tsdf_fuse: no depth maps given")
    out = []
    for n, dm in enumerate(depth_maps):
        if isinstance(dm, DepthMap):
            cam = dm.camera
            depth = np.where(dm.valid(), dm.depth, np.nan)
            col = dm.colors if colors is None else colors[n]
        else:
            if cameras is None or len(cameras) != len(depth_maps):
                raise InputError("tsdf_fuse: give one camera per depth map (or DepthMap results)")
            cam = cameras[n]
            depth = np.asarray(dm, dtype=np.float64)
            col = None if colors is None else colors[n]
        if not isinstance(cam, Camera):
            raise InputError(f"tsdf_fuse: camera {n} is not a core.camera.Camera")
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != (cam.height, cam.width):
            raise InputError(f"tsdf_fuse: depth map {n} has shape {depth.shape}, camera "
                             f"{cam.name!r} is {cam.height}x{cam.width}")
        if np.any(np.isinf(depth)):
            depth = np.where(np.isinf(depth), np.nan, depth)
        depth = np.where(depth > 0, depth, np.nan)
        if col is not None:
            col = rgb_image(col, cam, f"tsdf_fuse: colour image {n}", dtype=np.float32)
        out.append((cam, depth, col))
    if not any(np.isfinite(d).any() for _, d, _ in out):
        raise InputError("tsdf_fuse: every depth map is empty (no finite positive depth)")
    return out


#: Bytes per voxel: signed distance and weight (float32), and the colour (3 x float32).
VOXEL_BYTES = 4 + 4
COLOR_BYTES = 12


def fusion_grid_shape(lo, hi, voxel_size=None, resolution=256, truncation=None):
    """Shape of the volume :func:`tsdf_fuse` allocates over the box [lo, hi] (to check the
    memory before capturing or reading anything more)."""
    return _grid(lo, hi, voxel_size, resolution, truncation, 4.0)[3]


def _grid(lo, hi, voxel_size, resolution, truncation, default_trunc):
    """Voxel size, truncation, origin and shape of a grid over the box [lo, hi] plus a margin."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        raise InputError("tsdf: bounds must be finite with max >= min on every axis")
    extent = float((hi - lo).max())
    if voxel_size is None:
        if not 8 <= int(resolution) <= 2048:
            raise InputError(f"tsdf: resolution {resolution} must lie in [8, 2048]")
        if extent <= 0:
            raise InputError("tsdf: the points span no volume; give voxel_size")
        voxel_size = extent / (int(resolution) - 1)
    vs = float(voxel_size)
    if not vs > 0:
        raise InputError("tsdf: voxel_size must be positive")
    trunc = default_trunc * vs if truncation is None else float(truncation)
    if not trunc > 0:
        raise InputError("tsdf: truncation must be positive")
    pad = trunc + vs
    origin = lo - pad
    shape = tuple(int(np.ceil(x)) + 1 for x in (hi + pad - origin) / vs)
    return origin, vs, trunc, shape


def extract_mesh(tsdf, weight, origin, voxel_size, color=None, min_weight=0.0):
    """Zero level of a TSDF volume as a :class:`Mesh` (outward-facing triangles).

    Parameters
    ----------
    tsdf : (X, Y, Z) float32
        Truncated signed distance in [-1, 1], positive outside; voxel (i, j, k) has its centre
        at ``origin + (i, j, k) * voxel_size``.
    weight : (X, Y, Z) float32
        Accumulated weights; 0 marks unseen voxels (no surface is made next to them).
    color : (X, Y, Z, 3) float32, optional
    min_weight : float
        Vertices whose interpolated weight is at most this are dropped.

    Returns
    -------
    Mesh
        With vertex ``normals``, ``colors`` (when given) and attribute ``weight``.
    """
    from skimage.measure import marching_cubes
    seen = weight > 0
    if not seen.any():
        raise InputError("tsdf: no voxel was observed; check the cameras and bounds")
    vol = np.where(seen, tsdf, 1.0).astype(np.float32)
    if vol.min() >= 0 or vol.max() <= 0:
        raise InputError("tsdf: the volume has no zero crossing (no surface inside the bounds)")
    verts, faces, _, _ = marching_cubes(vol, level=0.0, allow_degenerate=False)
    faces = faces.astype(np.int64)
    lo = np.floor(verts).astype(np.int64)
    hi = np.minimum(np.ceil(verts).astype(np.int64), np.array(vol.shape) - 1)
    frac = np.clip((verts - lo).max(axis=1), 0.0, 1.0)
    wl = weight[lo[:, 0], lo[:, 1], lo[:, 2]]
    wh = weight[hi[:, 0], hi[:, 1], hi[:, 2]]
    keep = np.minimum(wl, wh) > min_weight
    faces, kept = compact(verts, faces, keep)
    vw = ((1 - frac) * wl + frac * wh)[kept]
    cols = None
    if color is not None:
        cl = color[lo[kept, 0], lo[kept, 1], lo[kept, 2]]
        ch = color[hi[kept, 0], hi[kept, 1], hi[kept, 2]]
        f = frac[kept, None]
        cols = np.clip((1 - f) * cl + f * ch, 0.0, 1.0).astype(np.float32)
    V = np.asarray(origin, dtype=np.float64) + verts[kept].astype(np.float64) * voxel_size
    return Mesh(V, faces, cols, vertex_normals(V, faces) if len(faces) else None,
                {"weight": vw.astype(np.float32)})


def tsdf_fuse(depth_maps, cameras=None, colors=None, *, voxel_size=None, resolution=256,
              bounds=None, truncation=None, weighting="angle", max_weight=np.inf,
              return_volume=False, progress=None, cancelled=None):
    """Fuse depth maps into one mesh (Curless and Levoy's volumetric method).

    Parameters
    ----------
    depth_maps : list of DepthMap or of (H_i, W_i) arrays
        Camera-z depth (metres), NaN / <= 0 where missing.
    cameras : list of Camera, optional
        One per depth map when the depth maps are plain arrays.
    colors : list of (H_i, W_i, 3) float arrays, optional
        Colour per pixel (default the DepthMaps' ``colors``).
    voxel_size : float, optional
        Voxel edge (metres); default from ``resolution``.
    resolution : int
        Voxels along the longest side of the bounds (when ``voxel_size`` is not given).
    bounds : ((3,), (3,)), optional
        World box (min, max) to fuse; default the box of all depth points.
    truncation : float, optional
        ``mu`` (metres); default 4 voxels.
    weighting : {"angle", "constant"}
        Per-pixel weight: cosine of the viewing angle on the depth map's surface, or 1.
    max_weight : float
        Cap of the accumulated weight.
    return_volume : bool
        Also return ``(tsdf, weight, origin, voxel_size)``.

    Returns
    -------
    Mesh
        Vertices (metres), outward-facing faces, vertex ``colors`` (if any) and the attribute
        ``weight``; with ``return_volume`` a tuple ``(mesh, volume)``.
    """
    if weighting not in WEIGHTINGS:
        raise InputError(f"tsdf_fuse: weighting {weighting!r} is not one of "
                         f"{', '.join(WEIGHTINGS)}")
    views = _inputs(depth_maps, cameras, colors)
    if bounds is None:
        pts = np.concatenate([cam.backproject(d).reshape(-1, 3) for cam, d, _ in views])
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
    else:
        lo, hi = np.asarray(bounds[0], dtype=np.float64), np.asarray(bounds[1], dtype=np.float64)
    origin, vs, trunc, shape = _grid(lo, hi, voxel_size, resolution, truncation, 4.0)
    has_color = all(c is not None for _, _, c in views)
    check_allocation("TSDF volume", shape, VOXEL_BYTES + (COLOR_BYTES if has_color else 0),
                     "raise voxel_size, lower resolution or give tighter bounds")
    tsdf = np.ones(shape, dtype=np.float32)
    weight = np.zeros(shape, dtype=np.float32)
    color = np.zeros(shape + (3,) if has_color else (1, 1, 1, 3), dtype=np.float32)
    for n, (cam, depth, col) in enumerate(views):
        check_cancelled(cancelled)
        pw = _angle_weights(cam, depth) if weighting == "angle" else np.ones(depth.shape)
        d32 = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
        img = col if has_color else np.zeros((1, 1, 3), np.float32)
        _integrate(tsdf, weight, color, origin, vs, cam.R, cam.t, cam.K,
                   cam.model == "orthographic", d32, pw.astype(np.float32), img, trunc,
                   float(max_weight), 2.0 * trunc)
        report(progress, 0.8 * (n + 1) / len(views), f"integrated depth map {n + 1}/{len(views)}")
    mesh = extract_mesh(tsdf, weight, origin, vs, color if has_color else None)
    report(progress, 1.0, "tsdf mesh extracted")
    if return_volume:
        return mesh, (tsdf, weight, origin, vs)
    return mesh


@numba.njit(cache=True, nogil=True)
def _splat_oriented(tsdf, weight, origin, voxel, pts, nrm, trunc, sigma):
    nx, ny, nz = tsdf.shape
    r = int(np.ceil(trunc / voxel))
    for p in range(pts.shape[0]):
        gi = (pts[p, 0] - origin[0]) / voxel
        gj = (pts[p, 1] - origin[1]) / voxel
        gk = (pts[p, 2] - origin[2]) / voxel
        ci = int(np.round(gi))
        cj = int(np.round(gj))
        ck = int(np.round(gk))
        for i in range(max(ci - r, 0), min(ci + r + 1, nx)):
            dx = origin[0] + i * voxel - pts[p, 0]
            for j in range(max(cj - r, 0), min(cj + r + 1, ny)):
                dy = origin[1] + j * voxel - pts[p, 1]
                for k in range(max(ck - r, 0), min(ck + r + 1, nz)):
                    dz = origin[2] + k * voxel - pts[p, 2]
                    sd = dx * nrm[p, 0] + dy * nrm[p, 1] + dz * nrm[p, 2]
                    if sd > trunc or sd < -trunc:
                        continue
                    tang2 = dx * dx + dy * dy + dz * dz - sd * sd
                    wi = np.exp(-tang2 / (2 * sigma * sigma))
                    if wi < 1e-3:
                        continue
                    w0 = weight[i, j, k]
                    tsdf[i, j, k] = (tsdf[i, j, k] * w0 + sd / trunc * wi) / (w0 + wi)
                    weight[i, j, k] = w0 + wi


def tsdf_from_points(points, normals, *, voxel_size=None, resolution=256, truncation=None,
                     colors=None, min_weight=None, progress=None, cancelled=None):
    """Volumetric fusion of oriented points: each point votes the signed distance ``n . (x - p)``
    into the voxels within ``truncation`` of it, weighted by a Gaussian of the tangential
    distance (so a point speaks for its own patch of surface).

    Parameters
    ----------
    points, normals : (N, 3) arrays
        Points (metres) and outward unit normals.
    voxel_size, resolution, truncation
        As in :func:`tsdf_fuse` (default truncation 3 voxels).
    colors : (N, 3) float in [0, 1], optional
        Point colours, given to the mesh vertices by their nearest point.
    min_weight : float, optional
        Vertices with less accumulated weight are dropped (default 0.05 of the median).

    Returns
    -------
    Mesh
        With attribute ``weight``.
    """
    pts = as_points(points, "tsdf points", min_count=4)
    nrm = as_normals(normals, len(pts), "tsdf point normals")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    origin, vs, trunc, shape = _grid(lo, hi, voxel_size, resolution, truncation, 3.0)
    check_allocation("TSDF volume", shape, 8, "raise voxel_size or lower resolution")
    check_cancelled(cancelled)
    tsdf = np.ones(shape, dtype=np.float32)
    weight = np.zeros(shape, dtype=np.float32)
    _splat_oriented(tsdf, weight, origin, vs, pts, nrm, trunc, 1.5 * vs)
    report(progress, 0.7, "points splatted")
    mw = 0.05 * float(np.median(weight[weight > 0])) if min_weight is None else float(min_weight)
    mesh = extract_mesh(tsdf, weight, origin, vs, None, mw)
    if colors is not None and len(mesh.vertices):
        from ._common import kdtree
        c = np.asarray(colors, dtype=np.float32).reshape(-1, 3)
        mesh.colors = c[kdtree(pts).query(mesh.vertices, workers=-1)[1]]
    report(progress, 1.0, "tsdf mesh extracted")
    return mesh
