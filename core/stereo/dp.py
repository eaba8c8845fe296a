"""Scanline dynamic programming after Cox, Hingorani, Rao and Maggs (1996).

Each scanline is matched independently as a monotone path through the (left x, right x) grid:
a *match* move pairs left pixel i with right pixel j at cost ``C[y, i, i - j]`` (a windowed
matching cost from :func:`.cost.cost_volume`), an *occluded-left* move leaves left pixel i
unmatched and an *occluded-right* move leaves right pixel j unmatched, each at the occlusion
cost. The path is monotone in both images (the ordering constraint) and stays inside the
disparity band ``min_disparity <= i - j <= max_disparity``; a change of disparity by k pixels
costs k occlusions, which makes the occlusion cost the smoothness weight. Left pixels left
unmatched are occlusions: they are filled from the nearest valid neighbour on the scanline
(the farther one by default, since occluded pixels belong to the background).
"""

import numpy as np
from numba import njit, prange

from ..registry import Param
from ..progress import check_cancelled, report, subrange
from .common import POST_PARAMS, RANGE_PARAMS, defaults, finish, prepare
from .cost import COSTS, cost_volume
from .postprocess import subpixel_refine

_MATCH, _OCC_LEFT, _OCC_RIGHT = 0, 1, 2


@njit(cache=True, nogil=True)
def _dp_row(c, dmin, occ, disp, disp_r, moves, prev, cur):
    """Optimal monotone path of one scanline; c is (W, D)."""
    W, D = c.shape
    inf = np.float32(np.inf)
    # column i = -1: right pixels 0..j already passed are occluded
    for k in range(D):
        j = -1 - dmin - k
        n = min(max(j + 1, 0), W)
        prev[k] = occ * n
    for i in range(W):
        for k in range(D - 1, -1, -1):
            j = i - dmin - k
            best = inf
            mv = _MATCH
            if 0 <= j < W:
                best = prev[k] + c[i, k]
            if k >= 1:
                v = prev[k - 1] + occ
                if v < best:
                    best = v
                    mv = _OCC_LEFT
            if k + 1 < D:
                v = cur[k + 1] + (occ if 0 <= j < W else np.float32(0.0))
                if v < best:
                    best = v
                    mv = _OCC_RIGHT
            if best == inf:            # only reachable by leaving left pixel i unmatched
                best = (prev[k] if k == 0 else prev[k - 1]) + occ
                mv = _OCC_LEFT if k >= 1 else _MATCH
            cur[k] = best
            moves[i, k] = mv
        for k in range(D):
            prev[k] = cur[k]
    # end: right pixels after j are occluded
    bk = 0
    bv = inf
    for k in range(D):
        j = W - 1 - dmin - k
        v = prev[k] + occ * min(max(W - 1 - j, 0), W)
        if v < bv:
            bv = v
            bk = k
    for x in range(W):
        disp[x] = np.nan
        disp_r[x] = np.nan
    i = W - 1
    k = bk
    while i >= 0:
        mv = moves[i, k]
        j = i - dmin - k
        if mv == _MATCH:
            if 0 <= j < W:
                disp[i] = np.float32(dmin + k)
                disp_r[j] = np.float32(dmin + k)
            i -= 1
        elif mv == _OCC_LEFT:
            i -= 1
            k -= 1
        else:
            k += 1
    return bv


@njit(cache=True, nogil=True, parallel=True)
def _dp(vol, dmin, occ, y0, y1, disp, disp_r, energy):
    H, W, D = vol.shape
    for y in prange(y0, y1):
        moves = np.empty((W, D), np.uint8)
        prev = np.empty(D, np.float32)
        cur = np.empty(D, np.float32)
        energy[y] = _dp_row(vol[y], dmin, np.float32(occ), disp[y], disp_r[y], moves, prev, cur)


def scanline_dp(volume, min_disparity, occlusion, progress=None, cancelled=None):
    """Cox et al. scanline DP on a cost volume.

    Parameters
    ----------
    volume : (H, W, D) float32
        Matching cost of disparity ``min_disparity + k`` (lower is better).
    min_disparity : int
    occlusion : float
        Cost of leaving one pixel (left or right) unmatched, in the units of ``volume``.

    Returns
    -------
    disp : (H, W) float32
        Left disparity, NaN at left-occluded pixels.
    disp_right : (H, W) float32
        Right disparity of the matched right pixels (NaN where occluded).
    energy : (H,) float32
        Optimal path cost of each scanline.
    """
    vol = np.ascontiguousarray(volume, dtype=np.float32)
    H, W, D = vol.shape
    disp = np.empty((H, W), np.float32)
    disp_r = np.empty((H, W), np.float32)
    energy = np.empty(H, np.float32)
    step = max(16, H // 8)
    for y0 in range(0, H, step):
        check_cancelled(cancelled)
        _dp(vol, int(min_disparity), float(occlusion), y0, min(H, y0 + step), disp, disp_r,
            energy)
        report(progress, min(H, y0 + step) / H, "scanline DP")
    return disp, disp_r, energy


PARAMS = (
    Param("cost", str, "ad_census", "matching cost of a match move", choices=COSTS),
    Param("window", int, 5, "matching-cost window (odd, pixels)", min=1, max=51),
    Param("occlusion", float, 0.0, "cost of an occluded pixel; 0 = automatic (typical best cost "
          "+ occlusion_factor x typical cost spread)", min=0.0, max=1e6),
    Param("occlusion_factor", float, 0.2, "automatic occlusion cost: weight of the cost spread",
          min=0.0, max=10.0),
    Param("subpixel", bool, False, "parabola sub-pixel refinement at the matched disparity (off by "
          "default: on the saturating robust costs the parabola is noisy; refine=variational "
          "gives smooth sub-pixel depth)"),
) + tuple(p for p in POST_PARAMS if p.name not in ("lr_check", "lr_tolerance")) + RANGE_PARAMS


def auto_occlusion(vol, factor=0.2):
    """Default occlusion cost: the typical best cost plus ``factor`` times the typical spread
    (max - min over the disparities) of a pixel's costs, from a sample of 4000 pixels.

    A match replaces two occlusions, so the occlusion cost must exceed half a typical correct
    match; above that it acts as the price of a unit disparity jump.

    Only informative pixels count (cost spread above 1 % of the 99th percentile): on a render
    of an object against a black world most pixels have the same cost at every disparity, and
    their zero spread would set the cost near zero, so that the whole object ended occluded.
    """
    H, W, D = vol.shape
    rng = np.random.default_rng(0)
    s = vol[rng.integers(0, H, 4000), rng.integers(0, W, 4000)]
    spread = s.max(axis=1) - s.min(axis=1)
    informative = spread > 0.01 * float(np.percentile(spread, 99))
    if informative.sum() < 1000:
        # mostly flat images: draw the sample from the informative pixels of the whole volume
        full = vol.max(axis=2) - vol.min(axis=2)
        ys, xs = np.nonzero(full > 0.01 * float(np.percentile(full, 99)))
        if len(ys):
            pick = rng.integers(0, len(ys), 4000)
            s = vol[ys[pick], xs[pick]]
            spread = s.max(axis=1) - s.min(axis=1)
            informative = np.ones(len(s), bool)
    if informative.any():
        s, spread = s[informative], spread[informative]
    lo = float(np.median(s.min(axis=1)))
    return max(lo + factor * float(np.median(spread)), 1e-6)


def match(left, right, min_disparity, max_disparity, params=None, progress=None,
          cancelled=None):
    """Scanline DP stereo; returns (disparity (H, W) float32 NaN where none, extras)."""
    p = defaults(PARAMS, **(params or {}))
    L, R, dmin, dmax = prepare(left, right, min_disparity, max_disparity, p)
    vol = cost_volume(L, R, dmin, dmax, p["cost"], p["window"],
                      progress=subrange(progress, 0, 0.4), cancelled=cancelled)
    occ = p["occlusion"] if p["occlusion"] > 0 else auto_occlusion(vol, p["occlusion_factor"])
    disp, disp_r, energy = scanline_dp(vol, dmin, occ, subrange(progress, 0.4, 0.9), cancelled)
    occluded = np.isnan(disp)
    if p["subpixel"]:
        disp = subpixel_refine(vol, disp, dmin)
    out = finish(disp, None, p, L, R, dmin, dmax, subrange(progress, 0.9, 1.0), cancelled)
    return out, {"energy": float(energy.sum()), "occluded": occluded, "occlusion_cost": occ,
                 "disp_right": disp_r}


def pair(left, right, min_disparity, max_disparity, params=None, progress=None,
         cancelled=None):
    """Rectified pair -> (H, W) float32 disparity by Cox et al. scanline DP (NaN where none)."""
    return match(left, right, min_disparity, max_disparity, params, progress, cancelled)[0]


def _register():
    from . import register_pair_method
    from .cost import _census, _strips
    from .postprocess import _fill
    register_pair_method("dp", pair, PARAMS, "scanline dynamic programming (Cox et al.): "
                         "match / occlusion moves, ordering constraint, disparity band",
                         "Scanline DP", match=match, kernels=(_dp, _strips, _census, _fill))


_register()
