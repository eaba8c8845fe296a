"""Image files as float32 arrays (row 0 at the top, RGB channel order).

EXR holds linear float data; PNG (8 or 16 bit) and JPEG are scaled to [0, 1]. OpenCV reads and
writes single-part EXR once ``OPENCV_IO_ENABLE_OPENEXR`` is set, which this module does before
its first use of cv2.
"""

import os

import numpy as np

from ..errors import FileFormatError
from .atomic import atomic_write_bytes

_READABLE = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff", ".bmp")
_MAX_PIXELS = 1 << 28

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
# OpenCV checks the size a header declares before it allocates (its default allows 2^30 pixels)
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(_MAX_PIXELS))


def _cv2():
    import cv2
    return cv2


def read_image(path, gray=False):
    """Read an image file.

    Parameters
    ----------
    path : str or path
    gray : bool
        Convert colour to luminance (Rec. 709 weights).

    Returns
    -------
    image : (H, W) or (H, W, 3) float32
        Linear values for EXR; integer formats scaled to [0, 1]. Alpha is dropped.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in _READABLE:
        raise FileFormatError(f"{path}: unsupported image type {ext!r} (use one of "
                              f"{', '.join(_READABLE)})")
    if not os.path.isfile(path):
        raise FileFormatError(f"image {path} does not exist")
    cv2 = _cv2()
    data = np.fromfile(path, dtype=np.uint8)
    try:
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    except cv2.error:  # OpenCV refuses a header declaring more than _MAX_PIXELS pixels
        raise FileFormatError(f"{path}: its header declares an image of more than "
                              f"{_MAX_PIXELS} pixels, or is corrupt; ScanLab reads "
                              f"images up to {_MAX_PIXELS} pixels") from None
    if img is None:
        raise FileFormatError(f"{path} is not a readable {ext[1:].upper()} image "
                              "(empty, truncated or corrupt)")
    if img.size > _MAX_PIXELS:
        raise FileFormatError(f"{path}: image of {img.shape} is too large")
    if img.dtype == np.uint8:
        img = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        img = img.astype(np.float32) / 65535.0
    else:
        img = img.astype(np.float32)
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        if img.shape[2] == 3:
            img = img[:, :, ::-1]  # BGR -> RGB
        elif img.shape[2] == 1:
            img = img[:, :, 0]
    img = np.ascontiguousarray(img)
    if gray:
        img = to_gray(img)
    return img


def to_gray(img):
    """(H, W, 3) RGB -> (H, W) luminance (Rec. 709); (H, W) is returned as float32."""
    img = np.asarray(img, dtype=np.float32)
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 3:
        return np.ascontiguousarray(img @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32))
    raise FileFormatError(f"expected an (H, W) or (H, W, 3) image, got shape {img.shape}")


def _encode(ext, img):
    cv2 = _cv2()
    if img.ndim == 3:
        img = img[:, :, ::-1]
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(img))
    if not ok:
        raise FileFormatError(f"OpenCV could not encode a {ext} image of shape {img.shape}")
    return buf.tobytes()


def write_exr(path, img):
    """Write float32 (H, W) or (H, W, 3) linear data as EXR, atomically."""
    atomic_write_bytes(path, _encode(".exr", np.asarray(img, dtype=np.float32)))


def write_png(path, img, bits=8, srgb=False):
    """Write a [0, 1] float image as 8- or 16-bit PNG, atomically.

    Parameters
    ----------
    srgb : bool
        Apply the sRGB transfer curve first (for display copies of linear renders).
    """
    a = np.nan_to_num(np.asarray(img, dtype=np.float32), nan=0.0)
    a = np.clip(a, 0.0, 1.0)
    if srgb:
        a = linear_to_srgb(a)
    if bits == 16:
        q = np.round(a * 65535.0).astype(np.uint16)
    elif bits == 8:
        q = np.round(a * 255.0).astype(np.uint8)
    else:
        raise FileFormatError(f"PNG bit depth must be 8 or 16, got {bits}")
    atomic_write_bytes(path, _encode(".png", q))


def linear_to_srgb(a):
    """The sRGB transfer curve on [0, 1] linear values."""
    a = np.clip(np.asarray(a, dtype=np.float32), 0.0, 1.0)
    return np.where(a <= 0.0031308, 12.92 * a, 1.055 * np.power(a, 1 / 2.4) - 0.055).astype(np.float32)


def srgb_to_linear(a):
    """Inverse of :func:`linear_to_srgb`."""
    a = np.clip(np.asarray(a, dtype=np.float32), 0.0, 1.0)
    return np.where(a <= 0.04045, a / 12.92, np.power((a + 0.055) / 1.055, 2.4)).astype(np.float32)
