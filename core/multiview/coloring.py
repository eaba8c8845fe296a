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
footprint pixel: see ``_photo.consistency``); then the footprints of the kept voxels are
set in the occlusion maps, which hides what lies behind them from the later layers.
"""

import numba
import numpy as np
from numba import prange

from ..errors import InputError
from ..progress import check_cancelled, report, subrange
from ._photo import consistency, mark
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


@numba.njit(parallel=True, cache=True, nogil=True)
def _hull_distance(ijk, origin, vs, eq, out):
    for m in prange(ijk.shape[0]):
        X = origin[0] + ijk[m, 0] * vs
        Y = origin[1] + ijk[m, 1] * vs
        Z = origin[2] + ijk[m, 2] * vs
        best = -1e300
        for k in range(eq.shape[0]):
            d = eq[k, 0] * X + eq[k, 1] * Y + eq[k, 2] * Z + eq[k, 3]
            if d > best:
                best = d
        out[m] = best


@numba.njit(cache=True, nogil=True)
def _eval_voxel(m, ijk, origin, vs, R, t, intr, ortho, size, images, masks, bits, use_sil,
                threshold, min_views, allcams, kept, colors, nvis, best, chroma, max_ratio, centers,
                relative, trim, sub):
    X = origin[0] + ijk[m, 0] * vs
    Y = origin[1] + ijk[m, 1] * vs
    Z = origin[2] + ijk[m, 2] * vs
    nv, sd, r, g, bl = consistency(X, Y, Z, vs, allcams, R, t, intr, ortho, size, images,
                                   masks, bits, use_sil, best, chroma, max_ratio, centers, 0.0,
                                   0.0, 0.0, -1.0, relative, trim, sub, threshold)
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
    for layer in range(l0, l1):
        a = starts[layer]
        b = starts[layer + 1]
        for q in range(a, b):
            _eval_voxel(order[q], ijk, origin, vs, R, t, intr, ortho, size, images, masks,
                        bits, use_sil, threshold, min_views, allcams, kept, colors, nvis, best,
                        chroma, max_ratio, centers, relative, trim, sub)
        for c in range(R.shape[0]):
            _mark_layer(c, a, b, order, ijk, origin, vs, R, t, intr, ortho, size, bits, kept)


@numba.njit(parallel=True, cache=True, nogil=True)
def _sweep_layer_parallel(layer, starts, order, ijk, origin, vs, R, t, intr, ortho, size,
                          images, masks, bits, use_sil, threshold, min_views, allcams, kept,
                          colors, nvis, best, chroma, max_ratio, centers, relative, trim, sub):
    """One large layer: voxels in parallel, then the marks in parallel over cameras."""
    a = starts[layer]
    b = starts[layer + 1]
    for q in prange(a, b):
        _eval_voxel(order[q], ijk, origin, vs, R, t, intr, ortho, size, images, masks, bits,
                    use_sil, threshold, min_views, allcams, kept, colors, nvis, best, chroma,
                    max_ratio, centers, relative, trim, sub)
    for c in prange(R.shape[0]):
        _mark_layer(c, a, b, order, ijk, origin, vs, R, t, intr, ortho, size, bits, kept)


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
        ijk = np.indices(dims, dtype=np.int32).reshape(3, -1).T.copy()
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
    layer = np.floor((f - f.min()) / (LAYER * vs)).astype(np.int64)
    nl = int(layer.max()) + 1
    order = np.argsort(layer.astype(np.int16 if nl < 32000 else np.int32), kind="stable")
    starts = np.zeros(nl + 1, np.int64)
    np.cumsum(np.bincount(layer, minlength=nl), out=starts[1:])
    h, w = views.masks.shape[1:]
    bits = bit_planes(views.n, h, w)
    kept = np.zeros(len(ijk), np.uint8)
    cols = np.zeros((len(ijk), 3), np.float32)
    nvis = np.zeros(len(ijk), np.int32)
    allcams = np.ones(views.n, np.uint8)
    R, t, intr, ortho, size = views.cams()
    sizes = np.diff(starts)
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
            _sweep_layer_parallel(layer, *args)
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
    sel = kept.astype(bool)
    occ[tuple(ijk[sel].T)] = True
    dense[tuple(ijk[sel].T)] = cols[sel]
    nv[tuple(ijk.T)] = np.minimum(nvis, 255)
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
