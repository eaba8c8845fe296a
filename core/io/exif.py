"""The few EXIF fields structure from motion needs, read from a JPEG without a dependency.

A JPEG's APP1 segment ``Exif\\0\\0`` holds a TIFF structure: IFD0 (``Orientation``, ``Make``,
``Model``) and the Exif IFD it points to (``FocalLength``, ``FocalLengthIn35mmFilm``,
``FocalPlaneXResolution`` / ``ResolutionUnit``, ``PixelXDimension``). Anything malformed reads
as "no EXIF": the caller falls back to its defaults, a photo is never refused for its EXIF.
"""

import math
import os
import struct

#: The diagonal of a 36 x 24 mm frame: "35 mm equivalent" focal lengths scale by the diagonal.
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)

_TAGS = {0x0112: "orientation", 0x010F: "make", 0x0110: "model", 0x8769: "_exif_ifd",
         0x920A: "focal_mm", 0xA405: "focal_35mm", 0xA20E: "focal_plane_x_res",
         0xA210: "focal_plane_unit", 0xA002: "pixel_x_dimension", 0xA003: "pixel_y_dimension"}
_SIZES = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 7: 1, 9: 4, 10: 8}
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0}       # FocalPlaneResolutionUnit: inch, cm, mm


def _app1(data):
    """The TIFF bytes of a JPEG's Exif APP1 segment, or None."""
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in (0xD9, 0xDA):                 # end of image / start of scan: no more headers
            return None
        length = struct.unpack(">H", data[i + 2:i + 4])[0]
        seg = data[i + 4:i + 2 + length]
        if marker == 0xE1 and seg[:6] == b"Exif\x00\x00":
            return seg[6:]
        i += 2 + length
    return None


def _read_ifd(tiff, offset, endian, out):
    n = struct.unpack(endian + "H", tiff[offset:offset + 2])[0]
    for k in range(min(n, 512)):
        e = offset + 2 + 12 * k
        tag, typ, count = struct.unpack(endian + "HHI", tiff[e:e + 8])
        name = _TAGS.get(tag)
        if name is None or typ not in _SIZES:
            continue
        size = _SIZES[typ] * count
        val = tiff[e + 8:e + 12] if size <= 4 else \
            tiff[struct.unpack(endian + "I", tiff[e + 8:e + 12])[0]:][:size]
        if len(val) < min(size, 4):
            continue
        if typ == 2:
            out[name] = val[:count].split(b"\x00")[0].decode("latin-1").strip()
        elif typ == 3:
            out[name] = struct.unpack(endian + "H", val[:2])[0]
        elif typ in (4, 9):
            out[name] = struct.unpack(endian + ("I" if typ == 4 else "i"), val[:4])[0]
        elif typ in (5, 10):
            num, den = struct.unpack(endian + ("II" if typ == 5 else "ii"), val[:8])
            if den:
                out[name] = num / den


def read_exif(path):
    """EXIF fields of a JPEG file (an empty dict for other files or unreadable EXIF).

    Returns
    -------
    dict
        Some of ``orientation`` (1-8), ``make``, ``model``, ``focal_mm``, ``focal_35mm``,
        ``focal_plane_x_res`` and ``focal_plane_unit``, ``pixel_x_dimension``,
        ``pixel_y_dimension`` (the size the camera wrote, before any downscaling).
    """
    try:
        with open(os.fspath(path), "rb") as f:
            head = f.read(1 << 17)
        tiff = _app1(head)
        if tiff is None or len(tiff) < 8:
            return {}
        endian = {b"II": "<", b"MM": ">"}.get(tiff[:2])
        if endian is None:
            return {}
        out = {}
        _read_ifd(tiff, struct.unpack(endian + "I", tiff[4:8])[0], endian, out)
        sub = out.pop("_exif_ifd", None)
        if isinstance(sub, int) and 0 < sub < len(tiff):
            _read_ifd(tiff, sub, endian, out)
        return out
    except (OSError, struct.error, ValueError, IndexError):
        return {}


def focal_px_from_exif(exif, width, height):
    """Focal length in pixels of an image of ``width`` x ``height`` (as stored), or None.

    From ``FocalLengthIn35mmFilm`` (scaled by the diagonal: f_px = f35 / 43.27 mm x the image
    diagonal in pixels), else from ``FocalLength`` and the sensor's pixel pitch
    (``FocalPlaneXResolution``, referred to ``PixelXDimension`` when the image was resized).
    """
    f35 = exif.get("focal_35mm")
    if isinstance(f35, (int, float)) and f35 > 0:
        return float(f35) / FULL_FRAME_DIAGONAL_MM * math.hypot(width, height)
    fmm, res, unit = exif.get("focal_mm"), exif.get("focal_plane_x_res"), \
        exif.get("focal_plane_unit", 2)
    if isinstance(fmm, float) and fmm > 0 and isinstance(res, float) and res > 0 \
            and unit in _UNIT_MM:
        px_per_mm = res / _UNIT_MM[unit]
        full = exif.get("pixel_x_dimension")
        scale = 1.0
        if isinstance(full, int) and full > 0:   # the resolution refers to the camera's size
            scale = max(width, height) / max(full, exif.get("pixel_y_dimension") or 0)
        return fmm * px_per_mm * scale
    return None


def upright_transform(orientation, width, height):
    """How EXIF ``orientation`` turns a stored image upright.

    Returns
    -------
    Q : (3, 3) rotation
        Stored camera axes -> upright camera axes (a multiple of 90 degrees about the optical
        axis; mirrored orientations are not modelled and return the identity).
    pixel : callable
        ``pixel(uv)`` maps (N, 2) stored pixel positions to upright ones (OpenCV convention).
    size : (int, int)
        Upright (width, height).
    k : int
        Quarter turns counter-clockwise for ``np.rot90`` of the stored pixels.
    """
    import numpy as np
    W, H = int(width), int(height)
    if orientation == 6:     # turn 90 degrees clockwise: u' = H-1-v, v' = u
        return (np.array([[0., -1, 0], [1, 0, 0], [0, 0, 1]]),
                lambda uv: np.stack([H - 1 - uv[:, 1], uv[:, 0]], 1), (H, W), -1)
    if orientation == 8:     # turn 90 degrees counter-clockwise: u' = v, v' = W-1-u
        return (np.array([[0., 1, 0], [-1, 0, 0], [0, 0, 1]]),
                lambda uv: np.stack([uv[:, 1], W - 1 - uv[:, 0]], 1), (H, W), 1)
    if orientation == 3:     # half turn
        return (np.diag([-1., -1, 1]),
                lambda uv: np.stack([W - 1 - uv[:, 0], H - 1 - uv[:, 1]], 1), (W, H), 2)
    return np.eye(3), (lambda uv: np.asarray(uv, float)), (W, H), 0
