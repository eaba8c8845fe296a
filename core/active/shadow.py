"""Shadow scanning after Bouguet and Perona ("3D photography on your desk", ICCV 1998).

A capture of rig ``shadow`` has one camera, a point lamp (``lights``, type point) and one frame
per position of a stick whose shadow sweeps the scene; ``rig_params.reference_planes`` has the
desk (and a back wall). The top and bottom bands of the image must see only reference planes.

1. Shadow time per pixel: with ``I_mid = (I_max + I_min) / 2`` (per pixel, so texture does not
   matter), the time the pixel's intensity falls through ``I_mid`` on its way into the shadow,
   interpolated linearly between frames (or, ``ramp_fit``, crossing a line fitted to the
   entry ramp's frames). ``I_max`` is the lit level of the ``local_frames`` frames before the
   entry: the light the desk and wall reflect onto the object fades while the shadow crosses
   them first, so the sequence's maximum can be older and brighter.
   Pixels the lamp does not light directly (attached shadow; their intensity only follows the
   indirect light of the desk) have a small ``I_max - I_min`` relative to ``I_max`` and are
   masked (``min_relative_contrast``), as are pixels of low absolute contrast and pixels whose
   entry takes far longer than the median pixel's (``max_entry_factor``: they straddle an
   occluding contour and see the object and the background enter the shadow at two times).
2. Per frame ``t`` and reference plane: the band pixels seeing that plane, at their points on
   it, with shadow times within ``edge_window`` frames of ``t``; a least-squares linear model
   of the shadow time over the plane's 2D coordinates (one robust re-fit) gives the shadow
   edge line as its level set at ``t`` (hundreds of pixels per line rather than one crossing
   per row, so the line is not at the mercy of a few noisy crossings).
3. The shadow plane of frame ``t``: through the lamp and the edge lines (``planes = lamp``),
   or through the edge lines on two planes, desk and back wall, without the lamp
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
from .geometry import fit_plane, plane_basis, ray_plane, reference_planes

PARAMS = (
    Param("planes", str, "lamp", "shadow plane from the lamp position and the desk edge (lamp), "
          "or from the edges on desk and back wall without the lamp (two_planes)",
          choices=("lamp", "two_planes")),
    Param("min_contrast", float, 0.1, "pixels whose I_max - I_min is below this fraction of "
          "the image's largest are masked (never lit or never shadowed)", min=0.0, max=1.0),
    Param("min_relative_contrast", float, 0.35, "pixels whose (I_max - I_min) / I_max is below "
          "this are masked: the lamp does not light them directly (attached shadow), so their "
          "intensity follows the shadow's passage elsewhere (independent of albedo)",
          min=0.0, max=1.0),
    Param("ramp_fit", float, 0.3, "shadow time from a line fitted to the entry ramp's frames "
          "within this fraction of I_max - I_min of the middle (noise averaged over the "
          "penumbra; needs a soft shadow a few frames wide); 0 = interpolate between the two "
          "frames around the crossing", min=0.0, max=0.5),
    Param("max_entry_factor", float, 2.0, "pixels whose entry into the shadow (from 90 % to "
          "10 % of their contrast) takes more than this many times the median pixel's frames "
          "are masked: they straddle an occluding contour and see two entries; 0 = keep all",
          min=0.0, max=100.0),
    Param("local_frames", int, 8, "I_max of the middle is the brightest of this many frames "
          "before the entry (the lit level then: the light the desk and wall reflect fades as "
          "the shadow crosses them first); 0 = of the whole sequence (Bouguet-Perona)",
          min=0, max=10000),
    Param("edge_window", float, 2.0, "band pixels whose shadow time is within this many frames "
          "of a frame's time fit that frame's edge lines", min=0.5, max=50.0),
    Param("top_band", float, 0.12, "height of the top reference band (fraction of the image "
          "height) that sees only a reference plane", min=0.01, max=0.5),
    Param("bottom_band", float, 0.12, "height of the bottom reference band", min=0.01, max=0.5),
    Param("plane_degree", int, 2, "the shadow planes over time are smoothed by a local "
          "polynomial of this degree (the stick moves steadily; fills frames without a "
          "plane); -1 = use each frame's own plane, interpolated across gaps", min=-1, max=5),
    Param("plane_window", float, 8.0, "half-width of that local fit (frames)", min=1.0,
          max=1000.0),
    Param("max_plane_rms", float, 0.01, "frames whose edge points fit their plane worse than "
          "this (fraction of the object's diagonal) get no plane", min=1e-6, max=1.0),
) + OUTPUT_PARAMS


@njit(cache=True, nogil=True, parallel=True)
def _shadow_time(stack, min_contrast, min_relative, ramp, local, ts, imin, imax, width):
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
            width[y, x] = 0
            if not (hi - lo > min_contrast and hi - lo >= min_relative * hi):
                continue
            mid = 0.5 * (hi + lo)
            # walk back from the darkest frame to the last frame still above the middle
            k = kmin
            while k > 0 and stack[k - 1, y, x] < mid:
                k -= 1
            if k == 0:
                continue  # in shadow from the first frame: no entry seen
            if local > 0:
                # the lit level just before the entry: the indirect light of the desk and
                # wall fades as the shadow crosses them, so the global maximum may be frames
                # older and brighter, and its middle too high
                hl = stack[k - 1, y, x]
                for j in range(max(0, k - local), k):
                    hl = max(hl, stack[j, y, x])
                if hl < hi:
                    hi = hl
                    mid = 0.5 * (hi + lo)
                    k = kmin
                    while k > 0 and stack[k - 1, y, x] < mid:
                        k -= 1
                    if k == 0:
                        continue
            a = stack[k - 1, y, x]
            b = stack[k, y, x]
            t2 = (k - 1) + (a - mid) / (a - b)
            ts[y, x] = t2
            # frames the entry takes from 90 % down to 10 % of the contrast: a pixel that
            # straddles an occluding contour sees two entries (object and background) and
            # takes much longer than its neighbours
            hi9 = lo + 0.9 * (hi - lo)
            lo1 = lo + 0.1 * (hi - lo)
            a9 = k - 1
            while a9 > 0 and stack[a9, y, x] < hi9:
                a9 -= 1
            b1 = k
            while b1 < T - 1 and stack[b1, y, x] > lo1:
                b1 += 1
            width[y, x] = b1 - a9
            if ramp <= 0.0:
                continue
            # the samples of the entry ramp within ramp * (hi - lo) of the middle: a line
            # through them crosses the middle with the render noise averaged over the penumbra
            top = mid + ramp * (hi - lo)
            bot = mid - ramp * (hi - lo)
            k0 = k - 1
            while k0 > 0 and stack[k0 - 1, y, x] < top and stack[k0 - 1, y, x] >= mid:
                k0 -= 1
            k1 = k
            while k1 < T - 1 and stack[k1 + 1, y, x] > bot and stack[k1 + 1, y, x] < mid:
                k1 += 1
            n = k1 - k0 + 1
            if n < 3:
                continue
            st = 0.0
            si = 0.0
            stt = 0.0
            sti = 0.0
            for j in range(k0, k1 + 1):
                v = stack[j, y, x]
                st += j
                si += v
                stt += j * j
                sti += j * v
            den = n * stt - st * st
            slope = (n * sti - st * si) / den
            if slope < 0.0:
                tl = (mid - (si - slope * st) / n) / slope
                if k - 1.5 <= tl <= k + 0.5:
                    ts[y, x] = tl


def shadow_times(stack, min_contrast=0.0, min_relative_contrast=0.0, ramp_fit=0.0,
                 max_entry_factor=0.0, local_frames=0):
    """Per-pixel shadow time.

    Parameters
    ----------
    stack : (T, H, W) float
        Luminance images in time order.
    min_contrast : float
        Pixels with ``I_max - I_min`` not above this (image units) get NaN.
    min_relative_contrast : float
        Pixels with ``(I_max - I_min) / I_max`` below this get NaN (not lit directly).
    ramp_fit : float
        0: interpolate linearly between the two frames around the crossing of ``I_mid``. > 0:
        fit a line to the entry ramp's samples within ``ramp_fit * (I_max - I_min)`` of
        ``I_mid`` (with at least three of them) and cross it with ``I_mid``.
    max_entry_factor : float
        > 0: pixels whose entry (from 90 % down to 10 % of their contrast) takes more than
        this many times the median pixel's frames get NaN: they straddle an occluding contour
        and see the shadow enter twice.
    local_frames : int
        > 0: ``I_max`` of the middle is the largest of the ``local_frames`` frames before the
        entry (the lit level then), not of the whole sequence.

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
    width = np.zeros((H, W), np.int32)
    _shadow_time(S, np.float32(min_contrast), np.float32(min_relative_contrast),
                 np.float32(ramp_fit), int(local_frames), ts, imin, imax, width)
    if max_entry_factor > 0:
        ok = np.isfinite(ts)
        if ok.any():
            limit = max_entry_factor * max(float(np.median(width[ok])), 1.0)
            ts[ok & (width > limit)] = np.nan
    return ts, imin, imax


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


def edge_line(coords, times, t, min_pixels=8):
    """The shadow edge at time ``t`` on a reference plane from the band pixels' shadow times.

    Parameters
    ----------
    coords : (N, 2) float
        The pixels' points in the plane's 2D coordinates (metres).
    times : (N,) float
        Their shadow times (frames), all near ``t``.
    t : float
    min_pixels : int

    Returns
    -------
    (M, 2) float64 points on the line ``ts(a, b) = t`` of the fitted linear model (the pixels
    moved along the time gradient onto it), or None when too few pixels or no gradient.
    """
    if len(times) < min_pixels:
        return None
    A = np.column_stack([np.ones(len(times)), coords])
    keep = np.ones(len(times), bool)
    for _ in range(2):
        coef = np.linalg.lstsq(A[keep], times[keep], rcond=None)[0]
        res = np.abs(A @ coef - times)
        cut = max(3.0 * 1.4826 * np.median(res[keep]), 1e-6)
        new = res <= cut
        if new.sum() < min_pixels or np.array_equal(new, keep):
            break
        keep = new
    g = coef[1:]
    gg = float(g @ g)
    if not gg > 0 or not np.isfinite(gg):
        return None
    q = coords[keep]
    return q - ((q @ g + coef[0] - t) / gg)[:, None] * g[None, :]


def shadow_planes(capture, cam, ts, params):
    """(T, 4) shadow planes per frame (NaN rows where none) from the edge lines in the bands."""
    refs = list(reference_planes(capture).values())
    if not refs:
        raise CaptureError("shadow scanning needs the desk plane (rig_params.reference_planes)")
    H, W = ts.shape
    top = max(1, int(round(params["top_band"] * H)))
    bottom = max(1, int(round(params["bottom_band"] * H)))
    band = np.zeros((H, W), bool)
    band[:top] = True
    band[H - bottom:] = True
    band &= np.isfinite(ts)
    lamp = None
    if params["planes"] == "lamp":
        lamps = [l for l in capture.lights if l.get("type") == "point" and "position" in l]
        if not lamps:
            raise CaptureError("planes=lamp needs a point lamp in the capture's lights; use "
                               "planes=two_planes to work without it")
        lamp = np.asarray(lamps[0]["position"], np.float64)
    diag = capture.diagonal or 1.0
    if lamp is not None and np.linalg.norm(lamp - cam.center) <= 1e-6 * diag:
        # every plane through the lamp contains each ray it would cut: nothing to intersect
        raise InputError(f"planes=lamp: the lamp {lamps[0].get('name', '')!r} is at the "
                         f"camera {cam.name!r} centre {np.round(cam.center, 6).tolist()}: its "
                         "shadow planes pass through the camera, so no pixel can be "
                         "triangulated; move the lamp away from the camera or use "
                         "planes=two_planes")
    T = int(np.nanmax(ts)) + 2 if np.isfinite(ts).any() else 0
    planes = np.full((max(T, 1), 4), np.nan)
    vs, us = np.nonzero(band)
    if len(us) == 0:
        return planes
    o, d = cam.pixel_rays(np.stack([us, vs], axis=1).astype(np.float64))
    X, which = nearest_reference(o, d, refs)
    times = ts[vs, us].astype(np.float64)
    per_plane = []
    for j, pl in enumerate(refs):
        on = which == j
        if on.sum() < 8:
            continue
        origin, e1, e2 = plane_basis(pl)
        Q = np.stack([(X[on] - origin) @ e1, (X[on] - origin) @ e2], axis=1)
        order = np.argsort(times[on])
        rows = vs[on][order]
        per_plane.append((origin, e1, e2, Q[order], times[on][order], rows,
                          max(3, len(np.unique(rows)) // 2)))
    win = params.get("edge_window", 2.0)
    for t in range(T):
        lines = []
        for origin, e1, e2, Q, tj, rows, min_rows in per_plane:
            a, b = np.searchsorted(tj, [t - win, t + win])
            # a line seen over a few rows only (leaving the image at a side) fixes the
            # plane badly, above all without the lamp
            if len(np.unique(rows[a:b])) < min_rows:
                continue
            q = edge_line(Q[a:b], tj[a:b], t)
            if q is not None:
                lines.append(origin + q[:, :1] * e1 + q[:, 1:] * e2)
        if not lines or (lamp is None and len(lines) < 2):
            continue
        pl = _robust_plane(np.concatenate(lines), lamp, params["max_plane_rms"] * diag)
        if pl is not None:
            planes[t] = pl
    return planes


def _local_fit(t, use, P, degree, window):
    """Planes at times ``t`` from a tricube-weighted polynomial of ``degree`` fitted to the
    planes ``P[use]`` within ``window`` frames (at least ``degree + 2`` nearest)."""
    out = np.empty((len(t), P.shape[1]))
    need = degree + 2
    for i, tau in enumerate(t):
        dist = np.abs(use - tau)
        near = dist <= window
        if near.sum() < need:
            near = dist <= np.sort(dist)[min(need, len(dist)) - 1]
        h = max(window, float(dist[near].max())) + 1.0
        w = (1.0 - (dist[near] / h) ** 3) ** 3
        coef = np.polyfit(use[near] - tau, P[use[near]], degree, w=np.sqrt(w))
        out[i] = coef[-1]
    return out


def smooth_planes(planes, degree=2, window=8.0):
    """Planes over time with consistent signs, gaps filled and (``degree`` >= 0) smoothed.

    Parameters
    ----------
    planes : (T, 4) float
        Per-frame planes, NaN rows where none.
    degree : int
        Degree of a local, tricube-weighted polynomial fit of each component over the frames
        within ``window`` of each frame (one robust re-fit without the outlying frames); -1
        only fills gaps by linear interpolation.
    window : float
        Half-width of the local fit (frames).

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
    if degree < 0 or len(idx) <= degree + 2:
        for k in range(4):
            out[span, k] = np.interp(t[span], idx, P[idx, k])
    else:
        use = idx
        for _ in range(3):
            fit = _local_fit(t[idx], use, P, degree, window)
            res = np.linalg.norm(fit - P[idx], axis=1)
            mad = np.median(res) * 1.4826 + 1e-12
            new = idx[res <= 3.0 * mad]
            if len(new) <= degree + 2 or np.array_equal(new, use):
                break
            use = new
        out[span] = _local_fit(t[span], use, P, degree, window)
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
    ts, imin, imax = shadow_times(stack, params["min_contrast"] * rng,
                                  params.get("min_relative_contrast", 0.0),
                                  params.get("ramp_fit", 0.0),
                                  params.get("max_entry_factor", 0.0),
                                  params.get("local_frames", 0))
    report(progress, 0.3, "shadow times")
    raw = shadow_planes(capture, cam, ts, params)
    planes = smooth_planes(raw, params.get("plane_degree", 2), params.get("plane_window", 8.0))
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
