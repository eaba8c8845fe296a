"""Coarse-to-fine stereo on a Gaussian pyramid.

The pair is reduced ``levels`` times (Gaussian 5x5, then every second pixel). At the top the
full (reduced) disparity range is searched by window matching; at each finer level the
disparity is doubled and upsampled, and each pixel searches only a narrow band
``2 d_coarse +- band`` around it. The band costs are *residual* volumes
``C[y, x, r] = cost(x, x - d0(x) - r)`` aggregated by running box sums, so the work per level
is proportional to the band, not to the disparity range.
"""

import math

import numpy as np
from numba import njit, prange

from ..progress import check_cancelled, report, subrange
from ..registry import Param
from .common import POST_PARAMS, RANGE_PARAMS, defaults, finish, prepare
from .cost import _Inputs, _cost_col, box_filter_volume, box_wta, check_window
from .postprocess import median_filter


@njit(cache=True, nogil=True, parallel=True)
def _band_costs(kind, Lp, Rv, CL, CRv, P, d0, band, lam_ad, lam_c, out):
    C, H, W = Lp.shape
    Wp = Rv.shape[2]
    nb = 2 * band + 1
    for y in prange(H):
        e = np.empty(nb, np.float32)
        for x in range(W):
            base = Wp - 1 - P + (d0[y, x] - band) - x
            _cost_col(kind, Lp, Rv, CL, CRv, y, x, base, nb, lam_ad, lam_c, e)
            for k in range(nb):
                out[y, x, k] = e[k]


def band_search(left, right, d0, band, cost="census", window=9, subpixel=True):
    """Best disparity of each pixel within ``d0 +- band``.

    Parameters
    ----------
    left, right : (H, W[, C]) float32
    d0 : (H, W) int
        Predicted disparity of each pixel.
    band : int
        Half width of the search band (pixels).

    Returns
    -------
    (H, W) float32 disparity.
    """
    d0 = np.ascontiguousarray(d0, dtype=np.int64)
    H, W = d0.shape
    lo, hi = int(d0.min()) - band, int(d0.max()) + band
    inp = _Inputs(left, right, cost, 1, lo, hi)
    nb = 2 * band + 1
    vol = np.empty((H, W, nb), np.float32)
    _band_costs(inp.kind, inp.Lp, inp.Rv, inp.CL, inp.CRv, inp.P, d0, int(band), inp.lam_ad,
                inp.lam_c, vol)
    if window > 1:
        vol = box_filter_volume(vol, window // 2)
    k = np.argmin(vol, axis=2)
    d = (d0 - band + k).astype(np.float32)
    if subpixel:
        kk = np.clip(k, 1, nb - 2)
        c0 = np.take_along_axis(vol, kk[:, :, None], 2)[:, :, 0]
        cm = np.take_along_axis(vol, kk[:, :, None] - 1, 2)[:, :, 0]
        cp = np.take_along_axis(vol, kk[:, :, None] + 1, 2)[:, :, 0]
        den = cm - 2 * c0 + cp
        with np.errstate(divide="ignore", invalid="ignore"):
            off = np.where(den > 1e-12, 0.5 * (cm - cp) / den, 0.0)
        inner = (k >= 1) & (k <= nb - 2)
        d = d + np.where(inner, np.clip(off, -0.5, 0.5), 0.0).astype(np.float32)
    return d


def pyramid(img, levels):
    """Gaussian pyramid [full, 1/2, 1/4, ...] of ``levels + 1`` float32 images."""
    import cv2
    out = [np.ascontiguousarray(img, np.float32)]
    for _ in range(levels):
        out.append(cv2.pyrDown(out[-1]).astype(np.float32))
    return out


def auto_levels(width, height, dmin, dmax, top_range=24, min_size=48):
    """Pyramid levels so that the top-level disparity range is at most ``top_range`` pixels
    (and the top image keeps at least ``min_size`` pixels a side)."""
    n = 0
    while (dmax - dmin) / 2 ** n > top_range and min(width, height) / 2 ** (n + 1) >= min_size:
        n += 1
    return n


PARAMS = (
    Param("cost", str, "ad_census", "matching cost", choices=("ssd", "sad", "census",
                                                              "ad_census")),
    Param("window", int, 7, "matching window (odd, pixels)", min=1, max=51),
    Param("levels", int, 0, "pyramid levels below full resolution (0 = automatic: top-level "
          "range <= 24 px)", min=0, max=8),
    Param("band", int, 2, "search band at each finer level: +- pixels around the upsampled "
          "disparity", min=1, max=16),
    Param("subpixel", bool, True, "parabola sub-pixel refinement at the finest level"),
    Param("coarse_median", int, 5, "median filter of each coarse disparity before it is "
          "upsampled (1 = off)", min=1, max=15),
) + tuple(p for p in POST_PARAMS if p.name not in ("lr_check", "lr_tolerance")) + RANGE_PARAMS


def match(left, right, min_disparity, max_disparity, params=None, progress=None,
          cancelled=None):
    """Coarse-to-fine stereo; returns (disparity (H, W) float32, extras with ``levels``)."""
    p = defaults(PARAMS, **(params or {}))
    L, R, dmin, dmax = prepare(left, right, min_disparity, max_disparity, p)
    window = check_window(p["window"])
    H, W = L.shape[:2]
    n = p["levels"] or auto_levels(W, H, dmin, dmax)
    pl, pr = pyramid(L, n), pyramid(R, n)
    s = 2 ** n
    lo, hi = int(math.floor(dmin / s)) - 1, int(math.ceil(dmax / s)) + 1
    wtop = pl[-1].shape[1]
    lo, hi = max(lo, -(wtop - 2)), min(hi, wtop - 2)
    d, *_ = box_wta(pl[-1], pr[-1], lo, hi, p["cost"], window,
                    subpixel=p["subpixel"] and n == 0, want_right=False)
    report(progress, 1.0 / (n + 1), "coarse-to-fine: top level")
    for lev in range(n - 1, -1, -1):
        check_cancelled(cancelled)
        h, w = pl[lev].shape[:2]
        if p["coarse_median"] > 1:      # isolated coarse errors would steer the whole band
            d = median_filter(d, p["coarse_median"] | 1)
        up = np.repeat(np.repeat(d, 2, axis=0), 2, axis=1)[:h, :w]
        if up.shape != (h, w):
            up = np.pad(up, ((0, h - up.shape[0]), (0, w - up.shape[1])), mode="edge")
        scale = 2 ** lev
        d0 = np.clip(np.round(2 * up), math.floor(dmin / scale) - 1,
                     math.ceil(dmax / scale) + 1).astype(np.int64)
        d = band_search(pl[lev], pr[lev], d0, p["band"], p["cost"], window,
                        subpixel=p["subpixel"] and lev == 0)
        report(progress, (n - lev + 1) / (n + 1), f"coarse-to-fine: level {lev}")
    d = np.clip(d, dmin, dmax).astype(np.float32)
    out = finish(d, None, p, L, R, dmin, dmax, subrange(progress, 0.95, 1.0), cancelled)
    return out, {"levels": n}


def pair(left, right, min_disparity, max_disparity, params=None, progress=None,
         cancelled=None):
    """Rectified pair -> (H, W) float32 disparity by coarse-to-fine band search."""
    return match(left, right, min_disparity, max_disparity, params, progress, cancelled)[0]


def _register():
    from . import register_pair_method
    register_pair_method("coarse_to_fine", pair, PARAMS, "Gaussian pyramid: full search at the "
                         "top, narrow band at each finer level", "Coarse to fine", match=match)


_register()
