"""Voxel colouring (Seitz and Dyer, 1997/1999): a single near-to-far sweep.

Ordinal visibility: when the scene lies outside the convex hull of the camera centres, the
distance to that hull orders voxels so that no voxel can be occluded by one farther away
(along the segment from a camera to a voxel the distance to the hull only grows). The layers
are shells of one voxel thickness of the function ``f(X) = max_k (n_k . X + d_k)`` over the
facets of the hull, which has the same property (it is convex and <= 0 on the cameras); for
cameras all on one side of a plane it is a plane sweep, for a ring of cameras above the object
the panoramic layering of the paper.

Each layer (half a voxel thick) is processed at once: every voxel of the layer is projected
into every camera, the footprint pixels not yet set in the camera's occlusion map (one bit per
pixel) give the voxel's colour in that camera, and the voxel is kept and coloured with the mean
when at least ``min_views`` cameras see it and the standard deviation of its colours over
those cameras is at most ``threshold`` (by default relative to the voxel's brightness, with
the farthest quarter of the cameras left out as outliers and each camera judged by its best
footprint pixel: see ``_photo.consistency``; with ``sub_points`` n, the registered method's
default 3, the most consistent of n^3 points spread through the voxel, bilinear samples, the
centre first and the search ended at the first point that passes); then the footprints of the
kept voxels are set in the occlusion maps, which hides what lies behind them from the later
layers. Within a layer the voxels are independent, so they run in parallel in blocks with
per-thread scratch arrays, with the same result in any order.
"""

import math

import numba
import numpy as np
from numba import prange

from ..errors import InputError
from ..progress import check_cancelled, report, subrange
from ._photo import consistency, mark, points_consistency, points_scratch
from ._project import bit_planes

#: Layer thickness in voxel edge lengths (thin layers limit occlusion within one layer).
LAYER = 0.5


def hull_facets(points, scale):
    """Facet planes (F, 4) (n, d) with ``n . X + d <= 0`` inside the convex hull of ``points``.

    Flat or tiny camera sets (a single ring, two cameras) are thickened by ``1e-6 * scale`` so
    the hull is always a solid.
    """
    from scipy.spatial import ConvexHull
    p = np.asarray(points, np.float64).reshape(-1, 3)
    eps = 1e-6 * float(scale)
    offs = np.concatenate([np.zeros((1, 3)), eps * np.eye(3), -eps * np.eye(3)])
    q = (p[:, None, :] + offs[None]).reshape(-1, 3)
    return np.ascontiguousarray(ConvexHull(q).equations, np.float64)


#: Voxels per block of ``_hull_distance``: facets that cannot be the largest anywhere in a
#: block's bounding box are left out of its voxels' maxima.
HULL_BLOCK = 1024


@numba.njit(parallel=True, cache=True, nogil=True)
def _hull_distance(ijk, origin, vs, eq, out):
    """``out[m] = max_k (eq[k, :3] . X_m + eq[k, 3])`` at the centres of voxels ``ijk`` (m, 3).

    Per block of ``HULL_BLOCK`` consecutive voxels, a facet whose largest value over the
    block's bounding box (at a corner, the function being linear) lies below the smallest
    value there of some other facet is never the maximum in the block and is skipped; the
    others are evaluated exactly as without the pruning, so ``out`` is the same to the bit.
    """
    nf = eq.shape[0]
    nb = (ijk.shape[0] + HULL_BLOCK - 1) // HULL_BLOCK
    # far above the rounding of a facet value (a few 1e-16 of the scene size)
    margin = 1e-6 * vs
    for blk in prange(nb):
        a = blk * HULL_BLOCK
        b = min(a + HULL_BLOCK, ijk.shape[0])
        lo = np.empty(3)
        hi = np.empty(3)
        for ax in range(3):
            mn = ijk[a, ax]
            mx = ijk[a, ax]
            for m in range(a, b):
                mn = min(mn, ijk[m, ax])
                mx = max(mx, ijk[m, ax])
            lo[ax] = origin[ax] + mn * vs
            hi[ax] = origin[ax] + mx * vs
        fmin = np.empty(nf)
        fmax = np.empty(nf)
        floor_all = -1e300
        for k in range(nf):
            c0 = eq[k, 3]
            c1 = eq[k, 3]
            for ax in range(3):
                e0 = eq[k, ax] * lo[ax]
                e1 = eq[k, ax] * hi[ax]
                c0 += min(e0, e1)
                c1 += max(e0, e1)
            fmin[k] = c0
            fmax[k] = c1
            floor_all = max(floor_all, c0)
        active = np.empty(nf, np.int64)
        na = 0
        for k in range(nf):
            if fmax[k] >= floor_all - margin:
                active[na] = k
                na += 1
        for m in range(a, b):
            X = origin[0] + ijk[m, 0] * vs
            Y = origin[1] + ijk[m, 1] * vs
            Z = origin[2] + ijk[m, 2] * vs
            best = -1e300
            for q in range(na):
                k = active[q]
                d = eq[k, 0] * X + eq[k, 1] * Y + eq[k, 2] * Z + eq[k, 3]
                if d > best:
                    best = d
            out[m] = best


@numba.njit(parallel=True, cache=True, nogil=True)
def _grid_ijk(nx, ny, nz):
    """Indices (nx * ny * nz, 3) int32 of every voxel in C order (as ``np.indices``)."""
    ijk = np.empty((nx * ny * nz, 3), np.int32)
    for i in prange(nx):
        for j in range(ny):
            base = (i * ny + j) * nz
            for l in range(nz):
                ijk[base + l, 0] = i
                ijk[base + l, 1] = j
                ijk[base + l, 2] = l
    return ijk


@numba.njit(cache=True, nogil=True)
def _layer_order(f, fmin, thickness):
    """Layer of each voxel ``floor((f - fmin) / thickness)`` and the voxels sorted by layer
    (stable: a counting sort, the order of ``np.argsort(kind="stable")``).

    Returns
    -------
    order : (m,) int64
    starts : (layers + 1,) int64
        Voxels ``order[starts[l]:starts[l + 1]]`` form layer l.
    """
    n = f.shape[0]
    layer = np.empty(n, np.int64)
    nl = 0
    for m in range(n):
        layer[m] = int(math.floor((f[m] - fmin) / thickness))
        nl = max(nl, layer[m] + 1)
    starts = np.zeros(nl + 1, np.int64)
    for m in range(n):
        starts[layer[m] + 1] += 1
    for q in range(nl):
        starts[q + 1] += starts[q]
    pos = starts[:nl].copy()
    order = np.empty(n, np.int64)
    for m in range(n):
        order[pos[layer[m]]] = m
        pos[layer[m]] += 1
    return order, starts


@numba.njit(cache=True, nogil=True)
def _eval_voxel(m, ijk, origin, vs, R, t, intr, ortho, size, images, masks, bits, use_sil,
                threshold, min_views, allcams, kept, colors, nvis, best, chroma, max_ratio, centers,
                relative, trim, sub, scratch):
    X = origin[0] + ijk[m, 0] * vs
    Y = origin[1] + ijk[m, 1] * vs
    Z = origin[2] + ijk[m, 2] * vs
    if sub > 0:
        cams, cols, keep, terms = scratch
        nv, sd, r, g, bl = points_consistency(X, Y, Z, vs, allcams, R, t, intr, ortho, size,
                                              images, masks, bits, use_sil, chroma, max_ratio,
                                              centers, 0.0, 0.0, 0.0, -1.0, relative, trim,
                                              sub, threshold, cams, cols, keep, terms)
    else:
        nv, sd, r, g, bl = consistency(X, Y, Z, vs, allcams, R, t, intr, ortho, size, images,
                                       masks, bits, use_sil, best, chroma, max_ratio, centers,
                                       0.0, 0.0, 0.0, -1.0, relative, trim, sub, threshold)
    nvis[m] = max(nv, 0)
    if nv >= min_views and sd <= threshold:
        kept[m] = 1
        colors[m, 0] = r
        colors[m, 1] = g
        colors[m, 2] = bl


@numba.njit(cache=True, nogil=True)
def _mark_layer(c, a, b, order, ijk, origin, vs, R, t, intr, ortho, size, bits, kept):
    for q in range(a, b):
        m = order[q]
        if kept[m]:
            mark(c, origin[0] + ijk[m, 0] * vs, origin[1] + ijk[m, 1] * vs,
                 origin[2] + ijk[m, 2] * vs, vs, R, t, intr, ortho, size, bits)


@numba.njit(cache=True, nogil=True)
def _sweep_layers(l0, l1, starts, order, ijk, origin, vs, R, t, intr, ortho, size, images,
                  masks, bits, use_sil, threshold, min_views, allcams, kept, colors, nvis, best,
                  chroma, max_ratio, centers, relative, trim, sub):
    """Layers l0 .. l1 - 1 one after the other, serially (small layers)."""
    scratch = points_scratch(R.shape[0], max(sub, 1))
    for layer in range(l0, l1):
        a = starts[layer]
        b = starts[layer + 1]
        for q in range(a, b):
            _eval_voxel(order[q], ijk, origin, vs, R, t, intr, ortho, size, images, masks,
                        bits, use_sil, threshold, min_views, allcams, kept, colors, nvis, best,
                        chroma, max_ratio, centers, relative, trim, sub, scratch)
        for c in range(R.shape[0]):
            _mark_layer(c, a, b, order, ijk, origin, vs, R, t, intr, ortho, size, bits, kept)


#: Voxels of a large layer are handed to the threads in blocks of this many, round robin:
#: neighbouring voxels (which sample the same image regions) stay on one thread, while the
#: occluded and the visible parts of a layer spread over all threads.
BLOCK = 256


@numba.njit(parallel=True, cache=True, nogil=True)
def _sweep_layer_parallel(layer, nthreads, starts, order, ijk, origin, vs, R, t, intr, ortho,
                          size, images, masks, bits, use_sil, threshold, min_views, allcams,
                          kept, colors, nvis, best, chroma, max_ratio, centers, relative, trim,
                          sub):
    """One large layer: voxels in parallel over ``nthreads`` threads (one scratch set each),
    then the marks in parallel over cameras."""
    a = starts[layer]
    b = starts[layer + 1]
    nblocks = (b - a + BLOCK - 1) // BLOCK
    nthreads = max(1, min(nthreads, nblocks))
    for th in prange(nthreads):
        scratch = points_scratch(R.shape[0], max(sub, 1))
        for blk in range(th, nblocks, nthreads):
            for q in range(a + blk * BLOCK, min(a + (blk + 1) * BLOCK, b)):
                _eval_voxel(order[q], ijk, origin, vs, R, t, intr, ortho, size, images, masks,
                            bits, use_sil, threshold, min_views, allcams, kept, colors, nvis,
                            best, chroma, max_ratio, centers, relative, trim, sub, scratch)
    for c in prange(R.shape[0]):
        _mark_layer(c, a, b, order, ijk, origin, vs, R, t, intr, ortho, size, bits, kept)


@numba.njit(parallel=True, cache=True, nogil=True)
def _scatter(ijk, kept, cols, nvis, occ, dense, nv):
    """Per-voxel results of the sweep (m,) into the grids: ``occ`` and ``dense`` where
    ``kept``, ``nv`` = ``nvis`` clipped to 255 everywhere tested."""
    for m in prange(ijk.shape[0]):
        i = ijk[m, 0]
        j = ijk[m, 1]
        l = ijk[m, 2]
        nv[i, j, l] = min(nvis[m], 255)
        if kept[m]:
            occ[i, j, l] = True
            dense[i, j, l, 0] = cols[m, 0]
            dense[i, j, l, 1] = cols[m, 1]
            dense[i, j, l, 2] = cols[m, 2]


#: Layers with more voxels than this run in parallel; smaller ones serially (a parallel
#: region costs a thread wake-up, which dominates for small layers on a busy machine).
PARALLEL_LAYER = 20000


def color_voxels(views, origin, voxel_size, dims, candidates=None, threshold=0.15,
                 min_views=2, use_silhouettes=True, best_match=True, chroma=False,
                 max_ratio=3.0, relative=True, trim=0.25, sub_points=0, progress=None,
                 cancelled=None):
    """Voxel colouring of a grid.

    Parameters
    ----------
    views : Views
        Cameras, images, silhouettes.
    origin : (3,) float
        Centre of voxel (0, 0, 0) (metres).
    voxel_size : float
        Edge length (metres).
    dims : (3,) int
    candidates : (X, Y, Z) bool or uint8, optional
        Voxels to test (default: all of the grid).
    threshold : float
        Largest standard deviation over the cameras of a kept voxel's colour (a fraction of
        its brightness with ``relative``, else linear radiance units, as the images).
    min_views : int
        A voxel must be seen (some unoccluded footprint pixel) by this many cameras.
    use_silhouettes : bool
        Reject voxels that project outside a silhouette and ignore background pixels.
    best_match, chroma : bool
        Variants of the colour test (see ``_photo.consistency``).
    max_ratio : float
        With ``chroma``: largest brightness ratio between cameras of a kept voxel.
    relative : bool
        ``threshold`` is a fraction of the voxel's mean brightness (see
        ``_photo.consistency``).
    trim : float
        Share of a voxel's cameras left out of its colour test as outliers (see
        ``_photo.consistency``).
    sub_points : int
        0: colours from the footprint pixels; n > 0: the most consistent of n^3 points in the
        voxel, bilinear samples (see ``_photo.consistency``).

    Returns
    -------
    kept : (X, Y, Z) bool
        Coloured voxels (a shell: the surface seen by the cameras).
    colors : (X, Y, Z, 3) float32
        Their colours (0 elsewhere).
    info : dict
        ``tested`` (voxels tested), ``layers``, ``n_visible`` (X, Y, Z) uint8.

    Raises
    ------
    InputError
        Part of the volume lies inside the cameras' convex hull (ordinal visibility fails).
    """
    dims = tuple(int(d) for d in dims)
    origin = np.asarray(origin, np.float64)
    vs = float(voxel_size)
    if candidates is None:
        ijk = _grid_ijk(*dims)
    else:
        ijk = np.argwhere(np.asarray(candidates, bool)).astype(np.int32)
    if len(ijk) == 0:
        raise InputError("voxel_coloring: no voxel to test (the candidate volume is empty)")
    scale = float(np.ptp(views.centers, axis=0).max() + vs * max(dims))
    eq = hull_facets(views.centers, scale)
    f = np.empty(len(ijk), np.float64)
    _hull_distance(ijk, origin, vs, eq, f)
    inside = f < 0.5 * vs
    if inside.any():
        raise InputError(
            f"voxel_coloring: {int(inside.sum())} of the {len(ijk)} voxels to test lie inside "
            "the convex hull of the camera centres, where no near-to-far order exists (ordinal "
            "visibility). Put every camera on one side of the object, e.g. a ring above it "
            "(elevation high enough that the cameras' plane clears the object top), or use "
            "space_carving, which handles cameras all around")
    order, starts = _layer_order(f, float(f.min()), LAYER * vs)
    nl = len(starts) - 1
    h, w = views.masks.shape[1:]
    bits = bit_planes(views.n, h, w)
    kept = np.zeros(len(ijk), np.uint8)
    cols = np.zeros((len(ijk), 3), np.float32)
    nvis = np.zeros(len(ijk), np.int32)
    allcams = np.ones(views.n, np.uint8)
    R, t, intr, ortho, size = views.cams()
    sizes = np.diff(starts)
    nthreads = numba.get_num_threads()
    args = (starts, order, ijk, origin, vs, R, t, intr, ortho, size, views.images, views.masks,
            bits, bool(use_silhouettes), float(threshold), int(min_views), allcams, kept, cols,
            nvis, bool(best_match), bool(chroma), float(max_ratio),
            np.ascontiguousarray(views.centers, np.float64), bool(relative), float(trim),
            int(sub_points))
    layer = 0
    step = max(1, nl // 50)
    next_report = 0
    while layer < nl:
        if layer >= next_report:
            check_cancelled(cancelled)
            report(progress, layer / nl, f"voxel colouring: layer {layer} of {nl}")
            next_report = layer + step
        if sizes[layer] > PARALLEL_LAYER:
            _sweep_layer_parallel(layer, nthreads, *args)
            layer += 1
        else:
            end = layer
            while end < nl and end < next_report and sizes[end] <= PARALLEL_LAYER:
                end += 1
            end = max(end, layer + 1)
            _sweep_layers(layer, end, *args)
            layer = end
    occ = np.zeros(dims, bool)
    dense = np.zeros(dims + (3,), np.float32)
    nv = np.zeros(dims, np.uint8)
    _scatter(ijk, kept, cols, nvis, occ, dense, nv)
    report(progress, 1.0, "voxel colouring: done")
    return occ, dense, {"tested": int(len(ijk)), "layers": nl, "n_visible": nv}


def voxel_coloring(capture, params, progress=None, cancelled=None):
    """Registered method ``voxel_coloring``.

    Parameters
    ----------
    capture : core.capture.Capture
        Views whose camera centres all lie on one side of the object (their convex hull clear
        of it), object bounds, images (and silhouettes when ``use_silhouettes``).
    params : dict
        ``resolution``, ``margin``, ``threshold``, ``min_views``, ``use_silhouettes``,
        ``best_match``, ``shading_invariant``, ``silhouette``, ``background_threshold``,
        ``mesh``.

    Returns
    -------
    VoxelGrid
        Occupancy: the coloured voxels; colours (X, Y, Z, 3); ``extras``: ``tested``,
        ``layers``, ``candidates`` (voxels inside all silhouettes), ``mesh`` when asked.
    """
    from ..results import VoxelGrid
    from .grid import BYTES_PER_VOXEL, capture_grid
    from .silhouette import carve_silhouettes
    from .views import load_views

    name = "voxel_coloring"
    use_sil = bool(params["use_silhouettes"])
    origin, vs, dims = capture_grid(capture, params["resolution"], params["margin"],
                                    BYTES_PER_VOXEL[name], name)
    views = load_views(capture, params["silhouette"], params["background_threshold"],
                       need_images=True, method=name)
    candidates = None
    ncand = int(np.prod(dims))
    if use_sil:
        # the classic centre-in-every-silhouette test prunes the voxels that would be
        # rejected by their first silhouette lookup anyway
        candidates = carve_silhouettes(views, origin, vs, dims, conservative=False,
                                       dilate=0.0, cancelled=cancelled)
        ncand = int(candidates.sum())
        if ncand == 0:
            raise InputError(f"{name}: no voxel projects inside every silhouette; check the "
                             "calibration, the bounds and the masks")
    occ, dense, info = color_voxels(views, origin, vs, dims, candidates, params["threshold"],
                                    params["min_views"], use_sil,
                                    params["best_match"],
                                    params["shading_invariant"],
                                    params["max_shading_ratio"],
                                    params["relative"], params["trim"],
                                    params.get("sub_points", 0),
                                    progress=subrange(progress, 0.05, 0.95), cancelled=cancelled)
    if not occ.any():
        raise InputError(f"{name}: no voxel is photo-consistent; raise threshold (now "
                         f"{params['threshold']}) or lower min_views")
    extras = {"method": name, "views": views.n, "tested": int(np.prod(dims)),
              "candidates": ncand, "layers": info["layers"], "n_visible": info["n_visible"]}
    grid = VoxelGrid(occ, origin, vs, dense, extras=extras)
    if params.get("mesh"):
        from .mesh import grid_mesh
        extras["mesh"] = grid_mesh(grid)
    report(progress, 1.0, f"{name}: {int(occ.sum())} coloured voxels")
    return grid
