"""Numba helpers shared by the volumetric methods: projection, footprints, box sums, bits.

Cameras are packed as arrays (see :class:`.views.Views`): ``R`` (n, 3, 3), ``t`` (n, 3),
``intr`` (n, 5) = (fx, skew, cx, fy, cy) in pixels, ``ortho`` (n,) uint8 and ``size`` (n, 2)
int32 = (width, height). Pixel (0, 0) is the centre of the top-left pixel.
"""

import math

import numba
import numpy as np

_JIT = dict(cache=True, nogil=True)


@numba.njit(inline="always", **_JIT)
def cam_point(R, t, c, X, Y, Z):
    """World point -> camera-frame (x, y, z) of camera ``c``."""
    x = R[c, 0, 0] * X + R[c, 0, 1] * Y + R[c, 0, 2] * Z + t[c, 0]
    y = R[c, 1, 0] * X + R[c, 1, 1] * Y + R[c, 1, 2] * Z + t[c, 1]
    z = R[c, 2, 0] * X + R[c, 2, 1] * Y + R[c, 2, 2] * Z + t[c, 2]
    return x, y, z


@numba.njit(inline="always", **_JIT)
def to_pixel(intr, ortho, c, x, y, z):
    """Camera-frame point -> pixel (u, v); perspective needs z > 0."""
    if ortho[c]:
        xn, yn = x, y
    else:
        xn, yn = x / z, y / z
    return intr[c, 0] * xn + intr[c, 1] * yn + intr[c, 2], intr[c, 3] * yn + intr[c, 4]


@numba.njit(inline="always", **_JIT)
def half_widths(intr, ortho, c, x, y, z, r):
    """Bound (hu, hv) in pixels on how far the projection of any point within ``r`` metres
    of camera point (x, y, z) lies from the projection of (x, y, z); (-1, -1) when the ball
    reaches the camera plane (perspective)."""
    if ortho[c]:
        return intr[c, 0] * r, intr[c, 3] * r
    if z - r <= 1e-12:
        return -1.0, -1.0
    s = r / (z * (z - r))
    return intr[c, 0] * s * math.sqrt(z * z + x * x), intr[c, 3] * s * math.sqrt(z * z + y * y)


@numba.njit(inline="always", **_JIT)
def face_width(intr, ortho, c, z, half):
    """Half-width (pixels) of a face-on square of half side ``half`` metres at depth z."""
    if ortho[c]:
        return intr[c, 0] * half
    return intr[c, 0] * half / z


@numba.njit(inline="always", **_JIT)
def pixel_span(lo, hi, n):
    """Pixels whose area meets [lo, hi] (pixel i covers [i - 0.5, i + 0.5)), clipped to
    [0, n - 1]; returns (a, b) with a > b when empty."""
    a = int(math.floor(lo + 0.5))
    b = int(math.floor(hi + 0.5))
    if a < 0:
        a = 0
    if b > n - 1:
        b = n - 1
    return a, b


@numba.njit(inline="always", **_JIT)
def centre_span(u, h, n):
    """Pixels whose centres lie in [u - h, u + h] (at least the nearest one), clipped."""
    a = int(math.ceil(u - h))
    b = int(math.floor(u + h))
    if a > b:
        a = int(math.floor(u + 0.5))
        b = a
    if a < 0:
        a = 0
    if b > n - 1:
        b = n - 1
    return a, b


@numba.njit(inline="always", **_JIT)
def box_sum(sat, c, x0, x1, y0, y1):
    """Sum of mask pixels x0..x1, y0..y1 (inclusive) from the integral image ``sat``
    (n, H + 1, W + 1); 0 for an empty box."""
    if x0 > x1 or y0 > y1:
        return 0
    return (sat[c, y1 + 1, x1 + 1] - sat[c, y0, x1 + 1] - sat[c, y1 + 1, x0]
            + sat[c, y0, x0])


@numba.njit(inline="always", **_JIT)
def get_bit(bits, c, y, x):
    return (bits[c, y, x >> 3] >> (x & 7)) & 1


@numba.njit(inline="always", **_JIT)
def set_bit(bits, c, y, x):
    bits[c, y, x >> 3] |= np.uint8(1 << (x & 7))


def integral_images(masks):
    """(n, H, W) uint8 masks -> (n, H + 1, W + 1) int32 integral images."""
    n, h, w = masks.shape
    sat = np.zeros((n, h + 1, w + 1), np.int32)
    np.cumsum(np.cumsum(masks, axis=1, dtype=np.int32), axis=2, out=sat[:, 1:, 1:])
    return sat


def bit_planes(n, h, w):
    """Zeroed occlusion maps: (n, H, ceil(W / 8)) uint8, one bit per pixel."""
    return np.zeros((n, h, (w + 7) // 8), np.uint8)
