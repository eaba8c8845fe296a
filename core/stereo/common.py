"""Parameters and steps shared by every two-view stereo method.

Every method's ``pair`` goes through :func:`prepare` (checks, colour choice) and
:func:`finish` (left-right check, occlusion filling, median filter, optional variational
refinement), so the shared steps behave the same everywhere.
"""

import numpy as np
from numba import njit, prange

from ..registry import Param
from .checks import check_pair

#: Disparity range and input handling (every method).
RANGE_PARAMS = (
    Param("min_disparity", int, -1, "smallest disparity (pixels) for a capture; -1 = from the "
          "object bounds of the rig", min=-1, max=8192),
    Param("max_disparity", int, 0, "largest disparity (pixels) for a capture; 0 = from the "
          "object bounds of the rig", min=0, max=8192),
    Param("color", bool, True, "match all colour channels (off: luminance only)"),
    Param("check_rectified", bool, True, "refuse pairs whose features are vertically offset "
          "(an unrectified pair)"),
    Param("equalize", str, "histogram", "radiometric normalisation of the right image before "
          "matching: none, or histogram (map its histogram onto the left one: undoes exposure "
          "and gain changes)", choices=("none", "histogram")),
)

#: Post-processing (every method).
POST_PARAMS = (
    Param("lr_check", bool, False, "left-right consistency check: drop pixels whose right-view "
          "disparity disagrees"),
    Param("lr_tolerance", float, 1.0, "largest left-right disagreement kept (pixels)",
          min=0.0, max=16.0),
    Param("fill", str, "background", "fill pixels without an estimate from the scanline: "
          "none, background (farther neighbour) or nearest", choices=("none", "background",
                                                                        "nearest")),
    Param("median", int, 1, "median filter size on the result (1 = off)", min=1, max=15),
    Param("refine", str, "none", "refinement after matching: none or variational",
          choices=("none", "variational")),
    Param("refine_iterations", int, 60, "variational refinement: iterations", min=1, max=2000),
    Param("refine_smoothness", float, 2.0, "variational refinement: weight of the robust "
          "smoothness term", min=0.0, max=100.0),
)

#: Local (window) methods: cost aggregation and winner-take-all.
WINDOW_PARAMS = (
    Param("window", int, 9, "matching window size (odd, pixels)", min=1, max=101),
    Param("aggregation", str, "box", "window weights: box, gaussian (sigma) or shifted (best of "
          "the windows containing the pixel)", choices=("box", "gaussian", "shifted")),
    Param("sigma", float, 0.0, "Gaussian window standard deviation (pixels); 0 = window / 4",
          min=0.0, max=50.0),
    Param("subpixel", bool, True, "parabola sub-pixel refinement of the winner"),
    Param("uniqueness", float, 0.0, "drop a winner unless the second best (outside +-1) costs "
          "this many percent more (0 = keep all)", min=0.0, max=100.0),
    Param("save_dsi", bool, False, "keep the disparity-space image (H, W, D) in the result"),
)


def prepare(left, right, min_disparity, max_disparity, params):
    """Checked float32 images (luminance when ``color`` is off) and the integer range."""
    L, R, dmin, dmax = check_pair(left, right, min_disparity, max_disparity,
                                  check_rectified=params.get("check_rectified", True))
    if not params.get("color", True) and L.ndim == 3:
        from .cost import _gray
        L, R = _gray(L), _gray(R)
    if params.get("equalize", "none") == "histogram":
        R = match_histogram(R, L)
    return L, R, dmin, dmax


def match_histogram(image, reference, bins=4096):
    """``image`` with each channel mapped monotonically so that its histogram matches the
    same channel of ``reference`` (float32, same shape as ``image``).

    Cumulative histograms of ``bins`` bins (O(N), no sorting); the mapping is piecewise
    linear between bin edges (``np.interp`` of the image's CDF, then of the reference's
    inverse CDF), evaluated per pixel in one parallel numba pass (within 2e-6 of the same
    steps in numpy, 2-4x faster).
    """
    img = np.asarray(image, np.float32)
    ref = np.asarray(reference, np.float32)
    one = img.ndim == 2
    if one:
        img, ref = img[:, :, None], ref[:, :, None]
    out = np.empty_like(img)
    for c in range(img.shape[2]):
        a, r = img[:, :, c], ref[:, :, c]
        cdfs = []
        los = []
        his = []
        for v in (a, r):
            lo, hi = float(v.min()), float(v.max())
            if hi <= lo:
                hi = lo + 1e-6
            edges = np.histogram_bin_edges(v[:1, :1], bins=bins, range=(lo, hi))
            h = _histogram(np.ascontiguousarray(v), edges)
            cdfs.append(np.concatenate([[0.0], np.cumsum(h, dtype=np.float64)]) / v.size)
            los.append(lo)
            his.append(hi)
        er = np.linspace(los[1], his[1], bins + 1)
        # inverse CDF of the reference: strictly increasing support only
        cr = cdfs[1]
        keep = np.concatenate([[True], np.diff(cr) > 0])
        crk, erk = cr[keep], er[keep]
        start = np.clip(np.searchsorted(crk, cdfs[0], side="right") - 1, 0, len(crk) - 2)
        res = np.empty(a.shape, np.float32)
        _map_histogram(np.ascontiguousarray(a), los[0], his[0], cdfs[0], crk, erk, start, res)
        out[:, :, c] = res
    return np.ascontiguousarray(out[:, :, 0] if one else out)


@njit(cache=True, nogil=True)
def _histogram(v, edges):
    """Counts of ``v`` (2D) in the equal bins ``edges``, exactly as np.histogram with a range
    (the same arithmetic, in the edges' type, and the same corrections at the edges, which
    matter for 8-bit images whose levels fall on bin edges)."""
    bins = edges.shape[0] - 1
    h = np.zeros(bins, np.int64)
    first = edges[0]
    denom = edges[bins] - edges[0]
    nb = edges.dtype.type(bins)
    for y in range(v.shape[0]):
        for x in range(v.shape[1]):
            e = edges.dtype.type(v[y, x])
            j = min(max(int(((e - first) / denom) * nb), 0), bins)
            if j == bins:
                j -= 1
            if e < edges[j]:
                j -= 1
            elif e >= edges[j + 1] and j != bins - 1:
                j += 1
            h[min(max(j, 0), bins - 1)] += 1     # values outside the edges: end bins
    return h


@njit(cache=True, nogil=True, parallel=True)
def _map_histogram(a, lo, hi, cdf, cr, er, start, out):
    """out = interp(interp(a, uniform edges lo..hi, cdf), cr, er) (as np.interp: clamped at
    both ends). The first lookup is arithmetic on the uniform edges; the second scans ``cr``
    (increasing) from ``start[j]``, the last knot at or below cdf[j] of the pixel's bin j,
    which is at most a few knots from the answer."""
    H, W = a.shape
    nb = cdf.shape[0] - 1
    step = (hi - lo) / nb
    n = cr.shape[0]
    for y in prange(H):
        for x in range(W):
            v = np.float64(a[y, x])
            j = int((v - lo) / step)
            j = min(max(j, 0), nb - 1)
            e0 = lo + j * step
            q = cdf[j] + (v - e0) * (cdf[j + 1] - cdf[j]) / step
            q = min(max(q, cdf[0]), cdf[nb])
            if q <= cr[0]:
                out[y, x] = er[0]
            elif q >= cr[n - 1]:
                out[y, x] = er[n - 1]
            else:
                i0 = start[j]
                while cr[i0 + 1] <= q:          # cr[i0] <= q < cr[i0 + 1]
                    i0 += 1
                i1 = i0 + 1
                out[y, x] = er[i0] + (q - cr[i0]) * (er[i1] - er[i0]) / (cr[i1] - cr[i0])


def finish(disp, disp_right, params, left=None, right=None, dmin=0, dmax=0, progress=None,
           cancelled=None):
    """Apply the shared post-processing selected in ``params`` to a left disparity.

    Parameters
    ----------
    disp : (H, W) float32
        Left disparity (NaN where none).
    disp_right : (H, W) float32 or None
        Right-view disparity for the left-right check (skipped when None).
    left, right : images, needed by ``refine="variational"``.

    Returns
    -------
    (H, W) float32 disparity.
    """
    from .postprocess import fill_occlusions, lr_check, median_filter
    d = np.asarray(disp, np.float32)
    if params.get("lr_check", False) and disp_right is not None:
        d = lr_check(d, disp_right, params.get("lr_tolerance", 1.0))
    fill = params.get("fill", "background")
    if fill != "none":
        d = fill_occlusions(d, fill)
    if params.get("median", 1) > 1:
        d = median_filter(d, params["median"] | 1)
    if params.get("refine", "none") == "variational" and left is not None:
        from .variational import refine_variational
        d = refine_variational(left, right, d, iterations=params.get("refine_iterations", 60),
                               smoothness=params.get("refine_smoothness", 2.0),
                               min_disparity=dmin, max_disparity=dmax, progress=progress,
                               cancelled=cancelled)
    return np.ascontiguousarray(d, dtype=np.float32)


def defaults(param_list, **overrides):
    """The default values of ``param_list`` updated by ``overrides`` (a plain dict)."""
    values = {p.name: p.default for p in param_list}
    values.update(overrides)
    return values


def cold_kernels(kernels):
    """The numba kernels (cached dispatchers) among ``kernels`` that have no compiled code
    yet, neither in this process nor in the cache (missing or stale index): their first call
    compiles.

    Reads numba's cache index through its (private) cache object; if that is not available
    the answer is an empty list (no notice rather than a wrong one).
    """
    cold = []
    for f in kernels:
        if getattr(f, "_cache", None) is None or f.signatures:
            continue
        try:
            if not f._cache._cache_file._load_index():
                cold.append(f)
        except Exception:  # noqa: BLE001 - numba internals changed: say nothing
            return []
    return cold


def compile_notice(progress, method, kernels):
    """Tell the user (through ``progress``) that this first call compiles, and roughly how
    long it takes, instead of sitting silent."""
    from ..progress import report
    cold = cold_kernels(kernels)
    if cold:
        report(progress, 0.0, f"{method}: first run, compiling {len(cold)} numba kernels "
               f"(about {10 * len(cold)} s on 2 idle cores, several times that on a busy "
               "machine; cached for later runs)")
