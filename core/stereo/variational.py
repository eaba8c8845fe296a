"""Variational refinement of a disparity map.

Minimises ``E(d) = sum psi((R(x - d) - L(x))^2) + alpha sum psi(|grad d|^2)`` with the robust
Charbonnier penalty ``psi(s^2) = sqrt(s^2 + eps^2)``. Around the current estimate ``d_k`` the
data term is linearised, ``R(x - d) ~ R(x - d_k) - R_x(x - d_k) (d - d_k)``; the robust
penalties become weights (lagged diffusivity / iteratively reweighted least squares) and the
resulting sparse linear system is relaxed by red-black Gauss-Seidel sweeps; the image is
re-warped at the new estimate every few sweeps (outer iterations). Usable after any method
(``refine="variational"``) or as the method ``variational``, which runs an initial method first.
"""

import numpy as np
from numba import njit, prange

from ..errors import InputError
from ..progress import check_cancelled, report, subrange
from ..registry import Param
from .common import POST_PARAMS, RANGE_PARAMS, defaults, finish, prepare
from .cost import box_sum


@njit(cache=True, nogil=True, parallel=True)
def _warp(R, d, out, grad):
    """out = R(x - d) (linear), grad = dR/dx at x - d; R is (C, H, W)."""
    C, H, W = R.shape
    for y in prange(H):
        for x in range(W):
            xs = x - d[y, x]
            if xs < 0.0:
                xs = 0.0
            elif xs > W - 1.0:
                xs = W - 1.0
            x0 = int(np.floor(xs))
            if x0 >= W - 1:
                x0 = W - 2
            a = xs - x0
            for c in range(C):
                r0 = R[c, y, x0]
                r1 = R[c, y, x0 + 1]
                out[c, y, x] = r0 + a * (r1 - r0)
                grad[c, y, x] = r1 - r0


@njit(cache=True, nogil=True)
def _psi_prime(s2, eps2):
    return 0.5 / np.sqrt(s2 + eps2)


@njit(cache=True, nogil=True, parallel=True)
def _weights(L, Rw, Rx, d, dk, d_init, eps_d, eps_s, wd, ws_x, ws_y):
    C, H, W = L.shape
    for y in prange(H):
        for x in range(W):
            s = 0.0
            for c in range(C):
                # derivative of R(x - d) with respect to d is -R_x
                rho = Rw[c, y, x] - L[c, y, x] - Rx[c, y, x] * (d[y, x] - dk[y, x])
                s += rho * rho
            wd[y, x] = _psi_prime(s, eps_d * eps_d)
            gx = d[y, x + 1] - d[y, x] if x + 1 < W else 0.0
            gy = d[y + 1, x] - d[y, x] if y + 1 < H else 0.0
            g2 = gx * gx + gy * gy
            w = _psi_prime(g2, eps_s * eps_s)
            ws_x[y, x] = w if x + 1 < W else 0.0
            ws_y[y, x] = w if y + 1 < H else 0.0


@njit(cache=True, nogil=True, parallel=True)
def _data_terms(L, Rw, Rx, dk, wd, A, B):
    """Per-pixel normal-equation terms of the weighted linearised data term."""
    C, H, W = L.shape
    for y in prange(H):
        for x in range(W):
            a = 0.0
            b = 0.0
            for c in range(C):
                gx = -Rx[c, y, x]               # d/dd of R(x - d)
                it = Rw[c, y, x] - L[c, y, x]
                a += gx * gx
                b += gx * (gx * dk[y, x] - it)
            A[y, x] = a * wd[y, x]
            B[y, x] = b * wd[y, x]


@njit(cache=True, nogil=True, parallel=True)
def _sweep(A, B, d, ws_x, ws_y, alpha, lo, hi, color, omega):
    """One red (color 0) or black (1) over-relaxed Gauss-Seidel sweep of the normal equations."""
    H, W = d.shape
    for y in prange(H):
        start = (y + color) % 2
        for x in range(start, W, 2):
            a = A[y, x]
            b = B[y, x]
            if x > 0:
                w = alpha * ws_x[y, x - 1]
                a += w
                b += w * d[y, x - 1]
            if x + 1 < W:
                w = alpha * ws_x[y, x]
                a += w
                b += w * d[y, x + 1]
            if y > 0:
                w = alpha * ws_y[y - 1, x]
                a += w
                b += w * d[y - 1, x]
            if y + 1 < H:
                w = alpha * ws_y[y, x]
                a += w
                b += w * d[y + 1, x]
            if a > 1e-12:
                v = (1.0 - omega) * d[y, x] + omega * (b / a)
                if v < lo[y, x]:
                    v = lo[y, x]
                elif v > hi[y, x]:
                    v = hi[y, x]
                d[y, x] = v


def refine_variational(left, right, disparity, iterations=60, smoothness=2.0, max_change=1.0,
                       min_disparity=None, max_disparity=None, warps=6, eps_data=0.02,
                       eps_smooth=0.05, window=5, progress=None, cancelled=None):
    """Refine a disparity map by robust variational energy minimisation.

    Parameters
    ----------
    left, right : (H, W[, C]) float
        Rectified pair (values in [0, 1]).
    disparity : (H, W) float
        Initial disparity; NaN pixels are filled from the scanline first.
    iterations : int
        Gauss-Seidel sweeps in total (spread over ``warps`` re-linearisations).
    smoothness : float
        Weight alpha of the robust smoothness term (relative to the data term of images in
        [0, 1] with unit-scale gradients: 0.5 is mild, 5 is strong).
    max_change : float
        The refined disparity stays within +- this of the initial one (pixels).
    min_disparity, max_disparity : float, optional
        Clamp to the search range.
    eps_data, eps_smooth : float
        Charbonnier scales of the data (intensity) and smoothness (pixels) penalties.
    window : int
        The linearised data terms are summed over this window (combined local-global, Bruhn
        et al. 2005), which makes them well-posed in weak texture; 1 = pointwise.

    Returns
    -------
    (H, W) float32 refined disparity (NaN where the input could not be filled).
    """
    from .postprocess import fill_occlusions
    d_in = np.asarray(disparity, np.float32)
    L = np.asarray(left, np.float32)
    R = np.asarray(right, np.float32)
    if L.shape[:2] != d_in.shape or R.shape != L.shape:
        raise InputError(f"variational refinement: images {L.shape} / {R.shape} and disparity "
                         f"{d_in.shape} must have the same size")
    Lp = np.ascontiguousarray(np.moveaxis(L if L.ndim == 3 else L[:, :, None], 2, 0))
    Rp = np.ascontiguousarray(np.moveaxis(R if R.ndim == 3 else R[:, :, None], 2, 0))
    nan = ~np.isfinite(d_in)
    d = fill_occlusions(d_in) if nan.any() else d_in.copy()
    still = ~np.isfinite(d)
    d[still] = 0.0
    d = np.ascontiguousarray(d, np.float32)
    d_init = d.copy()
    lo = d_init - np.float32(max_change)
    hi = d_init + np.float32(max_change)
    if min_disparity is not None:
        lo = np.maximum(lo, np.float32(min_disparity))
    if max_disparity is not None:
        hi = np.minimum(hi, np.float32(max_disparity))
    lo = np.ascontiguousarray(lo, np.float32)
    hi = np.ascontiguousarray(np.maximum(hi, lo), np.float32)
    Rw = np.empty_like(Lp)
    Rx = np.empty_like(Lp)
    H, W = d.shape
    wd = np.empty((H, W), np.float32)
    wsx = np.empty((H, W), np.float32)
    wsy = np.empty((H, W), np.float32)
    warps = max(1, min(int(warps), int(iterations)))
    per = max(1, int(iterations) // warps)
    alpha = np.float32(smoothness * 0.01)
    A = np.empty((H, W), np.float32)
    B = np.empty((H, W), np.float32)
    r = int(window) // 2
    for w in range(warps):
        check_cancelled(cancelled)
        dk = d.copy()
        _warp(Rp, dk, Rw, Rx)
        for it in range(per):
            if it % 5 == 0:
                _weights(Lp, Rw, Rx, d, dk, d_init, np.float32(eps_data),
                         np.float32(eps_smooth), wd, wsx, wsy)
                _data_terms(Lp, Rw, Rx, dk, wd, A, B)
                if r > 0:   # combined local-global: data terms summed over a window
                    A = box_sum(A, r, r) / np.float32((2 * r + 1) ** 2)
                    B = box_sum(B, r, r) / np.float32((2 * r + 1) ** 2)
            _sweep(A, B, d, wsx, wsy, alpha, lo, hi, 0, np.float32(1.6))
            _sweep(A, B, d, wsx, wsy, alpha, lo, hi, 1, np.float32(1.6))
        report(progress, (w + 1) / warps, "variational refinement")
    d[still] = np.nan
    return d


INITIAL = ("ssd", "sad", "ncc", "census", "dp", "coarse_to_fine", "gc_expansion", "gc_swap")

PARAMS = (
    Param("initial", str, "dp", "method giving the initial disparity (with its default "
          "parameters)", choices=INITIAL),
    Param("iterations", int, 60, "Gauss-Seidel sweeps", min=1, max=5000),
    Param("smoothness", float, 2.0, "weight of the robust smoothness term", min=0.0, max=100.0),
    Param("max_change", float, 1.0, "largest change from the initial disparity (pixels)",
          min=0.1, max=64.0),
) + tuple(p for p in POST_PARAMS if p.name not in ("lr_check", "lr_tolerance", "refine",
                                                   "refine_iterations", "refine_smoothness")) \
    + RANGE_PARAMS


def match(left, right, min_disparity, max_disparity, params=None, progress=None,
          cancelled=None):
    """Initial method, then variational refinement; returns (disparity, extras)."""
    from ..registry import get
    p = defaults(PARAMS, **(params or {}))
    L, R, dmin, dmax = prepare(left, right, min_disparity, max_disparity, p)
    init = get(p["initial"])
    ip = init.resolve({})
    for k in ("color", "equalize", "fill"):
        if k in ip:
            ip[k] = p[k]
    ip["check_rectified"] = False
    ip["equalize"] = "none"          # already applied by prepare()
    d0 = init.pair(L, R, dmin, dmax, ip, subrange(progress, 0, 0.6), cancelled)
    d = refine_variational(L, R, d0, p["iterations"], p["smoothness"], p["max_change"],
                           dmin, dmax, progress=subrange(progress, 0.6, 0.95),
                           cancelled=cancelled)
    q = dict(p, refine="none")
    out = finish(d, None, q, L, R, dmin, dmax, None, cancelled)
    return out, {"initial": p["initial"], "disp_initial": d0}


def pair(left, right, min_disparity, max_disparity, params=None, progress=None,
         cancelled=None):
    """Rectified pair -> (H, W) float32 disparity: an initial method refined variationally."""
    return match(left, right, min_disparity, max_disparity, params, progress, cancelled)[0]


def _register():
    from . import register_pair_method
    register_pair_method("variational", pair, PARAMS, "variational refinement (linearised "
                         "data term, robust penalties) of an initial method's disparity",
                         "Variational", match=match)


_register()
