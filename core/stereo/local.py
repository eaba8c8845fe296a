"""Local (window) stereo: a matching cost aggregated over a window, then winner-take-all.

Methods ``ssd``, ``sad``, ``ncc`` and ``census`` differ only in the matching cost
(:mod:`.cost`). With the default box window and no saved DSI the winner is found while the
costs stream through (no cost volume is stored); Gaussian and shifted windows build the volume
(:func:`.cost.cost_volume`).
"""

import numpy as np

from ..progress import subrange
from .common import POST_PARAMS, RANGE_PARAMS, WINDOW_PARAMS, defaults, finish, prepare
from .cost import box_wta, cost_volume
from .postprocess import right_disparity, winner_take_all

PARAMS = WINDOW_PARAMS + POST_PARAMS + RANGE_PARAMS


def match(left, right, min_disparity, max_disparity, cost="ssd", params=None, progress=None,
          cancelled=None):
    """Window matching with the shared post-processing.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) float
        Rectified pair.
    min_disparity, max_disparity : int
        Inclusive disparity range (pixels).
    cost : str
        Matching cost (:data:`.cost.COSTS`).
    params : dict
        Values of :data:`PARAMS` (missing ones take their defaults).

    Returns
    -------
    disp : (H, W) float32
        Disparity, NaN where none.
    extras : dict
        ``cost`` (H, W) winning cost, ``disp_raw`` before post-processing, ``dsi`` when asked.
    """
    p = defaults(PARAMS, **(params or {}))
    L, R, dmin, dmax = prepare(left, right, min_disparity, max_disparity, p)
    opts = {}
    if cost in ("census", "ad_census"):
        opts = dict(census_window=p.get("census_window", 7))
    extras = {}
    if p["aggregation"] == "box" and not p["save_dsi"]:
        disp, best, disp_r, uniq = box_wta(
            L, R, dmin, dmax, cost, p["window"], p["subpixel"], want_right=p["lr_check"],
            want_uniqueness=p["uniqueness"] > 0, progress=subrange(progress, 0, 0.9),
            cancelled=cancelled, **opts)
    else:
        vol = cost_volume(L, R, dmin, dmax, cost, p["window"], p["aggregation"], p["sigma"],
                          progress=subrange(progress, 0, 0.8), cancelled=cancelled, **opts)
        disp, best = winner_take_all(vol, dmin, p["subpixel"])
        disp_r = right_disparity(vol, dmin) if p["lr_check"] else None
        uniq = _uniqueness(vol, disp, dmin) if p["uniqueness"] > 0 else None
        if p["save_dsi"]:
            extras["dsi"] = vol
            extras["dsi_min_disparity"] = dmin
    extras["cost"] = best
    if p["uniqueness"] > 0 and uniq is not None:
        disp = np.where(uniq > 1.0 / (1.0 + p["uniqueness"] / 100.0), np.nan, disp)
    extras["disp_raw"] = disp
    out = finish(disp, disp_r, p, L, R, dmin, dmax, subrange(progress, 0.9, 1.0), cancelled)
    return out, extras


def _uniqueness(vol, disp, dmin):
    k = np.clip(np.round(disp - dmin).astype(np.int64), 0, vol.shape[2] - 1)
    best = np.take_along_axis(vol, k[:, :, None], axis=2)[:, :, 0]
    masked = vol.copy()
    for o in (-1, 0, 1):
        kk = np.clip(k + o, 0, vol.shape[2] - 1)
        np.put_along_axis(masked, kk[:, :, None], np.inf, axis=2)
    second = masked.min(axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(second > 0, best / second, 1.0).astype(np.float32)


def make_pair(cost):
    """The ``pair(left, right, min_disparity, max_disparity, params, progress, cancelled)``
    function of the local method with matching cost ``cost``."""

    def pair(left, right, min_disparity, max_disparity, params=None, progress=None,
             cancelled=None):
        return match(left, right, min_disparity, max_disparity, cost, params, progress,
                     cancelled)[0]

    pair.__name__ = f"{cost}_pair"
    pair.__doc__ = (f"Rectified pair -> (H, W) float32 disparity by window {cost.upper()} "
                    "matching (NaN where none).")
    return pair
