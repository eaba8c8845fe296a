"""Seed features of patch-based MVS: Harris corners and difference-of-Gaussians blobs.

As in Furukawa and Ponce (2010, section 3.1), each image is covered by blocks of
``block`` x ``block`` pixels and every block keeps its ``per_block`` strongest local maxima of
each detector, so seeds spread over the whole object instead of gathering on its strongest
texture. Detection is OpenCV (``cv2.cornerHarris``, ``cv2.GaussianBlur``, ``cv2.dilate``);
the per-block selection is one lexicographic sort.
"""

import cv2
import numpy as np

#: Feature types (the value stored in ``kind``); only features of one type are matched.
HARRIS, DOG = 0, 1


def _local_maxima(response, allowed, rel_threshold):
    """(K,) flat indices of 3x3 local maxima of ``response`` inside ``allowed`` that exceed
    ``rel_threshold`` times the largest response there."""
    dil = cv2.dilate(response, np.ones((3, 3), np.uint8))
    inside = response[allowed]
    if inside.size == 0:
        return np.zeros(0, np.int64)
    top = float(inside.max())
    if not top > 0:
        return np.zeros(0, np.int64)
    peak = (response >= dil) & allowed & (response > rel_threshold * top)
    return np.flatnonzero(peak)


def detect_features(gray, mask, block=16, per_block=4, border=4, rel_threshold=0.01,
                    dog_sigma=1.0):
    """Harris and DoG features of one image, at most ``per_block`` of each per block.

    Parameters
    ----------
    gray : (H, W) float32
        Linear grey image.
    mask : (H, W) uint8 or bool
        Pixels where features may lie (the object's silhouette, or all ones).
    block : int
        Block size in pixels (the paper's beta_1).
    per_block : int
        Features of each type kept per block (the paper's eta).
    border : int
        Features closer than this to the image edge or the mask's edge are dropped (the
        matching window must fit).
    rel_threshold : float
        A local maximum counts when its response exceeds this fraction of the image's
        largest response (drops flat regions).
    dog_sigma : float
        Inner Gaussian of the DoG (pixels); the outer one is ``1.6 * dog_sigma``.

    Returns
    -------
    u, v : (K,) float64
        Pixel coordinates (column, row).
    kind : (K,) int32
        :data:`HARRIS` or :data:`DOG`.
    rank : (K,) int32
        Rank of the feature among those of its type in its block (0 = strongest).
    block_id : (K,) int32
        Row-major index of the feature's block.
    """
    g = np.ascontiguousarray(gray, np.float32)
    h, w = g.shape
    allowed = np.asarray(mask, bool).copy()
    if border > 0:
        k = np.ones((2 * border + 1, 2 * border + 1), np.uint8)
        allowed = cv2.erode(allowed.astype(np.uint8), k, borderValue=0).astype(bool)
        allowed[:border] = False
        allowed[-border:] = False
        allowed[:, :border] = False
        allowed[:, -border:] = False
    harris = cv2.cornerHarris(g, 3, 3, 0.06)
    g1 = cv2.GaussianBlur(g, (0, 0), dog_sigma)
    g2 = cv2.GaussianBlur(g, (0, 0), 1.6 * dog_sigma)
    dog = np.abs(g1 - g2)
    nbx = (w + block - 1) // block
    out = []
    for kind, resp in ((HARRIS, harris), (DOG, dog)):
        idx = _local_maxima(resp, allowed, rel_threshold)
        if idx.size == 0:
            continue
        vv, uu = np.divmod(idx, w)
        bid = (vv // block) * nbx + uu // block
        r = resp.ravel()[idx]
        order = np.lexsort((-r, bid))
        bid, uu, vv = bid[order], uu[order], vv[order]
        first = np.searchsorted(bid, bid, side="left")
        rank = np.arange(len(bid)) - first
        keep = rank < per_block
        out.append((uu[keep], vv[keep], np.full(int(keep.sum()), kind), rank[keep], bid[keep]))
    if not out:
        z = np.zeros(0)
        return z, z, z.astype(np.int32), z.astype(np.int32), z.astype(np.int32)
    u, v, kind, rank, bid = (np.concatenate(a) for a in zip(*out))
    return (u.astype(np.float64), v.astype(np.float64), kind.astype(np.int32),
            rank.astype(np.int32), bid.astype(np.int32))
