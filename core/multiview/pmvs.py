"""Patch-based multi-view stereo (PMVS) after Furukawa and Ponce (2010).

The surface is covered by small oriented patches (centre, normal, reference image, visible
set) that are grown from a few reliable seeds:

1. Matching: Harris and difference-of-Gaussians features (``pmvs_features``, OpenCV) in
   blocks of every image are matched to the features of the same type in the other images
   near their epipolar lines; every match is triangulated, and the candidates of a feature
   are tried nearest first until one becomes a patch: its centre moved along the reference
   ray and its normal turned to maximise the mean NCC of its mu x mu grid over the images
   that see it (``pmvs_kernels.make_patch``), kept when at least ``min_views`` images agree.
2. Expansion: every patch tries the 4 neighbouring cells of its cell (``cell`` x ``cell``
   pixels) in each image of V*(p); a cell that holds no patch at all (none of Q^t or Q^f:
   a neighbour means the surface is there, another patch a depth discontinuity) gets a new
   patch on the parent's tangent plane (with that image as its reference), refined and
   verified the same way, its V(p) cut by the depth-map test against the patches made so
   far. The new patches of a wave are kept best first while their cell is still empty, each
   registered in the cells of its V(p) before the next is judged, so an expansion adds at
   most one patch per image cell; a cell is tried at most ``_MAX_CELL_TRIES`` times. Waves
   run until no patch is added.
3. Filtering: visibility consistency, depth-map visibility count and weak regularisation
   (``pmvs_kernels.filter_patches``).

Expansion and filtering are iterated ``iterations`` times (3 in the paper); a later expansion
starts from the patches around the cells the filters emptied (elsewhere the converged
expansion would only repeat its failed attempts). Patches are kept in
flat numpy arrays and every step over them is one numba kernel, parallel over patches.
The result is an oriented, coloured :class:`core.results.PointCloud` (one point per patch,
colour from its reference image) with per-point ``score`` (mean NCC) and ``views``.
"""

import itertools
import math
import time

import numpy as np

from ..errors import InputError
from ..memory import check_allocation
from ..progress import check_cancelled, report, subrange
from ..registry import Method, Param, register
from ..results import PointCloud
from ..stereo.triangulate import triangulate_midpoint
from . import pmvs_kernels as K
from .pmvs_features import DOG, HARRIS, detect_features
from .views import load_views

#: Most triangulated matches kept per feature (nearest first).
_MAX_CANDIDATES = 64
#: Expansion waves per iteration at most (a wave grows the patches by one cell).
_MAX_WAVES = 400
#: Attempts per image cell and expansion (one a wave): a cell whose patch failed
#: refinement or verification this often is left alone, so hopeless cells (noise, edges)
#: are not tried again by every new neighbour.
_MAX_CELL_TRIES = 3


class _Patches:
    """Patch arrays: centres (P, 3), normals (P, 3), ref (P,), vis (P, n) uint8, score (P,),
    colors (P, 3), foot (P,) metres per pixel in the reference image."""

    def __init__(self, n):
        self.centers = np.zeros((0, 3))
        self.normals = np.zeros((0, 3))
        self.ref = np.zeros(0, np.int64)
        self.vis = np.zeros((0, n), np.uint8)
        self.score = np.zeros(0)
        self.colors = np.zeros((0, 3))
        self.foot = np.zeros(0)

    def __len__(self):
        return len(self.score)

    def add(self, centers, normals, ref, vis, score, colors, foot):
        first = len(self)
        self.centers = np.concatenate([self.centers, centers])
        self.normals = np.concatenate([self.normals, normals])
        self.ref = np.concatenate([self.ref, ref.astype(np.int64)])
        self.vis = np.concatenate([self.vis, vis])
        self.score = np.concatenate([self.score, score])
        self.colors = np.concatenate([self.colors, colors])
        self.foot = np.concatenate([self.foot, foot])
        return np.arange(first, len(self))

    def keep(self, mask):
        for name in ("centers", "normals", "ref", "vis", "score", "colors", "foot"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[mask]))


def _fundamental(views):
    """(n, n, 3, 3) F with x_J^T F[I, J] x_I = 0 (pixels, homogeneous)."""
    n = views.n
    Kinv = np.zeros((n, 3, 3))
    for c in range(n):
        fx, sk, cx, fy, cy = views.intr[c]
        Kinv[c] = np.linalg.inv(np.array([[fx, sk, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]))
    F = np.zeros((n, n, 3, 3))
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            Rr = views.R[j] @ views.R[i].T
            tr = views.t[j] - Rr @ views.t[i]
            tx = np.array([[0, -tr[2], tr[1]], [tr[2], 0, -tr[0]], [-tr[1], tr[0], 0]])
            F[i, j] = Kinv[j].T @ tx @ Rr @ Kinv[i]
    return F


def _rays(views, img, u, v):
    """World ray directions (scaled to camera z = 1) of pixels (u, v) of image ``img``."""
    fx, sk, cx, fy, cy = views.intr[img]
    y = (v - cy) / fy
    x = (u - cx - sk * y) / fx
    return np.stack([x, y, np.ones_like(x)], axis=1) @ views.R[img]


def _footprint(views, centers, ref):
    """Metres per pixel of each patch at its depth in its reference image."""
    z = np.einsum("nij,nj->ni", views.R[ref], centers)[:, 2] + views.t[ref, 2]
    return z / views.intr[ref, 0]


def _kernel_args(views):
    R, t, intr, ortho, size = views.cams()
    return R, t, intr, ortho, size, views.centers, views.images, views.masks


def _seeds(views, features, params, bounds, patches, occ, progress, cancelled):
    """Stage 1: features matched along epipolar lines into the initial patches."""
    n = views.n
    fu, fv, kind, rank, start = features
    cams = _kernel_args(views)
    F = _fundamental(views)
    fwd = views.R[:, 2, :]
    cosang = np.clip(fwd @ fwd.T, -1, 1)
    near = ((cosang >= math.cos(math.radians(params["max_pair_angle_deg"])))
            & (cosang <= math.cos(math.radians(2.0)))).astype(np.uint8)
    org = views.centers
    ray_all = np.zeros((len(fu), 3))
    img_of = np.repeat(np.arange(n), np.diff(start))
    for c in range(n):
        s = slice(start[c], start[c + 1])
        ray_all[s] = _rays(views, c, fu[s], fv[s])
    lo, hi = bounds
    half = params["window"] // 2
    common = (params["cell"], half, params["seed_ncc"], params["ncc_threshold"],
              params["min_views"], math.cos(math.radians(params["max_angle_deg"])),
              params["max_shift_px"], params["refine_iterations"], params["min_contrast"],
              params["max_tries"], params["use_silhouettes"])
    tried = 0
    for I in range(n):
        check_cancelled(cancelled)
        report(progress, I / n, f"pmvs: matching, image {I + 1}/{n}")
        fa, fb, fj = K.epipolar_pairs(fu, fv, kind, start, near, F, I,
                                      float(params["epipolar_px"]))
        if len(fa) == 0:
            continue
        X, _ = triangulate_midpoint(org[img_of[fa]], ray_all[fa], org[fj], ray_all[fb])
        ok = np.all(np.isfinite(X), axis=1) & np.all((X >= lo) & (X <= hi), axis=1)
        fa, X = fa[ok], X[ok]
        depth = (X @ views.R[I].T + views.t[I])[:, 2]
        order = np.lexsort((depth, fa))
        fa, X = fa[order], np.ascontiguousarray(X[order])
        # at most _MAX_CANDIDATES per feature, nearest first
        first = np.searchsorted(fa, fa, side="left")
        sel = (np.arange(len(fa)) - first) < _MAX_CANDIDATES
        fa, X = fa[sel], np.ascontiguousarray(X[sel])
        cand_start = np.searchsorted(fa, np.arange(len(fu) + 1)).astype(np.int64)
        own = np.arange(start[I], start[I + 1])
        # one batch per rank and feature type: a batch's features lie in distinct blocks, so
        # no two of them take the same cell (the batches after it see its cells taken)
        for r, kd in itertools.product(range(int(params["features_per_block"])), (HARRIS, DOG)):
            slot = own[(rank[own] == r) & (kind[own] == kd)].astype(np.int64)
            if len(slot) == 0:
                continue
            S = len(slot)
            out_c = np.zeros((S, 3))
            out_n = np.zeros((S, 3))
            out_vis = np.zeros((S, n), np.uint8)
            out_col = np.zeros((S, 3))
            out_score = np.full(S, K.FAILED)
            K.match_seeds(I, slot, fu, fv, cand_start, X, occ, *common, *cams,
                          out_c, out_n, out_vis, out_col, out_score)
            tried += S
            good = out_score > K.FAILED
            if good.any():
                refs = np.full(int(good.sum()), I)
                patches.add(out_c[good], out_n[good], refs, out_vis[good], out_score[good],
                            out_col[good], _footprint(views, out_c[good], refs))
                K.mark_cells(out_c[good], out_vis[good], 2, *cams[:5], params["cell"], occ)
    return tried


def _cell_grid(views, cell):
    w, h = int(views.size[:, 0].max()), int(views.size[:, 1].max())
    return (h + cell - 1) // cell, (w + cell - 1) // cell


def _expand(views, params, patches, progress, cancelled, label, frontier=None):
    """Stage 2: waves of expansion into empty neighbouring cells, starting from the patches
    ``frontier`` (default: all); returns the number of patches added.

    A cell is tried only while it holds no patch in Q^t or Q^f (any patch whose V(p) includes
    the image), at most :data:`_MAX_CELL_TRIES` times, and a new patch is kept only when it
    takes such an empty cell, so the count stays below the number of cells in the images."""
    n = views.n
    cams = _kernel_args(views)
    cell = params["cell"]
    ncy, ncx = _cell_grid(views, cell)
    half = params["window"] // 2
    common = (params["neighbour_px"], half, params["seed_ncc"], params["ncc_threshold"],
              params["min_views"], math.cos(math.radians(params["max_angle_deg"])),
              params["max_shift_px"], params["refine_iterations"], params["min_contrast"],
              params["use_silhouettes"])
    frontier = np.arange(len(patches)) if frontier is None else np.asarray(frontier)
    occ = np.zeros((n, ncy, ncx), np.int32)
    K.mark_cells(patches.centers, patches.vis, 1, *cams[:5], cell, occ)
    tries = np.zeros((n, ncy, ncx), np.int32)
    added = 0
    report(progress, 0.0, f"pmvs: {label}, from {len(frontier)} of {len(patches)} patches")
    for wave in range(_MAX_WAVES):
        if len(frontier) == 0:
            break
        check_cancelled(cancelled)
        report(progress, min(0.95, wave / 40.0),
               f"pmvs: {label}, wave {wave + 1}, {len(patches)} patches")
        # the paper expands into the cells of every image of V*(p), each new patch taking
        # that image as its reference, so the front crosses from one camera's view to another
        pp, pj = np.nonzero(patches.vis[frontier] == 2)
        pp = frontier[pp].astype(np.int64)
        pj = pj.astype(np.int64)
        key = np.full(4 * len(pp), -1, np.int64)
        c0 = np.zeros((4 * len(pp), 3))
        K.expansion_targets(pp, pj, patches.centers, patches.normals, occ, tries,
                            _MAX_CELL_TRIES, cell, params["use_silhouettes"], *cams[:5],
                            views.centers, views.masks, key, c0)
        slot = np.flatnonzero(key >= 0)
        if len(slot) == 0:
            break
        # one attempt per target cell and wave, from its best-scoring parent
        parent = pp[slot // 4]
        order = np.lexsort((-patches.score[parent], key[slot]))
        slot, parent = slot[order], parent[order]
        first = np.r_[True, key[slot][1:] != key[slot][:-1]]
        slot, parent = slot[first], parent[first]
        att_key = key[slot]
        np.add.at(tries.reshape(-1), att_key, 1)
        S = len(slot)
        out_c = np.zeros((S, 3))
        out_n = np.zeros((S, 3))
        out_vis = np.zeros((S, n), np.uint8)
        out_col = np.zeros((S, 3))
        out_score = np.full(S, K.FAILED)
        cl_start, cl_pid, cl_depth = K.cell_lists(patches.centers, patches.vis,
                                                  np.ones(len(patches), np.uint8), *cams[:5],
                                                  cell, ncy, ncx)
        K.expand_attempts(att_key, np.ascontiguousarray(c0[slot]),
                          np.ascontiguousarray(patches.normals[parent]), cell, ncy, ncx,
                          *common, *cams, cl_start, cl_pid, cl_depth, patches.centers,
                          patches.normals, patches.foot, out_c, out_n, out_vis, out_col,
                          out_score)
        good = np.flatnonzero(out_score > K.FAILED)
        # best first, a new patch is kept when its target cell is still empty
        order = good[np.argsort(-out_score[good], kind="stable")]
        keep = np.zeros(S, np.uint8)
        K.claim_cells(order, att_key, out_c, out_vis, *cams[:4], cell, occ, keep)
        pick = np.flatnonzero(keep)
        if len(pick) == 0:
            break
        refs = att_key[pick] // (ncy * ncx)
        frontier = patches.add(out_c[pick], out_n[pick], refs, out_vis[pick], out_score[pick],
                               out_col[pick], _footprint(views, out_c[pick], refs))
        added += len(pick)
    return added


def _filter(views, params, patches):
    """Stage 3: the three filters; returns the removed patches' centres (R, 3) and
    visibility rows (R, n)."""
    cams = _kernel_args(views)
    cell = params["cell"]
    ncy, ncx = _cell_grid(views, cell)
    gone_c, gone_v = [np.zeros((0, 3))], [np.zeros((0, views.n), np.uint8)]
    for stage in (0, 1):
        P = len(patches)
        if P == 0:
            break
        alive = np.ones(P, np.uint8)
        start, pid, depth = K.cell_lists(patches.centers, patches.vis, alive, *cams[:5], cell,
                                         ncy, ncx)
        k1 = np.zeros(P, np.uint8)
        k2 = np.zeros(P, np.uint8)
        k3 = np.zeros(P, np.uint8)
        K.filter_patches(patches.centers, patches.normals, patches.score, patches.vis,
                         patches.foot, alive, start, pid, depth, cell, ncy, ncx,
                         params["neighbour_px"], params["min_views"], params["min_neighbours"],
                         *cams[:5], k1, k2, k3)
        # visibility filters first; the regularisation judges the patches they leave
        keep = (k1 & k2).astype(bool) if stage == 0 else k3.astype(bool)
        gone_c.append(patches.centers[~keep])
        gone_v.append(patches.vis[~keep])
        patches.keep(keep)
    return np.concatenate(gone_c), np.concatenate(gone_v)


def _around_removed(views, params, patches, gone_centers, gone_vis):
    """Patches registered within one cell of a cell that the filters emptied.

    Once an expansion has converged, every patch has tried its neighbouring cells and the
    attempts are deterministic, so re-expanding from every patch (as the paper does) can only
    add patches where the filters removed some: the next expansion starts from these."""
    from scipy.ndimage import binary_dilation
    if len(gone_centers) == 0 or len(patches) == 0:
        return np.zeros(0, np.int64)
    cams = _kernel_args(views)
    cell = params["cell"]
    ncy, ncx = _cell_grid(views, cell)
    s_gone, _, _ = K.cell_lists(np.ascontiguousarray(gone_centers), np.ascontiguousarray(gone_vis),
                                np.ones(len(gone_centers), np.uint8), *cams[:5], cell, ncy, ncx)
    freed = (np.diff(s_gone) > 0).reshape(views.n, ncy, ncx)
    near = binary_dilation(freed, np.ones((1, 3, 3), bool)).ravel()
    start, pid, _ = K.cell_lists(patches.centers, patches.vis, np.ones(len(patches), np.uint8),
                                 *cams[:5], cell, ncy, ncx)
    entry_cell = np.repeat(np.arange(len(start) - 1), np.diff(start))
    return np.unique(pid[near[entry_cell]])


def patch_mvs(views, bounds, params, progress=None, cancelled=None):
    """Patch-based MVS on packed views.

    Parameters
    ----------
    views : Views
        Cameras (perspective), colour images (n, H, W, 3) float32 and silhouettes.
    bounds : ((3,), (3,)) float
        Box (world metres) the seed points must lie in.
    params : dict
        Resolved parameters of the ``pmvs`` method.
    progress, cancelled : callables, optional

    Returns
    -------
    patches : _Patches
    stats : dict
        Counts and seconds per stage (per iteration: patches ``added`` by the expansion,
        ``expanded`` to before the filters, ``removed`` by them), ``silhouette_cells`` (the
        image cells whose centre lies in a silhouette: an expansion adds at most that many
        patches) and patches per second.
    """
    t0 = time.perf_counter()
    n = views.n
    cell = params["cell"]
    gray = views.images.mean(axis=3)
    fu, fv, kind, rank, counts = [], [], [], [], []
    for c in range(n):
        w, h = views.size[c]
        u, v, k, r, _ = detect_features(gray[c, :h, :w], views.masks[c, :h, :w],
                                        params["feature_block"], params["features_per_block"],
                                        border=params["window"] // 2 + 2)
        fu.append(u)
        fv.append(v)
        kind.append(k)
        rank.append(r)
        counts.append(len(u))
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    features = (np.concatenate(fu), np.concatenate(fv), np.concatenate(kind).astype(np.int32),
                np.concatenate(rank).astype(np.int32), start)
    patches = _Patches(n)
    ncy, ncx = _cell_grid(views, cell)
    occ = np.zeros((n, ncy, ncx), np.int32)
    tried = _seeds(views, features, params, bounds, patches, occ,
                   subrange(progress, 0.0, 0.25), cancelled)
    t_match = time.perf_counter() - t0
    # the bound of the expansion: every patch made there takes an empty cell of its
    # reference image whose centre pixel lies in the silhouette
    mask_cells = int(views.masks[:, cell // 2::cell, cell // 2::cell].astype(bool).sum())
    stats = {"features": int(start[-1]), "features_tried": int(tried),
             "seed_patches": len(patches), "silhouette_cells": mask_cells,
             "matching_s": round(t_match, 3), "iterations": []}
    if len(patches) == 0:
        raise InputError("pmvs found no seed patch: no feature matched in at least "
                         f"{params['min_views']} images. Use a textured object, more views "
                         "closer together, lower min_views or ncc_threshold")
    iters = int(params["iterations"])
    frontier = None  # the first expansion starts from every seed
    for it in range(iters):
        a = 0.25 + 0.75 * it / iters
        b = 0.25 + 0.75 * (it + 1) / iters
        t1 = time.perf_counter()
        added = _expand(views, params, patches, subrange(progress, a, a + 0.85 * (b - a)),
                        cancelled, f"expansion {it + 1}/{iters}", frontier)
        t2 = time.perf_counter()
        expanded = len(patches)
        check_cancelled(cancelled)
        report(progress, a + 0.85 * (b - a), f"pmvs: filtering {it + 1}/{iters}")
        gone_c, gone_v = _filter(views, params, patches)
        frontier = _around_removed(views, params, patches, gone_c, gone_v)
        stats["iterations"].append({"added": int(added), "expanded": expanded,
                                    "removed": len(gone_c), "patches": len(patches),
                                    "expansion_s": round(t2 - t1, 3),
                                    "filtering_s": round(time.perf_counter() - t2, 3)})
    seconds = time.perf_counter() - t0
    stats.update(patches=len(patches), seconds=round(seconds, 3),
                 patches_per_second=round(len(patches) / max(seconds, 1e-9), 1))
    report(progress, 1.0, f"pmvs: {len(patches)} patches")
    return patches, stats


def pmvs(capture, params, progress=None, cancelled=None):
    """Patch-based multi-view stereo of a ring or turntable capture.

    Parameters
    ----------
    capture : core.capture.Capture
        Calibrated perspective views of the object (one image per camera).
    params : dict
        Resolved ``pmvs`` parameters (see the registry entry).

    Returns
    -------
    PointCloud
        One point per patch: centre (world metres), unit normal, colour (linear, from the
        reference image), attributes ``score`` (mean NCC), ``views`` (images in V*(p)) and
        ``reference`` (index of the reference camera in the capture's cameras with an image);
        ``extras["stats"]`` holds the counts, timings and ``patches_per_second``.
    """
    if params["window"] % 2 == 0:
        raise InputError(f"pmvs: window must be odd (the grid is centred on a pixel), got "
                         f"{params['window']}; use {params['window'] + 1}")
    views = load_views(capture, silhouette=params["silhouette"], need_images=True,
                       min_views=max(2, params["min_views"]), method="pmvs")
    if views.ortho.any():
        raise InputError("pmvs needs perspective cameras; the capture has orthographic ones")
    if not params["use_silhouettes"]:
        views.masks[:] = 1
    # every patch takes an image cell of its own, so the cells bound the patch arrays:
    # centre, normal, colour (3 x 24 B), reference, score, footprint (3 x 8 B), V(p) (1 B a view)
    n_views = len(views.masks)
    ncy, ncx = _cell_grid(views, params["cell"])
    check_allocation("pmvs patch arrays (one patch per image cell at most)",
                     (n_views * ncy * ncx,), 96 + n_views,
                     "raise cell, or use fewer or smaller images")
    b = capture.bounds
    if b is None:
        lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
    else:
        pad = params["bounds_margin"] * float(np.linalg.norm(b[1] - b[0]))
        lo, hi = b[0] - pad, b[1] + pad
    patches, stats = patch_mvs(views, (lo, hi), params, progress, cancelled)
    cloud = PointCloud(patches.centers.copy(), np.clip(patches.colors, 0.0, None).astype(np.float32),
                       patches.normals.copy(),
                       {"score": patches.score.astype(np.float32),
                        "views": (patches.vis == 2).sum(axis=1).astype(np.float32),
                        "reference": patches.ref.astype(np.float32)})
    cloud.extras["stats"] = stats
    return cloud


register(Method(
    name="pmvs", family="multiview", rigs=("ring", "turntable"), result="points",
    label="Patch-based MVS",
    summary="Furukawa-Ponce patch-based MVS: Harris and DoG features matched along epipolar "
            "lines into oriented patches refined by NCC, expanded into empty image cells and "
            "filtered (visibility, depth-map visibility, regularisation), 3 times; oriented "
            "coloured points",
    params=(
        Param("window", int, 7, "patch grid size mu (pixels of the reference image, odd)",
              min=3, max=21),
        Param("cell", int, 2, "image cell size beta (pixels): about one patch per cell per "
              "image", min=1, max=32),
        Param("feature_block", int, 16, "block size for the seed features (pixels): each block "
              "keeps its strongest features", min=4, max=256),
        Param("features_per_block", int, 4, "Harris and DoG features kept per block (each)",
              min=1, max=32),
        Param("min_views", int, 3, "images a patch must be photo-consistent in, its "
              "reference image included (gamma)", min=2, max=100),
        Param("ncc_threshold", float, 0.7, "NCC an image needs after refinement to count as "
              "seeing the patch", min=-1.0, max=1.0),
        Param("seed_ncc", float, 0.4, "NCC an image needs before refinement (looser)",
              min=-1.0, max=1.0),
        Param("max_angle_deg", float, 60.0, "largest angle between a patch normal and the "
              "direction to a camera that sees it (degrees)", min=10.0, max=89.0),
        Param("max_pair_angle_deg", float, 60.0, "features are matched between images whose "
              "optical axes differ by at most this angle (degrees)", min=5.0, max=180.0),
        Param("epipolar_px", float, 2.0, "largest distance of a match to the epipolar line "
              "(pixels)", min=0.1, max=20.0),
        Param("max_tries", int, 16, "triangulated matches tried per feature, nearest first",
              min=1, max=64),
        Param("max_shift_px", float, 6.0, "largest move of a patch along its ray during "
              "refinement (pixel footprints)", min=0.5, max=100.0),
        Param("refine_iterations", int, 40, "Nelder-Mead iterations per patch refinement",
              min=1, max=1000),
        Param("min_contrast", float, 0.05, "smallest standard deviation of a patch's "
              "reference samples relative to their mean: flatter patches (smooth shading, no "
              "texture) are not made", min=0.0, max=10.0),
        Param("neighbour_px", float, 2.0, "patches are neighbours when each centre lies "
              "within this many pixel footprints (summed) of the other's plane", min=0.1,
              max=100.0),
        Param("min_neighbours", float, 0.25, "regularisation filter: smallest share of "
              "neighbours among the patches of the surrounding cells", min=0.0, max=1.0),
        Param("iterations", int, 3, "rounds of expansion and filtering", min=0, max=20),
        Param("use_silhouettes", bool, True, "keep features and patches inside the "
              "silhouettes (the capture's masks, or the background threshold)"),
        Param("silhouette", str, "auto", "where the silhouettes come from (see visual_hull)",
              choices=("auto", "mask", "frame", "background")),
        Param("bounds_margin", float, 0.1, "seed points must lie in the object's bounds grown "
              "by this fraction of their diagonal (when the capture has bounds)", min=0.0,
              max=100.0),
    ),
    run=pmvs))
