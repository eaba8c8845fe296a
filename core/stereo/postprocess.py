"""Steps shared by the stereo methods: winner-take-all, sub-pixel refinement, left-right
consistency check, occlusion filling, median filter, and saving the disparity-space image.

Disparities are float32 (H, W) in pixels (x_left - x_right), NaN where there is no estimate.
"""

import numpy as np
from numba import njit, prange

from ..errors import InputError


@njit(cache=True, nogil=True, parallel=True)
def _wta(vol, dmin, subpixel, disp, cost):
    H, W, D = vol.shape
    for y in prange(H):
        for x in range(W):
            bk = 0
            bc = vol[y, x, 0]
            for k in range(1, D):
                if vol[y, x, k] < bc:
                    bc = vol[y, x, k]
                    bk = k
            d = np.float32(dmin + bk)
            if subpixel and 0 < bk < D - 1:
                cm = vol[y, x, bk - 1]
                cp = vol[y, x, bk + 1]
                den = cm - 2.0 * bc + cp
                if den > 1e-12:
                    off = 0.5 * (cm - cp) / den
                    d += np.float32(min(0.5, max(-0.5, off)))
            disp[y, x] = d
            cost[y, x] = bc


def winner_take_all(volume, min_disparity=0, subpixel=True):
    """Best disparity of each pixel of a cost volume.

    Parameters
    ----------
    volume : (H, W, D) float32
        Cost of disparity ``min_disparity + k`` at each left pixel (lower is better).
    subpixel : bool
        Refine by the vertex of the parabola through the best cost and its neighbours.

    Returns
    -------
    disp : (H, W) float32
        Disparity in pixels.
    cost : (H, W) float32
        The winning cost.
    """
    vol = np.ascontiguousarray(volume, dtype=np.float32)
    if vol.ndim != 3 or vol.shape[2] < 1:
        raise InputError(f"a cost volume must have shape (H, W, D), got {vol.shape}")
    disp = np.empty(vol.shape[:2], np.float32)
    cost = np.empty(vol.shape[:2], np.float32)
    _wta(vol, int(min_disparity), bool(subpixel), disp, cost)
    return disp, cost


@njit(cache=True, nogil=True, parallel=True)
def _subpixel(vol, disp, dmin, out):
    H, W, D = vol.shape
    for y in prange(H):
        for x in range(W):
            d = disp[y, x]
            out[y, x] = d
            if not np.isfinite(d):
                continue
            k = int(np.floor(d - dmin + 0.5))
            if 0 < k < D - 1:
                cm, c0, cp = vol[y, x, k - 1], vol[y, x, k], vol[y, x, k + 1]
                den = cm - 2.0 * c0 + cp
                if den > 1e-12:
                    off = 0.5 * (cm - cp) / den
                    out[y, x] = np.float32(dmin + k + min(0.5, max(-0.5, off)))


def subpixel_refine(volume, disparity, min_disparity=0):
    """Parabola (quadratic) sub-pixel refinement of integer disparities on a cost volume.

    Parameters
    ----------
    volume : (H, W, D) float32
    disparity : (H, W) float
        Disparities (rounded to the nearest label before the fit); NaN stays NaN.

    Returns
    -------
    (H, W) float32, each disparity moved by at most half a pixel.
    """
    vol = np.ascontiguousarray(volume, dtype=np.float32)
    disp = np.ascontiguousarray(disparity, dtype=np.float32)
    out = np.empty_like(disp)
    _subpixel(vol, disp, int(min_disparity), out)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _right_wta(vol, dmin, out):
    H, W, D = vol.shape
    for y in prange(H):
        best = np.full(W, np.inf, np.float32)
        for xr in range(W):
            out[y, xr] = np.nan
        for x in range(W):
            for k in range(D):
                xr = x - dmin - k
                if 0 <= xr < W and vol[y, x, k] < best[xr]:
                    best[xr] = vol[y, x, k]
                    out[y, xr] = np.float32(dmin + k)


def right_disparity(volume, min_disparity=0):
    """(H, W) float32 winner-take-all disparity of the right view from the left cost volume:
    right pixel xr takes the best of the left pixels xr + d (NaN where none is in the image)."""
    vol = np.ascontiguousarray(volume, dtype=np.float32)
    out = np.empty(vol.shape[:2], np.float32)
    _right_wta(vol, int(min_disparity), out)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _lr(dl, dr, tol, out):
    H, W = dl.shape
    for y in prange(H):
        for x in range(W):
            d = dl[y, x]
            out[y, x] = np.nan
            if not np.isfinite(d):
                continue
            xr = int(np.floor(x - d + 0.5))
            if 0 <= xr < W:
                e = dr[y, xr]
                if np.isfinite(e) and abs(e - d) <= tol:
                    out[y, x] = d


def lr_check(disp_left, disp_right, tolerance=1.0):
    """Left-right consistency check.

    Parameters
    ----------
    disp_left : (H, W) float
        Disparity of the left view (x_left - x_right).
    disp_right : (H, W) float
        Disparity of the right view, same sign convention (the right pixel xr matches xr + d).
    tolerance : float
        Largest accepted |d_left(x) - d_right(x - d_left(x))| in pixels.

    Returns
    -------
    (H, W) float32: ``disp_left`` with NaN where the two views disagree (occlusions,
    mismatches).
    """
    dl = np.ascontiguousarray(disp_left, dtype=np.float32)
    dr = np.ascontiguousarray(disp_right, dtype=np.float32)
    if dl.shape != dr.shape:
        raise InputError(f"left and right disparities differ in shape: {dl.shape} vs {dr.shape}")
    out = np.empty_like(dl)
    _lr(dl, dr, np.float32(tolerance), out)
    return out


@njit(cache=True, nogil=True)
def fill_row(src, mode, out, left, dist_l):
    """Fill the NaN entries of one scanline ``src`` into ``out`` (see
    :func:`fill_occlusions`; ``mode`` 0 background, 1 nearest); ``left`` (float32) and
    ``dist_l`` (int64) are scratch arrays of the row's length."""
    W = src.shape[0]
    # nearest valid to the left and to the right of each pixel
    last = np.float32(np.nan)
    lx = -1
    for x in range(W):
        if np.isfinite(src[x]):
            last = src[x]
            lx = x
        left[x] = last
        dist_l[x] = x - lx if lx >= 0 else W + 1
    nxt = np.float32(np.nan)
    rx = -1
    for x in range(W - 1, -1, -1):
        v = src[x]
        if np.isfinite(v):
            out[x] = v
            nxt = v
            rx = x
            continue
        a = left[x]
        b = nxt
        if not np.isfinite(a):
            out[x] = b
        elif not np.isfinite(b):
            out[x] = a
        elif mode == 0:  # background: the smaller disparity (the farther surface)
            out[x] = a if a < b else b
        else:            # nearest
            out[x] = a if dist_l[x] <= rx - x else b


@njit(cache=True, nogil=True, parallel=True)
def _fill(disp, mode, out):
    H, W = disp.shape
    for y in prange(H):
        fill_row(disp[y], mode, out[y], np.empty(W, np.float32), np.empty(W, np.int64))


def fill_occlusions(disp, mode="background"):
    """Fill NaN pixels from valid neighbours on the same scanline.

    Parameters
    ----------
    disp : (H, W) float
    mode : str
        ``"background"``: the smaller of the nearest valid disparities to the left and right
        (occluded pixels belong to the farther surface); ``"nearest"``: the closer of the two
        neighbours.

    Returns
    -------
    (H, W) float32; rows without any valid pixel stay NaN.
    """
    if mode not in ("background", "nearest"):
        raise InputError(f"fill mode must be 'background' or 'nearest', got {mode!r}")
    d = np.ascontiguousarray(disp, dtype=np.float32)
    if np.isfinite(d).all():        # nothing to fill (e.g. no left-right check): one copy
        return d.copy()
    out = np.empty_like(d)
    _fill(d, 0 if mode == "background" else 1, out)
    return out


def _sorting_network(n):
    """Comparator pairs (i, j), i < j, of Batcher's odd-even merge sort of n inputs (a power
    of two): after ``a[i], a[j] = min, max`` for each pair in order, ``a`` is sorted."""
    pairs = []
    p = 1
    while p < n:
        k = p
        while k >= 1:
            for j in range(k % p, n - k, 2 * k):
                for i in range(min(k, n - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return np.array(pairs, np.int64).reshape(-1, 2)


#: Windows up to this size take the sorting network (larger ones sort per pixel).
_NETWORK_SIZE = 7
_NETWORKS = {}


def _network(size):
    n = 1
    while n < size * size:
        n *= 2
    if n not in _NETWORKS:
        _NETWORKS[n] = _sorting_network(n)
    return _NETWORKS[n]


@njit(cache=True, nogil=True, parallel=True)
def _median(d, r, net, out):
    """Median of the finite values in each (2r+1)^2 window. Pixels whose window is whole and
    finite go through the sorting network ``net`` (vectorised across the row: one min and
    one max per comparator for all pixels at once); the others (borders, windows with NaN)
    insertion-sort their finite values."""
    H, W = d.shape
    k = 2 * r + 1
    n = k * k
    npad = 1
    while npad < n:
        npad *= 2
    use_net = net.shape[0] > 0
    for y in prange(H):
        buf = np.empty(n, np.float32)
        full = np.zeros(W, np.bool_)
        if use_net and r <= y < H - r and W > 2 * r:
            v = np.empty((npad, W), np.float32)
            m = W - 2 * r
            ok = full[r:W - r]
            ok[:] = True
            for i in range(n):
                src = d[y + i // k - r, i % k:i % k + m]
                dst = v[i, r:W - r]
                for x in range(m):
                    e = src[x]
                    dst[x] = e
                    ok[x] &= np.isfinite(e)
            for i in range(n, npad):
                v[i, :] = np.inf
            for c in range(net.shape[0]):
                # slices and loops from 0 (a runtime loop start keeps numba's negative-index
                # wraparound in the loop, which stops it vectorising)
                a = v[net[c, 0], r:W - r]
                b = v[net[c, 1], r:W - r]
                for x in range(m):
                    p = a[x]
                    q = b[x]
                    a[x] = p if p < q else q
                    b[x] = q if p < q else p
            out[y, r:W - r] = v[n // 2, r:W - r]
        for x in range(W):
            if full[x]:
                continue
            if not np.isfinite(d[y, x]):
                out[y, x] = d[y, x]
                continue
            # insertion sort of the valid window values (at most (2r+1)^2, no allocation)
            cnt = 0
            for yy in range(max(0, y - r), min(H, y + r + 1)):
                for xx in range(max(0, x - r), min(W, x + r + 1)):
                    e = d[yy, xx]
                    if np.isfinite(e):
                        i = cnt
                        while i > 0 and buf[i - 1] > e:
                            buf[i] = buf[i - 1]
                            i -= 1
                        buf[i] = e
                        cnt += 1
            out[y, x] = buf[cnt // 2] if cnt % 2 == 1 else (np.float32(0.5) *
                                                            (buf[cnt // 2 - 1] + buf[cnt // 2]))


def median_filter(disp, size=3):
    """Median of the valid disparities in a ``size`` x ``size`` window (NaN pixels stay NaN).

    Parameters
    ----------
    disp : (H, W) float
    size : int
        Odd window size; 1 returns a copy.
    """
    size = int(size)
    d = np.ascontiguousarray(disp, dtype=np.float32)
    if size <= 1:
        return d.copy()
    if size % 2 == 0:
        raise InputError(f"median filter size must be odd, got {size}")
    out = np.empty_like(d)
    net = _network(size) if size <= _NETWORK_SIZE else np.zeros((0, 2), np.int64)
    _median(d, size // 2, net, out)
    return out


def save_dsi(path, volume, min_disparity=0):
    """Save a disparity-space image (H, W, D) float32 as a compressed NPZ (no pickle).

    The file holds ``dsi`` (H, W, D) and ``min_disparity``; ``dsi_slice`` gives a displayable
    (H, D) or (H, W) slice.
    """
    import io
    from ..io.atomic import atomic_write_bytes
    buf = io.BytesIO()
    np.savez_compressed(buf, dsi=np.asarray(volume, np.float32),
                        min_disparity=np.int64(min_disparity))
    atomic_write_bytes(path, buf.getvalue())


def load_dsi(path):
    """Read a DSI written by :func:`save_dsi`: returns (volume, min_disparity)."""
    with np.load(path, allow_pickle=False) as z:
        return z["dsi"], int(z["min_disparity"])


def dsi_slice(volume, row=None, disparity_index=None):
    """A displayable slice of a DSI, scaled to [0, 1].

    ``row`` given: the (W, D) x-disparity slice of that scanline (transposed to (D, W), so it
    reads like the classic DSI picture); ``disparity_index`` given: the (H, W) cost image of
    that label.
    """
    vol = np.asarray(volume, np.float32)
    if row is not None:
        s = vol[int(row)].T
    elif disparity_index is not None:
        s = vol[:, :, int(disparity_index)]
    else:
        raise InputError("dsi_slice needs row or disparity_index")
    lo, hi = float(np.min(s)), float(np.max(s))
    return ((s - lo) / (hi - lo if hi > lo else 1.0)).astype(np.float32)
