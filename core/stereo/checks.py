"""Checks at the boundary of every stereo method: a clear :class:`InputError` for bad pairs."""

import numpy as np

from ..errors import InputError

#: Median |dy| (pixels) of matched features above which a pair is reported as unrectified.
MAX_VERTICAL_DISPARITY = 1.5


def as_image(img, what):
    """(H, W) or (H, W, C) float32 copy-free view of ``img``, checked to be usable."""
    try:
        a = np.asarray(img, dtype=np.float32)
    except (TypeError, ValueError):
        raise InputError(f"{what} is not a numeric image") from None
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim not in (2, 3):
        raise InputError(f"{what} must be an (H, W) or (H, W, C) image, got shape {a.shape}")
    if a.size == 0 or a.shape[0] < 2 or a.shape[1] < 2:
        raise InputError(f"{what} is empty (shape {a.shape}); give an image of at least 2x2 "
                         "pixels")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} contains NaN or inf values; replace them before matching")
    if float(a.max()) - float(a.min()) <= 1e-6 * max(1.0, float(np.abs(a).max())):
        raise InputError(f"{what} is constant (every pixel {float(a.flat[0]):g}); stereo needs "
                         "texture to match")
    return np.ascontiguousarray(a)


def check_pair(left, right, min_disparity, max_disparity, check_rectified=True):
    """Validate a rectified pair and its disparity range.

    Parameters
    ----------
    left, right : array
        Images of the same shape and channel count.
    min_disparity, max_disparity : int
        Inclusive range (pixels); it must fit in the image width.
    check_rectified : bool
        Match ORB features and refuse the pair when their median vertical offset exceeds
        :data:`MAX_VERTICAL_DISPARITY` pixels.

    Returns
    -------
    left, right : float32 arrays, (H, W) or (H, W, C)
    min_disparity, max_disparity : int
    """
    L = as_image(left, "the left image")
    R = as_image(right, "the right image")
    if L.shape[:2] != R.shape[:2]:
        raise InputError(f"the left image is {L.shape[1]}x{L.shape[0]} but the right image is "
                         f"{R.shape[1]}x{R.shape[0]}; a stereo pair needs images of one size")
    cl = 1 if L.ndim == 2 else L.shape[2]
    cr = 1 if R.ndim == 2 else R.shape[2]
    if cl != cr:
        raise InputError(f"the left image has {cl} channel(s) but the right image has {cr}; "
                         "convert both to gray or both to colour")
    for name, v in (("min_disparity", min_disparity), ("max_disparity", max_disparity)):
        if isinstance(v, bool) or not float(v).is_integer():
            raise InputError(f"{name} must be an integer number of pixels, got {v!r}")
    dmin, dmax = int(min_disparity), int(max_disparity)
    W = L.shape[1]
    if dmax < dmin:
        raise InputError(f"max_disparity {dmax} is below min_disparity {dmin}")
    if dmax - dmin + 1 > W or abs(dmax) >= W or abs(dmin) >= W:
        raise InputError(f"the disparity range {dmin}..{dmax} is wider than the image "
                         f"({W} pixels); narrow it (max_disparity < image width)")
    if check_rectified:
        dy, n = vertical_disparity(L, R)
        if n >= 12 and dy > MAX_VERTICAL_DISPARITY:
            raise InputError(
                f"the pair does not look rectified: matched features are {dy:.1f} pixels apart "
                f"vertically (median of {n}); rectify it first (e.g. scanlab's "
                "core.stereo.rectify) or pass check_rectified=False")
    return L, R, dmin, dmax


def _u8(a):
    g = a if a.ndim == 2 else a.mean(axis=2)
    lo, hi = np.percentile(g.ravel()[::7], [0.5, 99.5])     # a sample: no full sort
    if hi <= lo:
        lo, hi = float(g.min()), float(g.max())
    return np.clip((g - lo) * (255.0 / max(hi - lo, 1e-12)), 0, 255).astype(np.uint8)


def vertical_disparity(left, right, max_features=500):
    """Median vertical offset |y_left - y_right| of matched ORB features.

    Returns
    -------
    dy : float
        Median |dy| in pixels (0 when too few features match).
    n : int
        Number of matches it is based on (cross-checked, Lowe ratio 0.8).
    """
    import cv2
    a, b = _u8(np.asarray(left, np.float32)), _u8(np.asarray(right, np.float32))
    if min(a.shape) < 32:
        return 0.0, 0
    scale = 1.0
    while a.size > 150_000:            # features of a reduced copy suffice
        a = cv2.pyrDown(a)
        b = cv2.pyrDown(b)
        scale *= 2.0
    orb = cv2.ORB_create(nfeatures=max_features, nlevels=4, edgeThreshold=15, patchSize=15)
    ka, da = orb.detectAndCompute(a, None)
    kb, db = orb.detectAndCompute(b, None)
    if da is None or db is None or len(ka) < 8 or len(kb) < 8:
        return 0.0, 0
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    pairs = matcher.knnMatch(da, db, k=2)
    dys = []
    for p in pairs:
        if len(p) == 2 and p[0].distance < 0.8 * p[1].distance:
            m = p[0]
            dys.append(abs(ka[m.queryIdx].pt[1] - kb[m.trainIdx].pt[1]))
    if not dys:
        return 0.0, 0
    return float(np.median(dys)) * scale, len(dys)
