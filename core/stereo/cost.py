"""Matching costs and their aggregation into a disparity-space image (DSI).

Public API
----------
:func:`cost_volume` ``(left, right, min_disparity, max_disparity, cost="ssd", window=9, ...)``
returns the aggregated cost volume ``C[y, x, k]`` (float32, shape (H, W, D)) of matching the left
pixel (x, y) with the right pixel (x - d, y), d = ``min_disparity + k``; lower is better.

Costs (``cost=``):

``ssd``        sum of squared differences over the window (channels summed)
``sad``        sum of absolute differences
``ncc``        1 - zero-mean normalised cross-correlation of the window (all channels as one
               vector), in [0, 2]; invariant to gain and offset of the right image
``census``     Hamming distance of census transforms (``census_window``, default 7x7), box-summed
               over the window; invariant to any monotonic change of brightness
``ad_census``  Mei et al. 2011: ``1 - exp(-AD / lambda_ad) + 1 - exp(-H / lambda_census)``
               per pixel, box-summed

Aggregation (``aggregation=``): ``box`` (running sums, the default), ``gaussian`` (a
Gaussian-weighted window of standard deviation ``sigma``, by three passes of running box
sums), ``shifted`` (shifted windows: the best of all the ``window``-sized boxes that contain
the pixel, by a van Herk / Gil-Werman min filter of the box costs). Box costs are divided by the
number of samples, so values do not depend on the window size.

The cost per pixel and disparity does not depend on the window size for any of them: box sums
are kept as running column sums per strip of rows and running row sums per disparity.
Right pixels left of the image (x - d < 0) repeat the first column; windows at the image
border repeat the edge costs.
"""

import numpy as np
import numba
from numba import njit, prange

from ..errors import InputError
from ..memory import check_allocation

COSTS = ("ssd", "sad", "ncc", "census", "ad_census")
AGGREGATIONS = ("box", "gaussian", "shifted")

_KIND = {"ssd": 0, "sad": 1, "ncc": 2, "census": 3, "ad_census": 4}

#: fast-math flags of the inner loops (no NaN / inf in costs; lets LLVM vectorise min and sums)
_FM = {"nnan", "nsz", "arcp", "contract", "afn", "reassoc"}

#: Variance floor per sample of the NCC windows ((1/255)^2: 8-bit quantisation noise).
_NCC_NOISE = np.float32((1.0 / 255) ** 2)


# --------------------------------------------------------------------------------------------
# per-pixel costs
# --------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, inline="always")
def _clampi(i, n):
    if i < 0:
        return 0
    if i >= n:
        return n - 1
    return i


@njit(cache=True, nogil=True, inline="always")
def _popcount64(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@njit(cache=True, nogil=True, fastmath=_FM)
def _cost_col(kind, Lp, Rv, CL, CRv, yy, x, base, D, lam_ad, lam_c, e):
    """e[k] = per-pixel cost of left (x, yy) against right x - dmin - k (k = 0..D-1).

    ``Rv`` / ``CRv`` are the right image / census codes padded and reversed along x, so that
    label k reads index ``base + k`` (unit stride, no clamping in the inner loop).
    """
    C = Lp.shape[0]
    if kind == 0:
        for k in range(D):
            e[k] = 0.0
        for c in range(C):
            lv = Lp[c, yy, x]
            rr = Rv[c, yy, base:base + D]
            for k in range(D):
                t = lv - rr[k]
                e[k] += t * t
    elif kind == 1 or kind == 4:
        for k in range(D):
            e[k] = 0.0
        for c in range(C):
            lv = Lp[c, yy, x]
            rr = Rv[c, yy, base:base + D]
            for k in range(D):
                e[k] += abs(lv - rr[k])
        if kind == 4:
            cl = CL[yy, x]
            cr = CRv[yy, base:base + D]
            s_ad = np.float32(1.0) / (np.float32(C) * lam_ad)
            s_c = np.float32(1.0) / lam_c
            for k in range(D):
                h = np.float32(_popcount64(cl ^ cr[k]))
                e[k] = np.float32(2.0) - np.exp(-e[k] * s_ad) - np.exp(-h * s_c)
    elif kind == 2:
        for k in range(D):
            e[k] = 0.0
        for c in range(C):
            lv = Lp[c, yy, x]
            rr = Rv[c, yy, base:base + D]
            for k in range(D):
                e[k] += lv * rr[k]
    else:
        cl = CL[yy, x]
        cr = CRv[yy, base:base + D]
        for k in range(D):
            e[k] = np.float32(_popcount64(cl ^ cr[k]))


@njit(cache=True, nogil=True, fastmath=_FM)
def _add_col(kind, Lp, Rv, CL, CRv, yy, x, base, D, lam_ad, lam_c, e, colsum):
    _cost_col(kind, Lp, Rv, CL, CRv, yy, x, base, D, lam_ad, lam_c, e)
    cs = colsum[x]
    for k in range(D):
        cs[k] += e[k]


@njit(cache=True, nogil=True, fastmath=_FM)
def _update_col(kind, Lp, Rv, CL, CRv, ya, yb, x, base, D, lam_ad, lam_c, e, f, colsum):
    if kind <= 1 and Lp.shape[0] == 1:
        # fused fast path (gray SSD / SAD): one pass, no temporaries
        la = Lp[0, ya, x]
        lb = Lp[0, yb, x]
        ra = Rv[0, ya, base:base + D]
        rb = Rv[0, yb, base:base + D]
        cs = colsum[x]
        if kind == 0:
            for k in range(D):
                t1 = la - ra[k]
                t2 = lb - rb[k]
                cs[k] += t1 * t1 - t2 * t2
        else:
            for k in range(D):
                cs[k] += abs(la - ra[k]) - abs(lb - rb[k])
        return
    _cost_col(kind, Lp, Rv, CL, CRv, ya, x, base, D, lam_ad, lam_c, e)
    _cost_col(kind, Lp, Rv, CL, CRv, yb, x, base, D, lam_ad, lam_c, f)
    cs = colsum[x]
    for k in range(D):
        cs[k] += e[k] - f[k]


@njit(cache=True, nogil=True, fastmath=_FM, inline="always")
def _fused_step(kind, la, lb, ra, rb, ca, cb, acc, fin, inv_n):
    """Gray SSD / SAD: column update (row ``la`` / ``ra`` entering, ``lb`` / ``rb`` leaving),
    running row sum and window cost ``fin`` in one pass over the labels."""
    D = fin.shape[0]
    if kind == 0:
        for k in range(D):
            t1 = la - ra[k]
            t2 = lb - rb[k]
            c = ca[k] + (t1 * t1 - t2 * t2)
            ca[k] = c
            s = acc[k] + (c - cb[k])
            acc[k] = s
            fin[k] = max(s * inv_n, np.float32(0.0))
    else:
        for k in range(D):
            c = ca[k] + (abs(la - ra[k]) - abs(lb - rb[k]))
            ca[k] = c
            s = acc[k] + (c - cb[k])
            acc[k] = s
            fin[k] = max(s * inv_n, np.float32(0.0))


@njit(cache=True, nogil=True, fastmath=_FM)
def _strip(kind, Lp, Rv, CL, CRv, SL, SL2, SRv, SR2v, dmin, D, P, r, lam_ad, lam_c, ys, ye,
           to_volume, vol, y0, subpixel, want_right, want_uniq, disp, cost, disp_r, uniq):
    """Box-aggregated costs of rows ys..ye-1, streamed row by row.

    Column sums (W, D) over the 2r+1 rows of the window are updated incrementally (add the
    row entering, subtract the row leaving); row sums run along x. Either writes the window
    costs into ``vol[y - y0]`` or takes the winner on the fly.
    """
    C, H, W = Lp.shape
    Wp = Rv.shape[2]
    off = Wp - 1 - P + dmin
    colsum = np.zeros((W, D), np.float32)
    acc = np.zeros(D, np.float32)
    fin = np.zeros(D, np.float32)
    fbits = fin.view(np.int32)
    e = np.zeros(D, np.float32)
    f = np.zeros(D, np.float32)
    rbest = np.zeros(W, np.float32)
    n = (2 * r + 1) * (2 * r + 1)
    inv_n = np.float32(1.0 / n)
    m = np.float32(n * C)
    fused = kind <= 1 and C == 1 and not to_volume
    for yy in range(ys - r, ys + r + 1):
        yc = _clampi(yy, H)
        for x in range(W):
            _add_col(kind, Lp, Rv, CL, CRv, yc, x, off - x, D, lam_ad, lam_c, e, colsum)
    for y in range(ys, ye):
        ya = _clampi(y + r, H)
        yb = _clampi(y - r - 1, H)
        upd = y > ys and ya != yb
        if upd:
            for x in range(min(r, W)):
                _update_col(kind, Lp, Rv, CL, CRv, ya, yb, x, off - x, D, lam_ad, lam_c, e, f,
                            colsum)
        for k in range(D):
            acc[k] = 0.0
        for j in range(-1 - r, r):
            jj = _clampi(j, W)
            for k in range(D):
                acc[k] += colsum[jj, k]
        if want_right:
            for x in range(W):
                rbest[x] = np.inf
                disp_r[y, x] = np.nan
        for x in range(W):
            a = x + r
            b = _clampi(x - r - 1, W)
            if fused and upd and a < W:
                # gray SSD / SAD, winner on the fly: column update, row sum and the window
                # cost in one pass over the labels (the same operations, in the same order,
                # as _update_col and the two loops below)
                base = off - a
                la = Lp[0, ya, a]
                lb = Lp[0, yb, a]
                ra = Rv[0, ya, base:base + D]
                rb = Rv[0, yb, base:base + D]
                ca = colsum[a]
                cb = colsum[b]
                _fused_step(kind, la, lb, ra, rb, ca, cb, acc, fin, inv_n)
            else:
                if a < W:
                    if upd:
                        _update_col(kind, Lp, Rv, CL, CRv, ya, yb, a, off - a, D, lam_ad,
                                    lam_c, e, f, colsum)
                else:
                    a = W - 1
                ca = colsum[a]
                cb = colsum[b]
                for k in range(D):
                    acc[k] += ca[k] - cb[k]
                if kind != 2:
                    for k in range(D):
                        # running sums may drift a hair below zero; costs are >= 0
                        fin[k] = max(acc[k] * inv_n, np.float32(0.0))
            if kind == 2:
                sl = SL[y, x]
                # a noise floor on the variances (image noise of ~1/255 per sample) keeps
                # flat windows from correlating on noise
                vl = max(SL2[y, x] - sl * sl / m, np.float32(0.0)) + m * _NCC_NOISE
                base = off - x
                srr = SRv[y, base:base + D]
                sr2 = SR2v[y, base:base + D]
                for k in range(D):
                    sr = srr[k]
                    vr = max(sr2[k] - sr * sr / m, np.float32(0.0)) + m * _NCC_NOISE
                    rho = (acc[k] - sl * sr / m) / np.sqrt(vl * vr)
                    fin[k] = np.float32(1.0) - min(np.float32(1.0), max(np.float32(-1.0), rho))
            if to_volume:
                out = vol[y - y0, x]
                for k in range(D):
                    out[k] = fin[k]
                continue
            # costs are >= 0, so their float bits order like int32: a vectorised min. With
            # D <= 256 the label goes into the 8 lowest mantissa bits (a relative precision of
            # 2^-15 for the comparison), so one min gives value and label at once.
            if D <= 256:
                bi = np.int32(0x7FFFFFFF)
                for k in range(D):
                    v = (fbits[k] & np.int32(-256)) | np.int32(k)
                    bi = v if v < bi else bi
                bk = bi & 255
            else:
                bi = fbits[0]
                for k in range(1, D):
                    v = fbits[k]
                    bi = v if v < bi else bi
                bk = 0
                for k in range(D):
                    if fbits[k] == bi:
                        bk = k
                        break
            bc = fin[bk]
            d = np.float32(dmin + bk)
            if subpixel and 0 < bk < D - 1:
                cm = fin[bk - 1]
                cp = fin[bk + 1]
                den = cm - 2.0 * bc + cp
                if den > 1e-12:
                    o = 0.5 * (cm - cp) / den
                    d += np.float32(min(0.5, max(-0.5, o)))
            disp[y, x] = d
            cost[y, x] = bc
            if want_uniq:
                second = np.float32(np.inf)
                for k in range(D):
                    if (k < bk - 1 or k > bk + 1) and fin[k] < second:
                        second = fin[k]
                uniq[y, x] = bc / second if second > 0 else np.float32(1.0)
            if want_right:
                for k in range(D):
                    xr = x - dmin - k
                    if 0 <= xr < W and fin[k] < rbest[xr]:
                        rbest[xr] = fin[k]
                        disp_r[y, xr] = np.float32(dmin + k)


@njit(cache=True, nogil=True, parallel=True)
def _strips(kind, Lp, Rv, CL, CRv, SL, SL2, SRv, SR2v, dmin, D, P, r, lam_ad, lam_c, y0, y1,
            nstrips, to_volume, vol, subpixel, want_right, want_uniq, disp, cost, disp_r, uniq):
    rows = y1 - y0
    h = (rows + nstrips - 1) // nstrips
    for s in prange(nstrips):
        ys = y0 + s * h
        ye = min(ys + h, y1)
        if ys < ye:
            _strip(kind, Lp, Rv, CL, CRv, SL, SL2, SRv, SR2v, dmin, D, P, r, lam_ad, lam_c,
                   ys, ye, to_volume, vol, y0, subpixel, want_right, want_uniq, disp, cost,
                   disp_r, uniq)


# --------------------------------------------------------------------------------------------
# census transform and window statistics
# --------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, parallel=True)
def _census(img, ry, rx):
    """(H, W) uint64 census codes of a gray image over a (2ry+1, 2rx+1) window (<= 64 bits)."""
    H, W = img.shape
    out = np.zeros((H, W), np.uint64)
    for y in prange(H):
        for x in range(W):
            c = img[y, x]
            code = np.uint64(0)
            for dy in range(-ry, ry + 1):
                yy = _clampi(y + dy, H)
                for dx in range(-rx, rx + 1):
                    if dy == 0 and dx == 0:
                        continue
                    code = code << np.uint64(1)
                    if img[yy, _clampi(x + dx, W)] < c:
                        code = code | np.uint64(1)
            out[y, x] = code
    return out


@njit(cache=True, nogil=True, parallel=True)
def box_sum(img, rx, ry):
    """Sum of ``img`` over a (2ry+1, 2rx+1) window at each pixel (edges repeated).

    Parameters
    ----------
    img : (H, W) float32
    rx, ry : int
        Half widths (pixels).

    Returns
    -------
    (H, W) float32, computed by running sums (cost independent of the window).
    """
    H, W = img.shape
    tmp = np.empty((H, W), np.float32)
    out = np.empty((H, W), np.float32)
    for y in prange(H):
        # float64 running sums: exact enough for any image size
        a = 0.0
        for j in range(-1 - rx, rx):
            a += img[y, _clampi(j, W)]
        for x in range(W):
            a += img[y, _clampi(x + rx, W)] - img[y, _clampi(x - rx - 1, W)]
            tmp[y, x] = a
    for x in prange(W):
        a = 0.0
        for j in range(-1 - ry, ry):
            a += tmp[_clampi(j, H), x]
        for y in range(H):
            a += tmp[_clampi(y + ry, H), x] - tmp[_clampi(y - ry - 1, H), x]
            out[y, x] = a
    return out


def _prepare(img, what):
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3:
        raise InputError(f"{what} must be an (H, W) or (H, W, C) image, got shape {a.shape}")
    return np.ascontiguousarray(a)


def _gray(a3):
    if a3.shape[2] == 1:
        return np.ascontiguousarray(a3[:, :, 0])
    if a3.shape[2] == 3:
        return np.ascontiguousarray(a3 @ np.array([0.2126, 0.7152, 0.0722], np.float32))
    return np.ascontiguousarray(a3.mean(axis=2))


def _pad_reverse(a, P):
    """Pad the last axis by P repeated edge values on each side, then reverse it."""
    idx = np.clip(np.arange(a.shape[-1] + 2 * P) - P, 0, a.shape[-1] - 1)[::-1]
    return np.ascontiguousarray(a[..., idx])


class _Inputs:
    """Arrays the kernels need for one cost: planar images, padded-reversed right image,
    census codes and NCC window statistics."""

    def __init__(self, left, right, cost, window, min_disparity, max_disparity,
                 census_window=7, lam_ad=10.0 / 255, lam_census=30.0):
        if cost not in _KIND:
            raise InputError(f"unknown matching cost {cost!r}; use one of {', '.join(COSTS)}")
        self.kind = _KIND[cost]
        L = _prepare(left, "the left image")
        R = _prepare(right, "the right image")
        self.shape = L.shape[:2]
        self.nc = L.shape[2]
        self.dmin = int(min_disparity)
        self.D = int(max_disparity) - self.dmin + 1
        self.P = P = max(abs(int(min_disparity)), abs(int(max_disparity))) + 1
        self.Lp = np.ascontiguousarray(np.moveaxis(L, 2, 0))
        self.Rv = _pad_reverse(np.ascontiguousarray(np.moveaxis(R, 2, 0)), P)
        r = int(window) // 2
        self.r = r
        self.lam_ad = np.float32(lam_ad)
        self.lam_c = np.float32(lam_census)
        if cost in ("census", "ad_census"):
            cr = int(census_window) // 2
            cy, cx = min(cr, 3), min(cr, 4)   # at most 7x9 - 1 = 62 bits
            self.CL = _census(_gray(L), cy, cx)
            self.CRv = _pad_reverse(_census(_gray(R), cy, cx), P)
        else:
            self.CL = self.CRv = np.zeros((1, 1), np.uint64)
        dummy = np.zeros((1, 1), np.float32)
        if cost == "ncc":
            sumc = lambda a: np.ascontiguousarray(a.sum(axis=2, dtype=np.float32))  # noqa: E731
            self.SL = box_sum(sumc(L), r, r)
            self.SL2 = box_sum(sumc(L * L), r, r)
            self.SRv = _pad_reverse(box_sum(sumc(R), r, r), P)
            self.SR2v = _pad_reverse(box_sum(sumc(R * R), r, r), P)
        else:
            self.SL = self.SL2 = self.SRv = self.SR2v = dummy

    def run(self, y0, y1, to_volume, vol, subpixel=True, want_right=False, want_uniq=False,
            disp=None, cost=None, disp_r=None, uniq=None):
        d1 = np.zeros((1, 1), np.float32)
        disp = d1 if disp is None else disp
        cost = d1 if cost is None else cost
        disp_r = d1 if disp_r is None else disp_r
        uniq = d1 if uniq is None else uniq
        vol = np.zeros((1, 1, 1), np.float32) if vol is None else vol
        nstrips = max(1, min((y1 - y0) // 8, 2 * numba.get_num_threads()))
        _strips(self.kind, self.Lp, self.Rv, self.CL, self.CRv, self.SL, self.SL2, self.SRv,
                self.SR2v, self.dmin, self.D, self.P, self.r, self.lam_ad, self.lam_c, y0, y1,
                nstrips, to_volume, vol, subpixel, want_right, want_uniq, disp, cost, disp_r,
                uniq)


def check_window(window, what="window"):
    """Raise :class:`InputError` unless ``window`` is an odd integer >= 1."""
    if int(window) != window or window < 1 or window % 2 == 0:
        raise InputError(f"{what} must be an odd integer >= 1, got {window!r}")
    return int(window)


def _chunks(H, W, D):
    """Row ranges of about 80 M pixel-disparities each (progress and cancellation points;
    each range is split into 2 strips per thread, whose column sums start afresh)."""
    rows = max(16, int(8e7 // max(1, W * D)))
    n = max(1, min(16, -(-H // rows)))
    step = -(-H // n)
    return [(y, min(H, y + step)) for y in range(0, H, step)]


def box_wta(left, right, min_disparity, max_disparity, cost="ssd", window=9, subpixel=True,
            want_right=True, want_uniqueness=False, progress=None, cancelled=None,
            **cost_options):
    """Winner-take-all over box-aggregated costs, streamed without storing the cost volume.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) float32
        Rectified images.
    min_disparity, max_disparity : int
        Inclusive disparity range (pixels).
    cost : str
        One of :data:`COSTS`.
    window : int
        Odd window size (pixels).
    subpixel : bool
        Parabola fit through the best cost and its two neighbours.

    Returns
    -------
    disp : (H, W) float32
        Left disparity.
    best_cost : (H, W) float32
        Aggregated cost of the winner.
    disp_right : (H, W) float32 or None
        Integer right-view disparity (NaN where no left pixel maps), for the left-right check
        (when ``want_right``).
    uniqueness : (H, W) float32 or None
        Best cost over the best cost outside +-1 of the winner (near 1 = ambiguous), when
        ``want_uniqueness``.
    """
    from ..progress import check_cancelled, report
    window = check_window(window)
    inp = _Inputs(left, right, cost, window, min_disparity, max_disparity, **cost_options)
    H, W = inp.shape
    disp = np.empty((H, W), np.float32)
    best = np.empty((H, W), np.float32)
    disp_r = np.full((H, W), np.nan, np.float32) if want_right else None
    uniq = np.empty((H, W), np.float32) if want_uniqueness else None
    chunks = _chunks(H, W, inp.D)
    for i, (y0, y1) in enumerate(chunks):
        check_cancelled(cancelled)
        inp.run(y0, y1, False, None, bool(subpixel), bool(want_right), bool(want_uniqueness),
                disp, best, disp_r, uniq)
        report(progress, (i + 1) / len(chunks), f"{cost} matching")
    return disp, best, disp_r, uniq


# --------------------------------------------------------------------------------------------
# volume filters: separable running box sums, Gaussian by three boxes, shifted-window min
# --------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, parallel=True)
def _box_filter_x(vol, r, out):
    H, W, D = vol.shape
    for y in prange(H):
        acc = np.zeros(D, np.float64)
        for j in range(-1 - r, r):
            jj = _clampi(j, W)
            for k in range(D):
                acc[k] += vol[y, jj, k]
        for x in range(W):
            a = _clampi(x + r, W)
            b = _clampi(x - r - 1, W)
            for k in range(D):
                acc[k] += vol[y, a, k] - vol[y, b, k]
                out[y, x, k] = acc[k] / (2 * r + 1)


@njit(cache=True, nogil=True, parallel=True)
def _box_filter_y(vol, r, out):
    H, W, D = vol.shape
    for x in prange(W):
        acc = np.zeros(D, np.float64)
        for j in range(-1 - r, r):
            jj = _clampi(j, H)
            for k in range(D):
                acc[k] += vol[jj, x, k]
        for y in range(H):
            a = _clampi(y + r, H)
            b = _clampi(y - r - 1, H)
            for k in range(D):
                acc[k] += vol[a, x, k] - vol[b, x, k]
                out[y, x, k] = acc[k] / (2 * r + 1)


def _gauss_radii(sigma):
    """Half widths of three box filters whose convolution has standard deviation ``sigma``."""
    # a box of width w has variance (w^2 - 1) / 12; three of them: (w^2 - 1) / 4 = sigma^2
    w = np.sqrt(4.0 * sigma * sigma + 1.0)
    r = max(0, int(round((w - 1) / 2)))
    return (r, r, r)


def gaussian_filter_volume(vol, sigma):
    """Gaussian-weighted window sum (mean) of each (H, W) slice of ``vol`` (H, W, D) float32,
    approximated by three running-sum box filters in x and in y (cost independent of sigma)."""
    vol = np.array(vol, dtype=np.float32, order="C", copy=True)
    tmp = np.empty_like(vol)
    for r in _gauss_radii(sigma):
        _box_filter_x(vol, r, tmp)
        _box_filter_y(tmp, r, vol)
    return vol


def box_filter_volume(vol, r):
    """Mean of each (H, W) slice of ``vol`` over a (2r+1)^2 window, in place-safe copy."""
    vol = np.ascontiguousarray(vol, dtype=np.float32)
    tmp = np.empty_like(vol)
    out = np.empty_like(vol)
    _box_filter_x(vol, r, tmp)
    _box_filter_y(tmp, r, out)
    return out


@njit(cache=True, nogil=True)
def _vhgw_line(f, r, g, h, out):
    """van Herk / Gil-Werman running min of window 2r+1 over f (edges repeated)."""
    n = f.shape[0]
    k = 2 * r + 1
    m = n + 2 * r
    for p in range(m):
        v = f[_clampi(p - r, n)]
        if p % k == 0 or v < g[p - 1]:
            g[p] = v
        else:
            g[p] = g[p - 1]
    for p in range(m - 1, -1, -1):
        v = f[_clampi(p - r, n)]
        if p % k == k - 1 or p == m - 1:
            h[p] = v
        else:
            h[p] = v if v < h[p + 1] else h[p + 1]
    for i in range(n):
        a = h[i]
        b = g[min(i + 2 * r, m - 1)]
        out[i] = a if a < b else b


@njit(cache=True, nogil=True, parallel=True)
def _min_filter_volume(vol, r, out):
    H, W, D = vol.shape
    tmp = np.empty_like(vol)
    for y in prange(H):
        f = np.empty(W, np.float32)
        g = np.empty(W + 2 * r, np.float32)
        h = np.empty(W + 2 * r, np.float32)
        o = np.empty(W, np.float32)
        for k in range(D):
            for x in range(W):
                f[x] = vol[y, x, k]
            _vhgw_line(f, r, g, h, o)
            for x in range(W):
                tmp[y, x, k] = o[x]
    for x in prange(W):
        f = np.empty(H, np.float32)
        g = np.empty(H + 2 * r, np.float32)
        h = np.empty(H + 2 * r, np.float32)
        o = np.empty(H, np.float32)
        for k in range(D):
            for y in range(H):
                f[y] = tmp[y, x, k]
            _vhgw_line(f, r, g, h, o)
            for y in range(H):
                out[y, x, k] = o[y]


def min_filter_volume(vol, r):
    """Minimum of each (H, W) slice over a (2r+1)^2 window (shifted windows), O(1) per pixel."""
    vol = np.ascontiguousarray(vol, dtype=np.float32)
    out = np.empty_like(vol)
    if r <= 0:
        out[:] = vol
        return out
    _min_filter_volume(vol, int(r), out)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _pixel_volume(kind, Lp, Rv, CL, CRv, dmin, D, P, lam_ad, lam_c, out):
    C, H, W = Lp.shape
    off = Rv.shape[2] - 1 - P + dmin
    for y in prange(H):
        e = np.empty(D, np.float32)
        for x in range(W):
            _cost_col(kind, Lp, Rv, CL, CRv, y, x, off - x, D, lam_ad, lam_c, e)
            for k in range(D):
                out[y, x, k] = e[k]


@njit(cache=True, nogil=True, parallel=True)
def _ncc_finish(P, SL, SL2, SRv, SR2v, dmin, Pad, out):
    """1 - NCC from windowed means: P = mean(L R), SL = mean(L), SL2 = mean(L^2), ... ."""
    H, W, D = P.shape
    off = SRv.shape[1] - 1 - Pad + dmin
    for y in prange(H):
        for x in range(W):
            ml = SL[y, x]
            vl = SL2[y, x] - ml * ml
            for k in range(D):
                mr = SRv[y, off - x + k]
                vr = SR2v[y, off - x + k] - mr * mr
                den = np.sqrt((max(vl, np.float32(0.0)) + _NCC_NOISE) *
                              (max(vr, np.float32(0.0)) + _NCC_NOISE))
                r = (P[y, x, k] - ml * mr) / den
                r = min(np.float32(1.0), max(np.float32(-1.0), r))
                out[y, x, k] = np.float32(1.0) - r


def cost_volume(left, right, min_disparity, max_disparity, cost="ssd", window=9,
                aggregation="box", sigma=0.0, census_window=7, lambda_ad=10.0 / 255,
                lambda_census=30.0, progress=None, cancelled=None):
    """Aggregated matching-cost volume (the disparity-space image).

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) float32
        Rectified images, values in [0, 1] (any linear scale works for ``ncc`` / ``census``).
    min_disparity, max_disparity : int
        Inclusive disparity range in pixels; D = max - min + 1 labels.
    cost : str
        ``"ssd"``, ``"sad"``, ``"ncc"``, ``"census"`` or ``"ad_census"`` (see the module).
    window : int
        Odd aggregation window (pixels); 1 gives the raw per-pixel cost (for ``ncc`` use >= 3).
    aggregation : str
        ``"box"``, ``"gaussian"`` (standard deviation ``sigma``, default window / 4) or
        ``"shifted"`` (best of the boxes containing the pixel).
    census_window : int
        Census transform window (odd, at most 7x9 bits are used).
    lambda_ad, lambda_census : float
        Scales of the two terms of ``ad_census`` (intensity units, bits).

    Returns
    -------
    C : (H, W, D) float32
        ``C[y, x, k]`` is the cost of disparity ``min_disparity + k`` at left pixel (x, y);
        lower is better. SSD / SAD / AD are per channel-summed sample, averaged over the window.
    """
    from ..progress import check_cancelled, report
    window = check_window(window)
    if aggregation not in AGGREGATIONS:
        raise InputError(f"unknown aggregation {aggregation!r}; use one of "
                         f"{', '.join(AGGREGATIONS)}")
    L = _prepare(left, "the left image")
    H, W = L.shape[:2]
    dmin, D = int(min_disparity), int(max_disparity) - int(min_disparity) + 1
    if D < 1:
        raise InputError(f"max_disparity {max_disparity} is below min_disparity {min_disparity}")
    hint = "use a smaller image or a narrower disparity range"
    check_allocation("cost volume", (H, W, D), 4 * (1 if aggregation == "box" else 2), hint)
    opts = dict(census_window=census_window, lam_ad=lambda_ad, lam_census=lambda_census)
    if aggregation == "gaussian":
        s = float(sigma) if sigma and sigma > 0 else max(0.5, window / 4.0)
        inp = _Inputs(left, right, cost, 1, dmin, dmin + D - 1, **opts)
        vol = np.empty((H, W, D), np.float32)
        _pixel_volume(inp.kind, inp.Lp, inp.Rv, inp.CL, inp.CRv, dmin, D, inp.P, inp.lam_ad,
                      inp.lam_c, vol)
        check_cancelled(cancelled)
        vol = gaussian_filter_volume(vol, s)
        if cost == "ncc":
            nc = inp.nc

            def g(a):
                v = np.ascontiguousarray(a.sum(axis=2, dtype=np.float32)[:, :, None]) / nc
                return np.ascontiguousarray(gaussian_filter_volume(v, s)[:, :, 0])
            Lr = _prepare(left, "the left image")
            Rr = _prepare(right, "the right image")
            SL, SL2 = g(Lr), g(Lr * Lr)
            SRv, SR2v = _pad_reverse(g(Rr), inp.P), _pad_reverse(g(Rr * Rr), inp.P)
            out = np.empty_like(vol)
            _ncc_finish(vol / nc, SL, SL2, SRv, SR2v, dmin, inp.P, out)
            vol = out
        report(progress, 1.0, "cost volume")
        return vol
    inp = _Inputs(left, right, cost, window, dmin, dmin + D - 1, **opts)
    vol = np.empty((H, W, D), np.float32)
    chunks = _chunks(H, W, D)
    for i, (y0, y1) in enumerate(chunks):
        check_cancelled(cancelled)
        inp.run(y0, y1, True, vol[y0:y1])
        report(progress, (i + 1) / len(chunks) * (0.8 if aggregation == "shifted" else 1.0),
               "cost volume")
    if aggregation == "shifted":
        vol = min_filter_volume(vol, inp.r)
        report(progress, 1.0, "cost volume")
    return vol
