"""Semi-global matching (Hirschmüller 2008) on a census matching cost.

H. Hirschmüller, "Stereo processing by semiglobal matching and mutual information", PAMI 30(2),
2008; the census cost after R. Zabih and J. Woodfill, "Non-parametric local transforms for
computing visual correspondence", ECCV 1994.

The matching cost of disparity d at left pixel p is the Hamming distance between the census
codes (``census_window``, luminance) of p and of its match p - d in the right image, summed
over a small box (``window``). Each of 4 or 8 scanline directions r aggregates it as

    L_r(p, d) = C(p, d) + min(L_r(p - r, d), L_r(p - r, d +- 1) + P1,
                              min_k L_r(p - r, k) + P2) - min_k L_r(p - r, k)

(one dynamic programme per scanline, like :mod:`.dp` in one direction), with ``P2`` lowered
across image edges. The winner of ``S(p, d) = sum_r L_r(p, d)`` gives the disparity, a parabola
through its neighbours the sub-pixel offset; a uniqueness test and a left-right check (the
right view's winner along the diagonals of ``S``) drop unreliable pixels, which are then
filled from the background and smoothed by a median.

All costs are small integers (uint8 costs, int16 path costs, uint16 sums) so that the inner
loops over the disparities vectorise. The 8 directions run as two passes, one down the image
(left-right, and the three directions from the row above) and one up it (right-left and the
three from the row below), one on each of two cores.
"""

import numpy as np
from numba import njit, prange

from ..errors import InputError
from ..memory import check_allocation
from ..progress import check_cancelled, report, subrange
from ..registry import Param
from .common import POST_PARAMS, RANGE_PARAMS, defaults, finish, prepare
from . import postprocess
from .postprocess import fill_row

#: Path cost padding at the ends of the disparity range (int16; never a minimum).
_BIG = 16000


# --------------------------------------------------------------------------------------------
# census cost


@njit(cache=True, nogil=True, parallel=True)
def _luminance(left, right, out):
    """out[0], out[1]: Rec. 709 luminance of (H, W, 3) images (channel mean otherwise)."""
    H, W, C = left.shape
    for i in prange(2 * H):
        img = left if i < H else right
        y = i % H
        for x in range(W):
            if C == 3:
                out[i // H, y, x] = (np.float32(0.2126) * img[y, x, 0] + np.float32(0.7152) *
                                     img[y, x, 1] + np.float32(0.0722) * img[y, x, 2])
            else:
                s = np.float32(0.0)
                for c in range(C):
                    s += img[y, x, c]
                out[i // H, y, x] = s / np.float32(C)


@njit(cache=True, nogil=True, inline="always")
def _popcount32(v):
    v = v - ((v >> np.uint32(1)) & np.uint32(0x55555555))
    v = (v & np.uint32(0x33333333)) + ((v >> np.uint32(2)) & np.uint32(0x33333333))
    v = (v + (v >> np.uint32(4))) & np.uint32(0x0F0F0F0F)
    return (v * np.uint32(0x01010101)) >> np.uint32(24)


@njit(cache=True, nogil=True)
def _census_row(gp, y, ry, rx, code):
    """Census codes (uint32, W) of row y of the edge-padded gray image ``gp`` (H + 2 ry,
    W + 2 rx): bit set where the neighbour is darker than the centre (at most 32
    neighbours)."""
    W = code.shape[0]
    code[:] = 0
    ctr = gp[y + ry, rx:rx + W]
    for dy in range(-ry, ry + 1):
        for dx in range(-rx, rx + 1):
            if dy == 0 and dx == 0:
                continue
            row = gp[y + ry + dy, rx + dx:rx + dx + W]
            for x in range(W):
                code[x] = (code[x] << np.uint32(1)) | np.uint32(row[x] < ctr[x])


@njit(cache=True, nogil=True, parallel=True)
def _census_volume(gl, gr, ry, rx, dmin, D, P, out):
    """out[y, x, k] = popcount(census_l[y, x] ^ census_r[y, x - dmin - k]) (uint8), the right
    codes left or right of the image repeating the edge column. One row at a time: both
    rows' codes, then the right row padded by P and reversed so that label k reads
    ``rv[base + k]`` (a loop from 0 over a slice: it vectorises)."""
    H, W, _ = out.shape
    for y in prange(H):
        cl = np.empty(W, np.uint32)
        cr = np.empty(W, np.uint32)
        _census_row(gl, y, ry, rx, cl)
        _census_row(gr, y, ry, rx, cr)
        rv = np.empty(W + 2 * P, np.uint32)
        for j in range(W + 2 * P):
            rv[j] = cr[min(max(W - 1 + P - j, 0), W - 1)]
        for x in range(W):
            a = cl[x]
            base = W - 1 + P - x + dmin
            r = rv[base:base + D]
            o = out[y, x]
            for k in range(D):
                o[k] = np.uint8(_popcount32(a ^ r[k]))


@njit(cache=True, nogil=True, parallel=True)
def _box_volume(C, r, out):
    """Box sum of each disparity slice of C (uint8) over (2r+1)^2 pixels (edges repeated),
    divided by ``(2r+1)^2 / 4`` (so a 3x3 sum keeps about two bits more than one pixel) and
    clamped to 255."""
    H, W, D = C.shape
    n = (2 * r + 1) * (2 * r + 1)
    for y in prange(H):
        col = np.zeros((W, D), np.int32)
        for yy in range(y - r, y + r + 1):
            yc = min(max(yy, 0), H - 1)
            for x in range(W):
                for k in range(D):
                    col[x, k] += C[yc, x, k]
        acc = np.zeros(D, np.int32)
        for j in range(-r - 1, r):
            jc = min(max(j, 0), W - 1)
            for k in range(D):
                acc[k] += col[jc, k]
        for x in range(W):
            a = min(x + r, W - 1)
            b = max(x - r - 1, 0)
            o = out[y, x]
            for k in range(D):
                acc[k] += col[a, k] - col[b, k]
                v = (acc[k] * 4) // n
                o[k] = np.uint8(min(v, 255))


def census_cost(left_gray, right_gray, min_disparity, max_disparity, census_window=5,
                window=1):
    """Census Hamming costs of a rectified gray pair.

    Parameters
    ----------
    left_gray, right_gray : (H, W) float32
    min_disparity, max_disparity : int
        Inclusive range (pixels).
    census_window : int
        Odd census window (3 or 5; up to 32 neighbours).
    window : int
        Odd box over which the per-pixel distances are summed (1 = per pixel).

    Returns
    -------
    (H, W, D) uint8
        ``C[y, x, k]``: Hamming distance (bits; for ``window > 1`` the box mean times 4) of
        left pixel (x, y) against right pixel (x - min_disparity - k, y); right pixels left of
        the image repeat the first column.
    """
    r = int(census_window) // 2
    gl, gr = (np.pad(np.ascontiguousarray(a, np.float32), r, mode="edge")
              for a in (left_gray, right_gray))
    H, W = left_gray.shape
    dmin = int(min_disparity)
    D = int(max_disparity) - dmin + 1
    P = max(abs(int(min_disparity)), abs(int(max_disparity))) + 1
    vol = np.empty((H, W, D), np.uint8)
    _census_volume(gl, gr, r, r, dmin, D, P, vol)
    if window > 1:
        out = np.empty_like(vol)
        _box_volume(vol, int(window) // 2, out)
        vol = out
    return vol


# --------------------------------------------------------------------------------------------
# aggregation along scanlines


@njit(cache=True, nogil=True)
def _p2(P1, P2, a, b, inv_edge):
    """Adaptive P2 across the gray step a - b (int16, at least P1)."""
    v = np.int32(np.float32(P2) / (np.float32(1.0) + abs(a - b) * inv_edge))
    return np.int16(max(np.int32(P1), v))


@njit(cache=True, nogil=True, inline="always")
def _path_step(C, y, x, prv, xp, cur, xc, acc, p1, p2, mp, first):
    """One pixel of one path: ``cur[xc] = C[y, x] + min(prv[xp] (+ P1 at d +- 1), min +
    P2) - min`` (int16, d shifted by one in ``prv``/``cur``), added to ``acc`` (first path:
    stored); returns the new minimum over d."""
    D = C.shape[2]
    t = np.int16(mp + p2)
    n = np.int16(_BIG)
    for d in range(1, D + 1):
        v = np.int16(np.int16(C[y, x, d - 1]) + min(min(prv[xp, d], np.int16(
            min(prv[xp, d - 1], prv[xp, d + 1]) + p1)), t) - mp)
        cur[xc, d] = v
        if first:
            acc[d - 1] = np.uint16(v)
        else:
            acc[d - 1] = np.uint16(acc[d - 1] + v)
        n = min(n, v)
    return n


@njit(cache=True, nogil=True)
def _pass(C, g, P1, P2, edge, down, diagonals, S):
    """One half of the directions, written into ``S`` (uint16, (H, W, D)).

    ``down``: left-to-right and the paths from the row above (from the upper left, above,
    upper right), rows top to bottom; else right-to-left and the paths from the row below.
    ``diagonals`` False leaves out the two diagonal paths (4 directions in all).
    ``P2`` at a pixel is ``max(P1, P2 / (1 + |dI| / edge))`` where dI is the gray step from
    the previous pixel of the path (``edge`` <= 0: constant P2).

    Path costs are int16 with the minimum over d subtracted at every step, so they stay
    below max C + P2. Each path has its own loop over the disparities of a pixel, on its own
    2D buffers indexed directly (no array views per pixel: their reference counting cost
    more than the arithmetic), so that every loop vectorises in 16-bit lanes. A path
    entering the image starts from zero costs (the x pads and the row before the first hold
    zeros), so its first value is C itself.
    """
    H, W, D = C.shape
    big = np.int16(_BIG)
    # previous / current rows of the horizontal path (index 0 / 1 alternating) and of the
    # three row-to-row paths; x shifted by one (zero pads), d shifted by one (BIG pads)
    bufs = []
    for j in range(8):
        b = np.zeros((W + 2, D + 2), np.int16)
        b[:, 0] = big
        b[:, D + 1] = big
        bufs.append(b)
    hA, hB, aP, aC, vP, vC, bP, bC = (bufs[0], bufs[1], bufs[2], bufs[3], bufs[4], bufs[5],
                                      bufs[6], bufs[7])
    mins = np.zeros((6, W + 2), np.int16)     # a, v, b minima: previous rows 0-2, current 3-5
    acc = np.empty(D, np.uint16)
    sdx = -1 if down else 1            # x step of the first diagonal's predecessor
    inv_edge = np.float32(1.0 / edge) if edge > 0 else np.float32(0.0)
    p1 = np.int16(P1)
    p2c = np.int16(P2)
    for yi in range(H):
        y = yi if down else H - 1 - yi
        yp = y - 1 if down else y + 1
        have_prev = yi > 0
        mh = np.int16(0)
        for xi in range(W):
            x = xi if down else W - 1 - xi
            gc = g[y, x]
            xa = x + sdx
            xb = x - sdx
            # horizontal path: hA and hB alternate; row 0 of hB stays zero (the row start)
            p2h = _p2(p1, p2c, gc, g[y, xa], inv_edge) if xi > 0 else p2c
            if xi % 2 == 0:
                mh = _path_step(C, y, x, hB, 0 if xi == 0 else 1, hA, 1, acc, p1, p2h, mh,
                                True)
            else:
                mh = _path_step(C, y, x, hA, 1, hB, 1, acc, p1, p2h, mh, True)
            p2v = _p2(p1, p2c, gc, g[yp, x], inv_edge) if have_prev else p2c
            mins[4, x + 1] = _path_step(C, y, x, vP, x + 1, vC, x + 1, acc, p1, p2v,
                                        mins[1, x + 1], False)
            if diagonals:
                p2a = (_p2(p1, p2c, gc, g[yp, xa], inv_edge) if have_prev and 0 <= xa < W
                       else p2c)
                p2b = (_p2(p1, p2c, gc, g[yp, xb], inv_edge) if have_prev and 0 <= xb < W
                       else p2c)
                mins[3, x + 1] = _path_step(C, y, x, aP, xa + 1, aC, x + 1, acc, p1, p2a,
                                            mins[0, xa + 1], False)
                mins[5, x + 1] = _path_step(C, y, x, bP, xb + 1, bC, x + 1, acc, p1, p2b,
                                            mins[2, xb + 1], False)
            for d in range(D):
                S[y, x, d] = acc[d]
        aP, aC = aC, aP
        vP, vC = vC, vP
        bP, bC = bC, bP
        for j in range(3):
            for x in range(W + 2):
                mins[j, x] = mins[j + 3, x]


@njit(cache=True, nogil=True, parallel=True)
def _aggregate(C, g, P1, P2, edge, diagonals, S_down, S_up):
    for i in prange(2):
        _pass(C, g, P1, P2, edge, i == 0, diagonals, S_down if i == 0 else S_up)


# --------------------------------------------------------------------------------------------
# winner-take-all on the aggregated costs


@njit(cache=True, nogil=True, parallel=True)
def _select(Sa, Sb, dmin, uniqueness, subpixel, tol, fill, disp, disp_r, disp_lr):
    """Left winner (sub-pixel, NaN when not unique) and integer right winner of Sa + Sb, and
    the left winner after the left-right check of each row (``tol`` >= 0: NaN where the
    right winner at x - d differs by more than ``tol``; as :func:`.postprocess.lr_check`) and
    the filling of each row (``fill`` 0 background, 1 nearest, -1 none; as
    :func:`.postprocess.fill_occlusions`) in ``disp_lr``. The row steps run here, in the same
    parallel loop, because under load every parallel call waits for both cores.

    Winners are found as the minimum of ``(cost << 12) | label`` (one int32 min per label,
    ties to the smaller label); the right view's winner of right pixel xr is the minimum of
    the same packed values along the diagonal x = xr + dmin + k of the left costs. Every
    loop starts at 0 over a slice (a runtime start keeps numba's negative-index wraparound
    in the loop and stops it vectorising).
    """
    H, W, D = Sa.shape
    u = np.int32(100 - uniqueness)
    top = np.int32(2 ** 30)
    for y in prange(H):
        s = np.empty(D, np.int32)
        rbest = np.full(W, top, np.int32)
        row = np.empty(W, np.float32)
        left = np.empty(W, np.float32)
        dist_l = np.empty(W, np.int64)
        for x in range(W):
            bi = top
            for k in range(D):
                v = np.int32(Sa[y, x, k]) + np.int32(Sb[y, x, k])
                s[k] = v
                bi = min(bi, np.int32((v << 12) | k))
            bk = bi & 4095
            bc = bi >> 12
            ok = True
            if uniqueness > 0:
                # every label outside +-1 of the winner must cost uniqueness % more
                m2 = top
                for k in range(D):
                    v = s[k] if (k < bk - 1 or k > bk + 1) else top
                    m2 = np.int32(min(m2, v))
                ok = m2 == top or m2 * u >= bc * 100
            d = np.float32(dmin + bk)
            if subpixel and 0 < bk < D - 1:
                cm = s[bk - 1]
                cp = s[bk + 1]
                den = cm + cp - 2 * bc
                if den > 0:
                    d += np.float32(cm - cp) / np.float32(2 * den)
            disp[y, x] = d if ok else np.float32(np.nan)
            # right pixels xr = x - dmin - k for k in [k0, k1), xr decreasing with k
            k0 = max(0, x - dmin - W + 1)
            k1 = min(D, x - dmin + 1)
            n = k1 - k0
            if n <= 0:
                continue
            sk = s[k0:k1]
            seg = rbest[x - dmin - k1 + 1:x - dmin - k0 + 1]     # seg[n - 1 - t]: k = k0 + t
            for t in range(n):
                j = n - 1 - t
                seg[j] = min(seg[j], np.int32((sk[t] << 12) | (k0 + t)))
        for xr in range(W):
            v = rbest[xr]
            disp_r[y, xr] = np.float32(dmin + (v & 4095)) if v < top else np.float32(np.nan)
        for x in range(W):
            d = disp[y, x]
            row[x] = d
            if tol >= 0 and np.isfinite(d):
                row[x] = np.nan
                xr = int(np.floor(x - d + 0.5))
                if 0 <= xr < W:
                    e = disp_r[y, xr]
                    if np.isfinite(e) and abs(e - d) <= tol:
                        row[x] = d
        if fill >= 0:
            fill_row(row, fill, disp_lr[y], left, dist_l)
        else:
            disp_lr[y] = row


# --------------------------------------------------------------------------------------------
# the method


PARAMS = (
    Param("census_window", int, 5, "census transform window (odd, pixels; 3 or 5)", min=3,
          max=5),
    Param("window", int, 1, "box over which the census distances are summed before the "
          "aggregation (odd, pixels; 1 = per pixel)", min=1, max=9),
    Param("p1", float, 0.0, "penalty of a one-level disparity step, in census bits (0 = "
          "automatic: 5/12 of the census bit count, 10 for a 5x5 census)", min=0.0,
          max=1000.0),
    Param("p2", float, 0.0, "penalty of a larger disparity jump, in census bits (0 = "
          "automatic: 4 x p1)", min=0.0, max=4000.0),
    Param("p2_edge", float, 0.1, "gray step (image units) across which p2 is halved (p2 / (1 "
          "+ step / p2_edge), at least p1; 0 = constant p2)", min=0.0, max=10.0),
    Param("paths", int, 8, "number of aggregation directions: 4 (horizontal and vertical) or 8 "
          "(and the diagonals)", choices=None, min=4, max=8),
    Param("uniqueness", float, 10.0, "drop a winner unless every disparity outside +-1 of it "
          "costs this many percent more (0 = keep all)", min=0.0, max=99.0),
    Param("subpixel", bool, True, "parabola sub-pixel refinement of the winner"),
    Param("lr_check", bool, True, "left-right consistency check: drop pixels whose right-view "
          "winner disagrees"),
) + tuple(p for p in POST_PARAMS if p.name != "lr_check") + tuple(
    p for p in RANGE_PARAMS if p.name not in ("color", "equalize"))


def _median_default(params):
    import dataclasses
    return tuple(dataclasses.replace(p, default=5) if p.name == "median" else p
                 for p in params)


PARAMS = _median_default(PARAMS)


def match(left, right, min_disparity, max_disparity, params=None, progress=None,
          cancelled=None):
    """Semi-global matching of a rectified pair.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) float
        Rectified images (any linear scale: the census cost sees only the order of values).
    min_disparity, max_disparity : int
        Inclusive disparity range (pixels).
    params : dict
        Values of :data:`PARAMS` (missing ones take their defaults).

    Returns
    -------
    disp : (H, W) float32
        Disparity in pixels (x_left - x_right), NaN where none.
    extras : dict
        ``disp_raw`` (after the uniqueness test, before the left-right check and the filling),
        ``disp_right`` (integer right-view winner), ``p1``, ``p2`` (the penalties used).
    """
    p = defaults(PARAMS, **(params or {}))
    if p["paths"] not in (4, 8):
        raise InputError(f"sgm: paths must be 4 or 8, got {p['paths']}")
    for name in ("census_window", "window"):
        if p[name] % 2 == 0:
            raise InputError(f"sgm: {name} must be odd, got {p[name]}")
    L, R, dmin, dmax = prepare(left, right, min_disparity, max_disparity, p)
    H, W = L.shape[:2]
    D = dmax - dmin + 1
    if D > 4096:
        raise InputError(f"sgm: {D} disparities is more than the 4096 it handles; narrow the "
                         "disparity range")
    check_allocation("SGM cost volumes", (H, W, D), 5,
                     "use a smaller image or a narrower disparity range")
    report(progress, 0.0, "census")
    gl, gr = _gray_pair(L, R)
    C = census_cost(gl, gr, dmin, dmax, p["census_window"], p["window"])
    bits = p["census_window"] ** 2 - 1
    scale = 4 if p["window"] > 1 else 1
    p1 = p["p1"] if p["p1"] > 0 else bits * 5.0 / 12.0
    p2 = p["p2"] if p["p2"] > 0 else 4.0 * p1
    p1i, p2i = int(round(p1 * scale)), int(round(p2 * scale))
    if 8 * (255 + p2i) >= 65535:
        raise InputError(f"sgm: p2 = {p2} is too large for the 16-bit path sums; keep p2 below "
                         f"{(65535 // 8 - 255) // scale}")
    check_cancelled(cancelled)
    report(progress, 0.2, "semi-global aggregation")
    S_down = np.empty((H, W, D), np.uint16)
    S_up = np.empty((H, W, D), np.uint16)
    _aggregate(C, gl, p1i, p2i, float(p["p2_edge"]), p["paths"] == 8, S_down, S_up)
    check_cancelled(cancelled)
    report(progress, 0.8, "winner-take-all")
    disp = np.empty((H, W), np.float32)
    disp_r = np.empty((H, W), np.float32)
    disp_lr = np.empty((H, W), np.float32)
    tol = float(p["lr_tolerance"]) if p["lr_check"] else -1.0
    fill = {"none": -1, "background": 0, "nearest": 1}.get(p["fill"])
    if fill is None:
        raise InputError(f"fill mode must be 'none', 'background' or 'nearest', got "
                         f"{p['fill']!r}")
    _select(S_down, S_up, dmin, float(p["uniqueness"]), bool(p["subpixel"]), tol, fill, disp,
            disp_r, disp_lr)
    del S_down, S_up
    # the left-right check and the filling ran row by row in _select
    out = finish(disp_lr, None, dict(p, lr_check=False, fill="none"), L, R, dmin, dmax,
                 subrange(progress, 0.9, 1.0), cancelled)
    report(progress, 1.0, "done")
    return out, {"disp_raw": disp, "disp_right": disp_r, "p1": p1, "p2": p2}


def _gray_pair(L, R):
    """Luminance (H, W) float32 of both images (one parallel call for colour pairs)."""
    if L.ndim == 2:
        return (np.ascontiguousarray(L, np.float32), np.ascontiguousarray(R, np.float32))
    both = np.empty((2,) + L.shape[:2], np.float32)
    _luminance(np.ascontiguousarray(L, np.float32), np.ascontiguousarray(R, np.float32), both)
    return both[0], both[1]


def pair(left, right, min_disparity, max_disparity, params=None, progress=None,
         cancelled=None):
    """Rectified pair -> (H, W) float32 disparity by semi-global matching (NaN where none)."""
    return match(left, right, min_disparity, max_disparity, params, progress, cancelled)[0]


def _register():
    from . import register_pair_method
    register_pair_method("sgm", pair, PARAMS, "semi-global matching (Hirschmüller): census "
                         "cost aggregated along 8 scanline directions, sub-pixel winner, "
                         "uniqueness and left-right checks, background fill, median",
                         "Semi-global matching", match=match,
                         kernels=(_census_volume, _aggregate, _select, postprocess._median))


_register()
