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


def example_based(images, mask, ref_normals, ref_mask, k=4, min_norm=1e-6):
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
