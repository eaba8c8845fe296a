"""Scoring a disparity map against ground truth, as in the Middlebury evaluation.

A pixel is *bad* when |d - d_gt| > t; pixels without an estimate (NaN / inf) count as bad.
Rates are fractions (0..1) over the non-occluded mask (``nonocc``) and over all pixels with
known ground truth (``all``); an optional border is left out (the official Tsukuba scoring
ignores 18 pixels).
"""

import os

import numpy as np

from ..errors import InputError


def _check(disp, gt):
    d = np.asarray(disp, np.float32)
    g = np.asarray(gt, np.float32)
    if d.shape != g.shape or d.ndim != 2:
        raise InputError(f"disparity {d.shape} and ground truth {g.shape} must be (H, W) images "
                         "of the same size")
    return d, g


def _region(g, mask, border):
    known = np.isfinite(g)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != g.shape:
            raise InputError(f"mask {m.shape} does not match the ground truth {g.shape}")
        known &= m.astype(bool)
    if border > 0:
        b = np.zeros_like(known)
        b[border:-border, border:-border] = True
        known &= b
    return known


def bad_pixel_rate(disp, gt, mask=None, threshold=1.0, border=0):
    """Fraction of pixels in the region whose error exceeds ``threshold`` (invalid = bad).

    Parameters
    ----------
    disp, gt : (H, W) float
        Estimated and true disparity (pixels); NaN / inf in ``gt`` = unknown, left out.
    mask : (H, W) bool, optional
        Region to score (e.g. the non-occluded mask); default all known pixels.
    threshold : float
        Error threshold t (pixels).
    border : int
        Pixels left out at each image edge.

    Returns
    -------
    float in [0, 1].
    """
    d, g = _check(disp, gt)
    region = _region(g, mask, int(border))
    n = int(region.sum())
    if n == 0:
        raise InputError("the scoring region is empty (no known ground truth inside the mask)")
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(d - g) <= threshold)
    return float((bad & region).sum()) / n


def error_map(disp, gt):
    """(H, W) float32 |d - d_gt| (inf where there is no estimate, NaN where no ground truth)."""
    d, g = _check(disp, gt)
    e = np.abs(d - g)
    e[~np.isfinite(d) & np.isfinite(g)] = np.inf
    e[~np.isfinite(g)] = np.nan
    return e.astype(np.float32)


def error_image(disp, gt, threshold=1.0, mask=None):
    """(H, W, 3) float32 picture of the errors: gray = good (brightness = true disparity),
    red = bad in the mask, dark red = bad outside it (occluded), blue = no estimate,
    black = no ground truth."""
    d, g = _check(disp, gt)
    e = error_map(d, g)
    known = np.isfinite(g)
    gmax = float(np.nanmax(np.where(known, g, np.nan))) if known.any() else 1.0
    base = np.where(known, 0.2 + 0.6 * np.nan_to_num(g) / max(gmax, 1e-9), 0.0)
    img = np.repeat(base[:, :, None], 3, axis=2).astype(np.float32)
    m = np.ones_like(known) if mask is None else np.asarray(mask, bool)
    with np.errstate(invalid="ignore"):
        bad = known & (e > threshold) & np.isfinite(e)
    miss = known & np.isinf(e)
    img[bad & m] = (1.0, 0.1, 0.1)
    img[bad & ~m] = (0.5, 0.05, 0.05)
    img[miss] = (0.1, 0.3, 1.0)
    return img


def evaluate(disp, gt, nonocc=None, threshold=1.0, border=0):
    """Middlebury-style scores.

    Returns
    -------
    dict with ``bad_nonocc`` and ``bad_all`` (fractions), ``mae_nonocc`` and ``mae_all``
    (mean |error| in pixels over the valid estimates), ``invalid`` (fraction of known pixels
    without an estimate), ``threshold`` and ``border``.
    """
    d, g = _check(disp, gt)
    out = {"threshold": float(threshold), "border": int(border)}
    for name, m in (("nonocc", nonocc), ("all", None)):
        if name == "nonocc" and m is None:
            continue
        region = _region(g, m, int(border))
        out[f"bad_{name}"] = bad_pixel_rate(d, g, m, threshold, border)
        e = np.abs(d - g)[region & np.isfinite(d)]
        out[f"mae_{name}"] = float(e.mean()) if e.size else float("nan")
    region = _region(g, None, int(border))
    out["invalid"] = float((~np.isfinite(d) & region).sum()) / max(1, int(region.sum()))
    return out


def load_middlebury(folder, right="right.png", gray=False):
    """Read a Middlebury reference folder (``left.png``, ``right.png``, ``disp_left.pfm``,
    ``nonocc_left.png``).

    Returns
    -------
    dict with ``left``, ``right`` (H, W, 3) float32 in [0, 1] (or (H, W) when ``gray``),
    ``gt`` (H, W) float32 (NaN = unknown) and ``nonocc`` (H, W) bool.
    """
    from ..io.images import read_image
    from ..io.pfm import read_pfm
    folder = os.fspath(folder)
    gt = read_pfm(os.path.join(folder, "disp_left.pfm"))
    gt = np.where(np.isfinite(gt), gt, np.nan).astype(np.float32)
    return {
        "left": read_image(os.path.join(folder, "left.png"), gray=gray),
        "right": read_image(os.path.join(folder, right), gray=gray),
        "gt": gt,
        "nonocc": read_image(os.path.join(folder, "nonocc_left.png"), gray=True) > 0.5,
    }
