"""Shadow scanning after Bouguet and Perona ("3D photography on your desk", ICCV 1998).

A capture of rig ``shadow`` has one camera, a point lamp (``lights``, type point) and one frame
per position of a stick whose shadow sweeps the scene; ``rig_params.reference_planes`` has the
desk (and a back wall). The top and bottom bands of the image must see only reference planes.

1. Shadow time per pixel: with ``I_mid = (I_max + I_min) / 2`` (per pixel, so texture does not
   matter), the time the pixel's intensity falls through ``I_mid`` on its way into the shadow,
   interpolated linearly between frames.
2. Per frame ``t``: in every row of the two bands, the sub-pixel column where the shadow time
   crosses ``t``; its ray meets the reference plane it sees in a point of the shadow edge.
3. The shadow plane of frame ``t``: through the lamp and the edge points (``planes = lamp``),
   or through the edge points on two planes, desk and back wall, without the lamp
   (``planes = two_planes``).
4. Each pixel's ray meets the shadow plane of its shadow time (interpolated between the planes
   of the neighbouring frames).
"""

import numpy as np
from numba import njit, prange

from ..errors import CaptureError, InputError
from ..progress import check_cancelled, report
from ..registry import Param
from .common import OUTPUT_PARAMS, frame_indices, grid_cloud, gray_stack, object_mask
from .geometry import fit_plane, ray_plane, reference_planes

PARAMS = (
    Param("planes", str, "lamp", "shadow plane from the lamp position and the desk edge (lamp), "
          "or from the edges on desk and back wall without the lamp (two_planes)",
          choices=("lamp", "two_planes")),
    Param("min_contrast", float, 0.05, "pixels whose I_max - I_min is below this fraction of "
          "the image's largest are masked (never lit or never shadowed)", min=0.0, max=1.0),
    Param("top_band", float, 0.12, "height of the top reference band (fraction of the image "
          "height) that sees only a reference plane", min=0.01, max=0.5),
    Param("bottom_band", float, 0.12, "height of the bottom reference band", min=0.01, max=0.5),
    Param("plane_degree", int, 3, "the shadow planes over time are smoothed by a polynomial "
          "of this degree fitted to the frames' planes (fills frames without one; the stick "
          "moves steadily); -1 = use each frame's own plane, interpolated across gaps",
          min=-1, max=9),
    Param("max_plane_rms", float, 0.01, "frames whose edge points fit their plane worse than "
          "this (fraction of the object's diagonal) get no plane", min=1e-6, max=1.0),
) + OUTPUT_PARAMS


@njit(cache=True, nogil=True, parallel=True)
def _shadow_time(stack, min_contrast, ts, imin, imax):
    T, H, W = stack.shape
    for y in prange(H):
        for x in range(W):
            lo = stack[0, y, x]
            hi = lo
            kmin = 0
            for k in range(1, T):
                v = stack[k, y, x]
                if v < lo:
                    lo = v
                    kmin = k
                if v > hi:
                    hi = v
            imin[y, x] = lo
            imax[y, x] = hi
            ts[y, x] = np.nan
            if not hi - lo > min_contrast:
                continue
            mid = 0.5 * (hi + lo)
            # walk back from the darkest frame to the last frame still above the middle
            k = kmin
            while k > 0 and stack[k - 1, y, x] < mid:
                k -= 1
            if k == 0:
                continue  # in shadow from the first frame: no entry seen
            a = stack[k - 1, y, x]
            b = stack[k, y, x]
            ts[y, x] = (k - 1) + (a - mid) / (a - b)


def shadow_times(stack, min_contrast=0.0):
    """Per-pixel shadow time.

    Parameters
    ----------
    stack : (T, H, W) float
        Luminance images in time order.
    min_contrast : float
        Pixels with ``I_max - I_min`` not above this (image units) get NaN.

    Returns
    -------
    ts : (H, W) float32
        Frame time (0 .. T-1, fractional) at which the pixel enters the shadow, NaN where none.
    imin, imax : (H, W) float32
    """
    S = np.ascontiguousarray(stack, np.float32)
    if S.ndim != 3 or S.shape[0] < 2:
        raise InputError(f"shadow times need a (T >= 2, H, W) stack, got {S.shape}")
    T, H, W = S.shape
    ts = np.empty((H, W), np.float32)
    imin = np.empty((H, W), np.float32)
    imax = np.empty((H, W), np.float32)
    _shadow_time(S, np.float32(min_contrast), ts, imin, imax)
    return ts, imin, imax


@njit(cache=True, nogil=True)
def _crossings(ts, rows, t, out):
    n = 0
    W = ts.shape[1]
    for y in rows:
        for x in range(W - 1):
            a = ts[y, x]
            b = ts[y, x + 1]
            if not (np.isfinite(a) and np.isfinite(b)) or a == b:
                continue
            if (a - t) * (b - t) <= 0 and abs(a - b) < 4.0:
                if n < out.shape[0]:
                    out[n, 0] = x + (t - a) / (b - a)
                    out[n, 1] = y
                    n += 1
    return n


def edge_pixels(ts, rows, t):
    """(N, 2) sub-pixel (u, v) where the shadow time ``ts`` crosses ``t`` in ``rows``."""
    out = np.empty((len(rows) * 4, 2), np.float64)
    n = _crossings(np.ascontiguousarray(ts, np.float32), np.asarray(rows, np.int64), float(t), out)
    return out[:n]


def nearest_reference(origins, directions, planes):
    """(N, 3) first point of each ray on any of ``planes`` and (N,) index of that plane."""
    best = np.full(len(origins), np.inf)
    which = np.full(len(origins), -1, np.int64)
    pts = np.full((len(origins), 3), np.nan)
    for j, pl in enumerate(planes):
        X = ray_plane(origins, directions, pl)
        dist = np.linalg.norm(X - origins, axis=1)
        better = np.isfinite(dist) & (dist < best)
        best[better], which[better], pts[better] = dist[better], j, X[better]
    return pts, which


def _robust_plane(points, through, max_rms):
    pts = points
    for _ in range(3):
        if len(pts) < (2 if through is not None else 3):
            return None
        pl, rms = fit_plane(pts, through=through)
        r = np.abs(pts @ pl[:3] + pl[3])
        cut = max(3.0 * np.median(r), 1e-9)
        if np.all(r <= cut):
            break
        pts = pts[r <= cut]
    return pl if rms <= max_rms else None


def shadow_planes(capture, cam, ts, params):
    """(T, 4) shadow planes per frame (NaN rows where none) from the band edges."""
    refs = list(reference_planes(capture).values())
    if not refs:
        raise CaptureError("shadow scanning needs the desk plane (rig_params.reference_planes)")
    H = cam.height
    top = np.arange(0, max(1, int(round(params["top_band"] * H))))
    bottom = np.arange(H - max(1, int(round(params["bottom_band"] * H))), H)
    rows = np.concatenate([top, bottom])
    lamp = None
    if params["planes"] == "lamp":
        lamps = [l for l in capture.lights if l.get("type") == "point" and "position" in l]
        if not lamps:
            raise CaptureError("planes=lamp needs a point lamp in the capture's lights; use "
                               "planes=two_planes to work without it")
        lamp = np.asarray(lamps[0]["position"], np.float64)
    diag = capture.diagonal or 1.0
    T = int(np.nanmax(ts)) + 2 if np.isfinite(ts).any() else 0
    planes = np.full((max(T, 1), 4), np.nan)
    for t in range(T):
        uv = edge_pixels(ts, rows, t)
        if len(uv) < 3:
            continue
        o, d = cam.pixel_rays(uv)
        X, which = nearest_reference(o, d, refs)
        ok = which >= 0
        X, which = X[ok], which[ok]
        if lamp is None and len(np.unique(which)) < 2:
            continue
        pl = _robust_plane(X, lamp, params["max_plane_rms"] * diag)
        if pl is not None:
            planes[t] = pl
    return planes


def smooth_planes(planes, degree=3):
    """Planes over time with consistent signs, gaps filled and (``degree`` >= 0) smoothed.

    Parameters
    ----------
    planes : (T, 4) float
        Per-frame planes, NaN rows where none.
    degree : int
        Polynomial degree of a robust least-squares fit of each component over time; -1 only
        fills gaps by linear interpolation.

    Returns
    -------
    (T, 4) float64 unit-normal planes (NaN outside the frames that had planes).
    """
    P = np.array(planes, np.float64)
    ok = np.all(np.isfinite(P), axis=1)
    idx = np.nonzero(ok)[0]
    out = np.full_like(P, np.nan)
    if len(idx) < 2:
        out[ok] = P[ok]
        return out
    for a, b in zip(idx[:-1], idx[1:]):  # consistent orientation along time
        if P[b, :3] @ P[a, :3] < 0:
            P[b] = -P[b]
    t = np.arange(len(P), dtype=np.float64)
    span = slice(idx[0], idx[-1] + 1)
    if degree < 0 or len(idx) <= degree + 1:
        for k in range(4):
            out[span, k] = np.interp(t[span], idx, P[idx, k])
    else:
        use = idx
        tc = (t - t[idx].mean()) / max(1.0, np.ptp(t[idx]))
        for _ in range(3):
            coef = [np.polyfit(tc[use], P[use, k], degree) for k in range(4)]
            fit = np.stack([np.polyval(c, tc[idx]) for c in coef], axis=1)
            res = np.linalg.norm(fit - P[idx], axis=1)
            mad = np.median(res) * 1.4826 + 1e-12
            new = idx[res <= 3.0 * mad]
            if len(new) <= degree + 1 or np.array_equal(new, use):
                break
            use = new
        for k in range(4):
            out[span, k] = np.polyval(coef[k], tc[span])
    out /= np.linalg.norm(out[:, :3], axis=1, keepdims=True)
    return out


def run_shadow_scan(capture, params, progress=None, cancelled=None):
    """Method ``shadow_scan``: PointCloud (with normals) of the pixels the shadow swept."""
    cam = capture.camera()
    idx = frame_indices(capture, cam.name)
    idx = sorted(idx, key=lambda i: capture.frames[i].get("step", i))
    stack = gray_stack(capture, idx)
    check_cancelled(cancelled)
    rng = float(np.max(stack.max(axis=0) - stack.min(axis=0)))
    ts, imin, imax = shadow_times(stack, params["min_contrast"] * rng)
    report(progress, 0.3, "shadow times")
    raw = shadow_planes(capture, cam, ts, params)
    planes = smooth_planes(raw, params.get("plane_degree", 3))
    report(progress, 0.7, "shadow planes")
    # plane of each pixel's shadow time: interpolate the neighbouring frames' planes
    valid = np.isfinite(ts)
    t0 = np.where(valid, np.floor(ts), 0).astype(np.int64)
    t0 = np.clip(t0, 0, len(planes) - 2) if len(planes) > 1 else t0 * 0
    f = np.where(valid, ts - t0, 0.0)[..., None]
    p0, p1 = planes[t0], planes[np.minimum(t0 + 1, len(planes) - 1)]
    flip = np.sum(p0[..., :3] * p1[..., :3], axis=-1) < 0
    p1 = np.where(flip[..., None], -p1, p1)
    pl = (1 - f) * p0 + f * p1
    pl /= np.linalg.norm(pl[..., :3], axis=-1, keepdims=True)
    valid &= np.all(np.isfinite(pl), axis=-1)
    mask = object_mask(capture, cam, params.get("use_mask", True))
    if mask is not None:
        valid &= mask
    o, d = cam.pixel_rays()
    sel = valid.ravel()
    pts = np.full((cam.height * cam.width, 3), np.nan)
    if sel.any():
        pts[sel] = ray_plane(o[sel], d[sel], pl.reshape(-1, 4)[sel])
    pts = pts.reshape(cam.height, cam.width, 3)
    report(progress, 0.9, "triangulated")
    return grid_cloud(capture, cam, pts, valid, imax, params,
                      extras={"shadow_time": ts, "planes": planes, "frame_planes": raw,
                              "method": "shadow_scan"})
