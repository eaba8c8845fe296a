"""Projector patterns: Gray code (with inverses), phase-shifted sinusoids, random patterns,
and their per-pixel decoding.

A pattern is described by a small dict of keys (stored with each frame in ``capture.json``)
from which :func:`pattern_image` rebuilds the projector image, so a capture needs no pattern
files:

``{"pattern": "white"}`` / ``{"pattern": "black"}``
    full and no illumination (the per-pixel reference range).
``{"pattern": "gray", "axis": "x" | "y", "bit": b, "bits": n, "inverse": bool}``
    bit ``b`` (0 = most significant) of the reflected binary code of the projector column
    (``x``) or row (``y``).
``{"pattern": "phase", "axis": "x" | "y", "shift": k, "shifts": N, "period": P}``
    ``0.5 + 0.5 cos(2 pi u / P - 2 pi k / N)`` at projector pixel ``u`` (column or row).
``{"pattern": "random", "seed": s, "index": t, "block": b}``
    uniform random values in blocks of ``b`` x ``b`` projector pixels.

Projector pixel (0, 0) is the centre of the top-left pixel, as for cameras.
"""

import math

import numpy as np
from numba import njit, prange

from ..errors import InputError


def gray_bits(n):
    """Bits needed to code ``n`` columns or rows."""
    if n < 2:
        raise InputError(f"a Gray code needs at least 2 columns or rows, got {n}")
    return int(math.ceil(math.log2(n)))


def gray_encode(i):
    """Reflected binary (Gray) code of non-negative integers."""
    i = np.asarray(i, np.int64)
    return i ^ (i >> 1)


def gray_decode(g):
    """Integers from their Gray codes (prefix XOR)."""
    b = np.asarray(g, np.int64).copy()
    shift = 1
    while shift < 64:
        b ^= b >> shift
        shift <<= 1
    return b


def structured_light_sequence(width, height, axes=("x",), phase_shifts=4, period=16.0):
    """The frame keys of a structured-light capture, in order.

    Parameters
    ----------
    width, height : int
        Projector resolution (pixels).
    axes : tuple of "x", "y"
        Gray code for columns (x) and / or rows (y).
    phase_shifts : int
        Number of phase-shifted sinusoids along x (0 = none; otherwise at least 3).
    period : float
        Sinusoid period (projector pixels).

    Returns
    -------
    list of dict
        ``white``, ``black``, then per axis the Gray bits each followed by its inverse, then
        the phase shifts.
    """
    if phase_shifts and phase_shifts < 3:
        raise InputError(f"phase shifting needs at least 3 shifts, got {phase_shifts}")
    if period < 2:
        raise InputError(f"the sinusoid period must be at least 2 projector pixels, got {period}")
    seq = [{"pattern": "white"}, {"pattern": "black"}]
    for axis in axes:
        if axis not in ("x", "y"):
            raise InputError(f"Gray-code axis must be 'x' or 'y', got {axis!r}")
        n = gray_bits(width if axis == "x" else height)
        for b in range(n):
            for inv in (False, True):
                seq.append({"pattern": "gray", "axis": axis, "bit": b, "bits": n, "inverse": inv})
    for k in range(int(phase_shifts)):
        seq.append({"pattern": "phase", "axis": "x", "shift": k, "shifts": int(phase_shifts),
                    "period": float(period)})
    return seq


def random_sequence(count, block=2, seed=0):
    """Frame keys of ``count`` random patterns (spacetime stereo)."""
    return [{"pattern": "random", "seed": int(seed), "index": t, "block": int(block)}
            for t in range(int(count))]


def pattern_image(keys, width, height):
    """(height, width) float32 projector image in [0, 1] described by ``keys``."""
    kind = keys.get("pattern")
    if kind == "white":
        return np.ones((height, width), np.float32)
    if kind == "black":
        return np.zeros((height, width), np.float32)
    if kind == "gray":
        axis, b, n = keys["axis"], int(keys["bit"]), int(keys["bits"])
        idx = np.arange(width if axis == "x" else height)
        bit = ((gray_encode(idx) >> (n - 1 - b)) & 1).astype(np.float32)
        if keys.get("inverse"):
            bit = 1.0 - bit
        img = np.broadcast_to(bit[None, :], (height, width)) if axis == "x" else \
            np.broadcast_to(bit[:, None], (height, width))
        return np.ascontiguousarray(img, dtype=np.float32)
    if kind == "phase":
        axis = keys.get("axis", "x")
        idx = np.arange(width if axis == "x" else height, dtype=np.float64)
        k, N, P = int(keys["shift"]), int(keys["shifts"]), float(keys["period"])
        s = (0.5 + 0.5 * np.cos(2 * np.pi * idx / P - 2 * np.pi * k / N)).astype(np.float32)
        img = np.broadcast_to(s[None, :], (height, width)) if axis == "x" else \
            np.broadcast_to(s[:, None], (height, width))
        return np.ascontiguousarray(img, dtype=np.float32)
    if kind == "random":
        blk = max(1, int(keys.get("block", 1)))
        rng = np.random.default_rng([int(keys.get("seed", 0)), int(keys["index"])])
        small = rng.random((-(-height // blk), -(-width // blk))).astype(np.float32)
        return np.ascontiguousarray(np.repeat(np.repeat(small, blk, 0), blk, 1)[:height, :width])
    raise InputError(f"unknown pattern {kind!r}; patterns are white, black, gray, phase, random")


# --- decoding --------------------------------------------------------------------------------
@njit(cache=True, nogil=True, parallel=True)
def _decode_gray(pos, neg, white, black, min_contrast, min_bit, code, margin, valid):
    n, H, W = pos.shape
    for y in prange(H):
        for x in range(W):
            rng = white[y, x] - black[y, x]
            code[y, x] = -1
            margin[y, x] = 0.0
            if not rng > min_contrast:
                valid[y, x] = False
                continue
            b = 0
            worst = np.float32(1e30)
            for k in range(n):
                d = pos[k, y, x] - neg[k, y, x]
                bit = 1 if d > 0 else 0
                b = (b << 1) | (bit ^ (b & 1))
                m = abs(d) / rng
                if m < worst:
                    worst = m
            code[y, x] = b
            margin[y, x] = worst
            valid[y, x] = worst >= min_bit


def decode_gray(patterns, inverses, white, black, min_contrast=0.02, min_bit_contrast=0.02):
    """Per-pixel Gray-code decoding with the pattern-versus-inverse threshold.

    Parameters
    ----------
    patterns, inverses : (n, H, W) float
        Camera images of the n bit patterns (most significant first) and of their inverses.
    white, black : (H, W) float
        Images under full and no projector light.
    min_contrast : float
        A pixel is lit when ``white - black`` exceeds this (image units); unlit pixels (in the
        projector's shadow, or too dark) are masked.
    min_bit_contrast : float
        A pixel is ambiguous when some bit's ``|pattern - inverse|`` is below this fraction of
        its ``white - black`` (a stripe edge inside the pixel, or interreflection); ambiguous
        pixels are masked.

    Returns
    -------
    index : (H, W) int64
        Decoded projector column or row index (-1 where unlit).
    valid : (H, W) bool
        Lit and unambiguous pixels.
    margin : (H, W) float32
        The smallest ``|pattern - inverse| / (white - black)`` over the bits (0..1).
    """
    P = np.ascontiguousarray(patterns, np.float32)
    N = np.ascontiguousarray(inverses, np.float32)
    if P.ndim != 3 or P.shape != N.shape:
        raise InputError(f"patterns and inverses must both be (n, H, W), got {P.shape} and "
                         f"{N.shape}")
    Wt = np.ascontiguousarray(white, np.float32)
    Bk = np.ascontiguousarray(black, np.float32)
    if Wt.shape != P.shape[1:] or Bk.shape != P.shape[1:]:
        raise InputError("white and black images must match the pattern images in size")
    if P.shape[0] > 62:
        raise InputError(f"{P.shape[0]} bits are more than a 64-bit code holds")
    H, W = Wt.shape
    code = np.empty((H, W), np.int64)
    margin = np.empty((H, W), np.float32)
    valid = np.empty((H, W), np.bool_)
    _decode_gray(P, N, Wt, Bk, np.float32(min_contrast), np.float32(min_bit_contrast), code,
                 margin, valid)
    return code, valid, margin


def decode_phase(images, period):
    """Wrapped projector coordinate from N >= 3 equally shifted sinusoids.

    ``I_k = A + B cos(2 pi u / P - 2 pi k / N)``; the phase is
    ``atan2(sum I_k sin d_k, sum I_k cos d_k)`` with ``d_k = 2 pi k / N``.

    Parameters
    ----------
    images : (N, H, W) float
        Camera images of shifts k = 0 .. N-1.
    period : float
        Period P (projector pixels).

    Returns
    -------
    u_wrapped : (H, W) float64
        Projector coordinate modulo P, in [0, P).
    modulation : (H, W) float32
        ``B / A`` (fringe contrast; 0 where nothing is lit).
    """
    I = np.asarray(images, np.float64)
    if I.ndim != 3 or I.shape[0] < 3:
        raise InputError(f"phase decoding needs (N >= 3, H, W) images, got {I.shape}")
    N = I.shape[0]
    d = 2 * np.pi * np.arange(N) / N
    s = np.tensordot(np.sin(d), I, axes=1)
    c = np.tensordot(np.cos(d), I, axes=1)
    phi = np.mod(np.arctan2(s, c), 2 * np.pi)
    A = I.mean(axis=0)
    B = 2.0 / N * np.hypot(s, c)
    with np.errstate(divide="ignore", invalid="ignore"):
        mod = np.where(A > 0, B / A, 0.0).astype(np.float32)
    return phi / (2 * np.pi) * period, mod


def unwrap_with_gray(u_wrapped, coarse, period):
    """Absolute sub-pixel coordinate from the wrapped phase and a coarse integer index.

    ``u = u_wrapped + P round((coarse - u_wrapped) / P)``: correct while the coarse index is
    within half a period of the truth (a Gray code is within one pixel).

    Returns
    -------
    (H, W) float64 projector coordinate (pixels).
    """
    uw = np.asarray(u_wrapped, np.float64)
    c = np.asarray(coarse, np.float64)
    return uw + period * np.round((c - uw) / period)
