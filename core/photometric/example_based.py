"""Example-based photometric stereo (Hertzmann and Seitz, CVPR 2003 / PAMI 2005).

Orientation consistency: under the same distant lights and a distant camera, two points of
the same BRDF with the same normal have the same intensity vector (one value per light).
A reference sphere of the object's material, imaged with the object, holds every visible
normal; each object pixel's intensity vector, normalised to unit length (which removes a
per-pixel albedo factor), is matched to the normalised vectors of the sphere's pixels by a
k-d tree (``scipy.spatial.cKDTree``), and the matched pixels' sphere normals are averaged
(inverse-distance weights over the ``k`` nearest). Nothing assumes a Lambertian BRDF; the
assumptions are a distant camera (orthographic, or the object small in the view) and that
the sphere and the object share the BRDF up to a scale.
"""

import numpy as np

from ..errors import InputError
from .lambertian import check_stack


def example_based(images, mask, ref_normals, ref_mask, k=4, min_norm=1e-6, shadow_threshold=0.05,
                  rematch_distance=0.05):
    """Normals by matching to a reference object of known normals.

    Parameters
    ----------
    images : (N, H, W) or (N, H, W, 3) float
        One image per light (N >= 3; colour is averaged to gray).
    mask : (H, W) bool
        Object pixels.
    ref_normals : (H, W, 3) float
        World unit normals of the reference (sphere) pixels.
    ref_mask : (H, W) bool
        Reference pixels.
    k : int
        Nearest neighbours averaged.
    shadow_threshold : float
        A sample darker than this fraction of its pixel's brightest is taken as shadowed.
    rematch_distance : float
        Pixels whose best match is farther than this and that have shadowed samples are
        matched again on their lit samples only (a cast shadow on the object has no
        counterpart on the sphere). 0 disables.

    Returns
    -------
    normals : (H, W, 3) float32
        World unit normals, zero outside the object (and where the pixel is black in
        every image).
    albedo : (H, W) float32
        Relative albedo: object intensity norm over the matched reference pixels' norm.
    distance : (H, W) float32
        Distance between the pixel's normalised vector and its nearest match (0 = exact;
        large values flag a BRDF the reference does not share, or shadows).
    """
    from scipy.spatial import cKDTree

    I, mask = check_stack(images, mask)
    if I.ndim == 4:
        I = I.mean(axis=3)
    n_img, h, w = I.shape
    if n_img < 3:
        raise InputError(f"example-based photometric stereo needs at least 3 images, got {n_img}")
    ref_mask = np.asarray(ref_mask, bool)
    if ref_mask.shape != (h, w):
        raise InputError(f"reference mask of shape {ref_mask.shape} does not match the images")
    ref_n = np.asarray(ref_normals, np.float64)
    if ref_n.shape != (h, w, 3):
        raise InputError(f"reference normals of shape {ref_n.shape} do not match the images")
    if (mask & ref_mask).any():
        raise InputError("the object mask and the reference sphere's mask overlap")
    R = I[:, ref_mask].T.astype(np.float64)
    Rn_ok = np.all(np.isfinite(ref_n[ref_mask]), axis=1)
    rnorm = np.linalg.norm(R, axis=1)
    keep = Rn_ok & (rnorm > max(min_norm, 1e-3 * rnorm.max()))
    if keep.sum() < 10:
        raise InputError("the reference sphere is dark in every image (fewer than 10 usable "
                         "pixels); check its mask and the lights")
    R = R[keep] / rnorm[keep, None]
    RN = ref_n[ref_mask][keep]
    tree = cKDTree(R)
    O = I[:, mask].T.astype(np.float64)
    onorm = np.linalg.norm(O, axis=1)
    lit = onorm > min_norm
    k = max(1, min(int(k), len(R)))
    dist, idx = tree.query(O[lit] / onorm[lit, None], k=k, workers=-1)
    if k == 1:
        dist, idx = dist[:, None], idx[:, None]
    wts = 1.0 / np.maximum(dist, 1e-9)
    nn = np.einsum("pk,pkc->pc", wts, RN[idx])
    nn /= np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-12)
    ref_norm_matched = np.einsum("pk,pk->p", wts, rnorm[keep][idx]) / wts.sum(axis=1)
    if rematch_distance > 0:
        _rematch(O[lit], R * rnorm[keep, None], RN, nn, ref_norm_matched, dist, k,
                 shadow_threshold, rematch_distance)
    normals = np.zeros((h, w, 3), np.float32)
    albedo = np.zeros((h, w), np.float32)
    distance = np.zeros((h, w), np.float32)
    sub_n = np.zeros((mask.sum(), 3))
    sub_n[lit] = nn
    sub_a = np.zeros(mask.sum())
    sub_a[lit] = onorm[lit] / ref_norm_matched
    sub_d = np.full(mask.sum(), np.inf)
    sub_d[lit] = dist[:, 0]
    normals[mask] = sub_n
    albedo[mask] = sub_a
    distance[mask] = sub_d
    return normals, albedo, distance


def _rematch(O, R, RN, nn, ref_norm, dist, k, threshold, max_dist):
    """Match again, on their lit samples only, the pixels with a poor match and shadowed
    samples (in place). Pixels are grouped by which samples are dark; each group gets a k-d
    tree of the reference vectors restricted to its lit samples."""
    from scipy.spatial import cKDTree

    peak = O.max(axis=1, keepdims=True)
    dark = O < threshold * peak
    redo = (dist[:, 0] > max_dist) & dark.any(axis=1) & ((~dark).sum(axis=1) >= 3)
    if not redo.any():
        return
    ids = np.flatnonzero(redo)
    patterns, inverse = np.unique(dark[ids], axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    for g, pat in enumerate(patterns):
        sel = ids[inverse == g]
        dims = np.flatnonzero(~pat)
        Rd = R[:, dims]
        rn = np.linalg.norm(Rd, axis=1)
        ok = rn > 1e-3 * max(rn.max(), 1e-300)
        if ok.sum() < k:
            continue
        tree = cKDTree(Rd[ok] / rn[ok, None])
        Od = O[sel][:, dims]
        on = np.linalg.norm(Od, axis=1)
        d, j = tree.query(Od / on[:, None], k=k, workers=-1)
        if k == 1:
            d, j = d[:, None], j[:, None]
        better = d[:, 0] < dist[sel, 0]
        if not better.any():
            continue
        w = 1.0 / np.maximum(d[better], 1e-9)
        n = np.einsum("pk,pkc->pc", w, RN[ok][j[better]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        s = sel[better]
        nn[s] = n
        ref_norm[s] = np.einsum("pk,pk->p", w, rn[ok][j[better]]) / w.sum(axis=1) * \
            np.linalg.norm(O[s], axis=1) / on[better]
        dist[s] = d[better]
