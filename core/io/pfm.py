"""PFM (portable float map), Middlebury convention: rows stored bottom-to-top, inf = unknown."""

import os
import re

import numpy as np

from ..errors import FileFormatError
from .atomic import atomic_write_bytes

_MAX_PIXELS = 1 << 28  # refuse absurd header sizes before allocating


def read_pfm(path):
    """Read a PFM file.

    Returns
    -------
    data : (H, W) or (H, W, 3) float32
        Row 0 at the top (the file's bottom-up order is undone).
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as err:
        raise FileFormatError(f"cannot read PFM {path}: {err.strerror}") from None
    m = re.match(rb"(PF|Pf)\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", raw)
    if not m:
        raise FileFormatError(f"{path} is not a PFM file (header must be 'PF' or 'Pf', width, "
                              "height, scale)")
    channels = 3 if m.group(1) == b"PF" else 1
    width, height = int(m.group(2)), int(m.group(3))
    try:
        scale = float(m.group(4))
    except ValueError:
        raise FileFormatError(f"{path}: PFM scale {m.group(4)!r} is not a number") from None
    if width <= 0 or height <= 0 or width * height * channels > _MAX_PIXELS:
        raise FileFormatError(f"{path}: PFM size {width}x{height} is not plausible")
    if scale == 0 or not np.isfinite(scale):
        raise FileFormatError(f"{path}: PFM scale must be a non-zero number")
    need = width * height * channels * 4
    body = raw[m.end():]
    if len(body) < need:
        raise FileFormatError(f"{path}: PFM is truncated ({len(body)} of {need} data bytes)")
    dtype = "<f4" if scale < 0 else ">f4"
    data = np.frombuffer(body[:need], dtype=dtype).astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(data.reshape(shape)[::-1])


def write_pfm(path, data):
    """Write a float image as little-endian PFM (rows bottom-to-top), atomically.

    Parameters
    ----------
    data : (H, W) or (H, W, 3) array
        NaN is written as inf (Middlebury's "unknown").
    """
    a = np.asarray(data, dtype=np.float32)
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise FileFormatError(f"PFM holds (H, W) or (H, W, 3) images, got shape {a.shape}")
    a = np.where(np.isnan(a), np.float32(np.inf), a)
    header = b"%s\n%d %d\n-1.0\n" % (b"PF" if a.ndim == 3 else b"Pf", a.shape[1], a.shape[0])
    atomic_write_bytes(path, header + np.ascontiguousarray(a[::-1]).astype("<f4").tobytes())
