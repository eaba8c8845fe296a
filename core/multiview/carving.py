"""Space carving (Kutulakos and Seitz, 2000) by multi-pass plane sweep: the photo hull.

Starting from the (conservative) visual hull, a plane sweeps the grid along each of the six
principal directions (+x, -x, +y, -y, +z, -z). At each plane only the cameras that lie behind
it (already swept; at least one voxel before the plane along the sweep) are consulted, so the
voxels already passed are exactly the ones that may occlude the current plane from them: the
footprints of the surface voxels that survive a plane are marked in those cameras' occlusion
maps (one bit per pixel, cleared at the start of each sweep). A surface voxel of the plane
(occupied, with an empty 6-neighbour) seen by at least ``min_views`` of the active cameras
whose colours there differ by more than ``threshold`` (standard deviation over cameras, by
default relative to the voxel's brightness, the farthest ``trim`` share of the cameras left out
as outliers: see ``_photo.consistency``) is carved. A camera judges a voxel only when it lies
within ``max_view_angle_deg`` of the model's outward normal there (the mean direction of the
empty voxels around it): at grazing views the centre of a voxel that the surface merely cuts
projects onto surface points far from the one it stands for, and on a rendered cup those views
alone carved a tenth of its outer wall. Sweeps repeat until a whole pass carves nothing (or
``max_passes``); what remains is the photo hull, contained in the visual hull it started from.

Each pass ends with Kutulakos and Seitz's combined check (``combined``): every surface voxel is
judged once more with all the cameras that see it, whichever side they lie on, visibility
from z-buffers of the current shape. On the Cycles cup the sweeps alone leave a layer on the
cavity floor that the high cameras on one side cannot tell from the floor.

With ``sub_points`` (the default, 3) a voxel is judged at 27 points spread through it, each
camera's colour the bilinear sample at a point's projection, and the most consistent point
counts: every camera must agree on one 3-D point, but the surface may pass anywhere through
the voxel. Without the pixel quantisation of footprint colours, the spread of the colours of
a point on the cup's outer wall drops from 0.09 to 0.03 of its brightness (median), which
allows a threshold of 0.065 (with the farthest 40 % of the cameras left out) where footprints
needed 0.23.

A wrongly carved surface voxel exposes the voxel behind it, which the cameras see at the
wrong depth and so carve as well: errors cascade. ``min_views`` above 2 damps the cascade,
since the voxels at the bottom of a narrow hole are seen by few cameras.
"""

import math

import numba
import numpy as np
from numba import prange

from ..progress import check_cancelled, report
from ._photo import consistency, mark
from ._project import bit_planes, cam_point, to_pixel


@numba.njit(inline="always", cache=True, nogil=True)
def _index(axis, k, p, q):
    k = np.int64(k)
    p = np.int64(p)
    q = np.int64(q)
    if axis == 0:
        return k, p, q
    if axis == 1:
        return p, k, q
    return p, q, k


@numba.njit(inline="always", cache=True, nogil=True)
def _is_surface(occ, i, j, l):
    nx, ny, nz = occ.shape
    if i == 0 or j == 0 or l == 0 or i == nx - 1 or j == ny - 1 or l == nz - 1:
        return True
    return (occ[i - 1, j, l] == 0 or occ[i + 1, j, l] == 0 or occ[i, j - 1, l] == 0
            or occ[i, j + 1, l] == 0 or occ[i, j, l - 1] == 0 or occ[i, j, l + 1] == 0)


@numba.njit(cache=True, nogil=True)
def _normal(occ, i, j, l, rad):
    """Outward unit normal of the voxel model at (i, j, l): the mean offset of the empty
    voxels (out of the grid counts as empty) within ``rad`` voxels; (0, 0, 0) when balanced."""
    nx, ny, nz = occ.shape
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for a in range(-rad, rad + 1):
        for b in range(-rad, rad + 1):
            for c in range(-rad, rad + 1):
                if a * a + b * b + c * c > rad * rad:
                    continue
                p = i + a
                q = j + b
                r = l + c
                if p < 0 or q < 0 or r < 0 or p >= nx or q >= ny or r >= nz or occ[p, q, r] == 0:
                    sx += a
                    sy += b
                    sz += c
    norm = math.sqrt(sx * sx + sy * sy + sz * sz)
    if norm == 0.0:
        return 0.0, 0.0, 0.0
    return sx / norm, sy / norm, sz / norm


@numba.njit(cache=True, nogil=True)
def _sweep(occ, axis, sign, origin, vs, centers, R, t, intr, ortho, size, images, masks, bits,
           use_sil, threshold, min_views, lead, best, chroma, max_ratio, cos_min, relative, trim,
           sub):
    dims = occ.shape
    nk = dims[axis]
    n1 = dims[1] if axis == 0 else dims[0]
    n2 = dims[1] if axis == 2 else dims[2]
    n = R.shape[0]
    active = np.zeros(n, np.uint8)
    markable = np.zeros(n, np.uint8)
    flag = np.zeros((n1, n2), np.uint8)
    carved = 0
    for step in range(nk):
        k = step if sign > 0 else nk - 1 - step
        plane = origin[axis] + k * vs
        nact = 0
        for c in range(n):
            behind = (plane - centers[c, axis]) * sign
            markable[c] = 1 if behind > 0.0 else 0
            if behind > max(vs, lead[c]):
                active[c] = 1
                nact += 1
            else:
                active[c] = 0
        # 1. evaluate the plane's surface voxels (0 keep, 1 carve, 2 not a surface voxel)
        for p in prange(n1):
            for q in range(n2):
                i, j, l = _index(axis, k, p, q)
                flag[p, q] = 2
                if occ[i, j, l] == 0 or not _is_surface(occ, i, j, l):
                    continue
                flag[p, q] = 0
                if nact < min_views:
                    continue
                ux, uy, uz = _normal(occ, i, j, l, 2)
                nv, sd, r, g, b = consistency(origin[0] + i * vs, origin[1] + j * vs,
                                              origin[2] + l * vs, vs, active, R, t, intr, ortho,
                                              size, images, masks, bits, use_sil, best, chroma,
                                              max_ratio, centers, ux, uy, uz, cos_min,
                                              relative, trim, sub, threshold)
                if nv < 0 or (nv >= min_views and sd > threshold):
                    flag[p, q] = 1
        for p in range(n1):
            for q in range(n2):
                if flag[p, q] == 1:
                    i, j, l = _index(axis, k, p, q)
                    occ[i, j, l] = 0
                    carved += 1
        # 2. the surface voxels left in the plane occlude what lies beyond them
        for c in prange(n):
            if markable[c] == 0:
                continue
            for p in range(n1):
                for q in range(n2):
                    i, j, l = _index(axis, k, p, q)
                    # survivors, and voxels the carving of this plane has just exposed
                    if flag[p, q] == 0 or (flag[p, q] == 2 and occ[i, j, l] == 1
                                           and _is_surface(occ, i, j, l)):
                        mark(c, origin[0] + i * vs, origin[1] + j * vs, origin[2] + l * vs, vs,
                             R, t, intr, ortho, size, bits)
    return carved


@numba.njit(parallel=True, cache=True, nogil=True)
def _combined_check(occ, ijk, origin, vs, centers, R, t, intr, ortho, size, images, masks,
                    bits, zb, tol, use_sil, threshold, min_views, best, chroma, max_ratio,
                    cos_min, relative, trim, sub, flag):
    """Judge every surface voxel ``ijk[m]`` with all the cameras that see it: those in whose
    z-buffer ``zb`` (of the current surface) its centre lies within ``tol`` metres of the
    front. ``flag[m]`` = 1 marks the voxels to carve (``bits`` stays clear: the z-buffer
    decides visibility)."""
    n = R.shape[0]
    for m in prange(ijk.shape[0]):
        i = ijk[m, 0]
        j = ijk[m, 1]
        l = ijk[m, 2]
        X = origin[0] + i * vs
        Y = origin[1] + j * vs
        Z = origin[2] + l * vs
        active = np.zeros(n, np.uint8)
        nact = 0
        for c in range(n):
            x, y, z = cam_point(R, t, c, X, Y, Z)
            if ortho[c] == 0 and z <= 0.5 * vs:
                continue
            u, v = to_pixel(intr, ortho, c, x, y, z)
            pu = int(math.floor(u + 0.5))
            pv = int(math.floor(v + 0.5))
            if pu < 0 or pv < 0 or pu >= size[c, 0] or pv >= size[c, 1]:
                continue
            if z <= zb[c, pv, pu] + tol:
                active[c] = 1
                nact += 1
        flag[m] = 0
        if nact < min_views:
            continue
        ux, uy, uz = _normal(occ, i, j, l, 2)
        nv, sd, r, g, b = consistency(X, Y, Z, vs, active, R, t, intr, ortho, size, images,
                                      masks, bits, use_sil, best, chroma, max_ratio, centers,
                                      ux, uy, uz, cos_min, relative, trim, sub, threshold)
        if nv < 0 or (nv >= min_views and sd > threshold):
            flag[m] = 1


def _carve_combined(views, occ, origin, vs, cams, threshold, min_views, use_silhouettes,
                    best_match, chroma, max_ratio, cos_min, relative, trim, sub, bits):
    """One combined check over the surface voxels of ``occ`` (carved in place); returns the
    number carved."""
    from .visibility import surface_mask, zbuffers
    ijk = np.argwhere(surface_mask(occ.view(bool))).astype(np.int32)
    if len(ijk) == 0:
        return 0
    zb = zbuffers(ijk, origin, vs, views)
    flag = np.zeros(len(ijk), np.uint8)
    R, t, intr, ortho, size = cams
    bits[:] = 0
    _combined_check(occ, ijk, origin, vs, views.centers, R, t, intr, ortho, size,
                    views.images, views.masks, bits, zb, COMBINED_TOLERANCE * vs,
                    use_silhouettes, threshold, min_views, best_match, chroma, max_ratio,
                    cos_min, relative, trim, sub, flag)
    gone = ijk[flag.astype(bool)]
    occ[gone[:, 0], gone[:, 1], gone[:, 2]] = 0
    return int(len(gone))


#: Depth tolerance of the combined check's visibility test, in voxel edge lengths: the
#: z-buffer splats each surface voxel over the box bounding its projected ball, so a visible
#: voxel's centre may lie up to about one voxel behind a neighbour's splat.
COMBINED_TOLERANCE = 1.0


def carve_space(views, occ, origin, voxel_size, threshold=0.065, min_views=5,
                use_silhouettes=True, max_passes=20, min_angle_deg=10.0, best_match=True,
                chroma=False, max_ratio=3.0, max_view_angle_deg=60.0, relative=True, trim=0.4,
                combined=True, sub_points=3, progress=None, cancelled=None):
    """Carve a voxel grid down to its photo hull, in place.

    Parameters
    ----------
    views : Views
        Cameras, images, silhouettes.
    occ : (X, Y, Z) uint8
        Start volume (the visual hull); carved in place.
    origin : (3,) float
        Centre of voxel (0, 0, 0) (metres).
    voxel_size : float
    threshold : float
        Largest colour standard deviation over the cameras of a kept voxel (a fraction of
        its brightness with ``relative``, else linear radiance).
    min_views : int
        A surface voxel is judged only when at least this many active cameras see it.
    use_silhouettes : bool
        Also carve voxels that project outside a silhouette of an active camera.
    max_passes : int
        Passes of six sweeps at most.
    min_angle_deg : float
        A camera judges a plane only once it lies this far behind it, as an angle seen from
        the grid centre (degrees); cameras nearly in the plane would look along it, through
        voxels of the same plane that are not yet marked. Every camera behind the plane still
        receives the plane's occlusion marks.
    best_match : bool
        Judge each camera by its footprint pixel closest to the common colour (tolerates the
        sub-voxel placement of the surface in a voxel; see ``_photo.consistency``) rather
        than by its footprint mean.
    chroma : bool
        Compare brightness-normalised colours (see ``_photo.consistency``).
    max_ratio : float
        With ``chroma``: largest brightness ratio between cameras of a kept voxel.
    max_view_angle_deg : float
        A camera judges a voxel only within this angle of the model's outward normal there
        (degrees; 180 = every camera).
    relative : bool
        ``threshold`` is a fraction of the voxel's mean brightness.
    trim : float
        Share of a voxel's cameras left out of its test as outliers.
    combined : bool
        After the six sweeps of each pass, judge every surface voxel once more with all the
        cameras that see it, whichever side of it they lie on (visibility from z-buffers of
        the current shape): Kutulakos and Seitz's combined check, which no single sweep can
        make since each sees only the cameras on one side.
    sub_points : int
        0: each camera's colour from the voxel's footprint pixels (``best_match``); n > 0:
        judge the voxel at n^3 points within it with bilinear samples and keep the most
        consistent (see ``_photo.consistency``).

    Returns
    -------
    dict
        ``passes`` run, ``carved`` per pass (list of int, sweeps and combined check),
        ``combined`` (of those, carved by the combined check).
    """
    origin = np.asarray(origin, np.float64)
    h, w = views.masks.shape[1:]
    R, t, intr, ortho, size = views.cams()
    centre = origin + 0.5 * (np.asarray(occ.shape) - 1) * float(voxel_size)
    lead = np.sin(np.radians(float(min_angle_deg))) * np.linalg.norm(views.centers - centre,
                                                                      axis=1)
    cos_min = math.cos(math.radians(float(max_view_angle_deg))) if max_view_angle_deg < 180 \
        else -1.0
    carved = []
    by_combined = []
    sweeps = [(a, s) for a in range(3) for s in (1, -1)]
    for p in range(int(max_passes)):
        total = 0
        for si, (axis, sign) in enumerate(sweeps):
            check_cancelled(cancelled)
            report(progress, (p + si / 6.0) / max_passes,
                   f"space carving: pass {p + 1}, sweep {'+-'[sign < 0]}{'xyz'[axis]}")
            bits = bit_planes(views.n, h, w)
            total += _sweep(occ, axis, sign, origin, float(voxel_size), views.centers, R, t,
                            intr, ortho, size, views.images, views.masks, bits,
                            bool(use_silhouettes), float(threshold), int(min_views), lead,
                            bool(best_match), bool(chroma), float(max_ratio), cos_min,
                            bool(relative), float(trim), int(sub_points))
        if combined:
            check_cancelled(cancelled)
            n_comb = _carve_combined(views, occ, origin, float(voxel_size),
                                     (R, t, intr, ortho, size), float(threshold),
                                     int(min_views), bool(use_silhouettes), bool(best_match),
                                     bool(chroma), float(max_ratio), cos_min, bool(relative),
                                     float(trim), int(sub_points), bits)
            by_combined.append(n_comb)
            total += n_comb
        carved.append(int(total))
        if total == 0:
            break
    report(progress, 1.0, "space carving: done")
    return {"passes": len(carved), "carved": carved, "combined": by_combined}


def space_carving(capture, params, progress=None, cancelled=None):
    """Registered method ``space_carving``: the photo hull of a capture.

    Parameters
    ----------
    capture : core.capture.Capture
        Views from all around (any layout), object bounds, images, silhouettes.
    params : dict
        ``resolution``, ``margin``, ``threshold``, ``min_views``, ``max_passes``,
        ``min_angle_deg``, ``use_silhouettes``, ``best_match``, ``shading_invariant``,
        ``silhouette``, ``background_threshold``, ``dilate``, ``mesh``.

    Returns
    -------
    VoxelGrid
        Occupancy: the photo hull (solid); colours on its surface voxels (mean over the
        cameras that see each); ``extras``: ``visual_hull`` (voxels at the start),
        ``passes``, ``carved`` (per pass), ``surface``, ``mesh`` when asked.
    """
    from ..errors import InputError
    from ..progress import subrange
    from ..results import VoxelGrid
    from .grid import BYTES_PER_VOXEL, capture_grid
    from .silhouette import carve_silhouettes
    from .views import load_views
    from .visibility import colored_grid

    name = "space_carving"
    origin, vs, dims = capture_grid(capture, params["resolution"], params["margin"],
                                    BYTES_PER_VOXEL[name], name)
    views = load_views(capture, params["silhouette"], params["background_threshold"],
                       need_images=True, method=name)
    occ = carve_silhouettes(views, origin, vs, dims, conservative=True,
                            dilate=params.get("dilate", 0.0), cancelled=cancelled)
    n_hull = int(occ.sum())
    if n_hull == 0:
        raise InputError(f"{name}: the visual hull is empty: no voxel projects inside every "
                         "silhouette; check the calibration, the bounds and the masks")
    report(progress, 0.05, f"{name}: visual hull of {n_hull} voxels")
    info = carve_space(views, occ, origin, vs, params["threshold"], params["min_views"],
                       params["use_silhouettes"], params["max_passes"],
                       params.get("min_angle_deg", 10.0), params["best_match"],
                       params["shading_invariant"],
                       params["max_shading_ratio"],
                       params["max_view_angle_deg"], params["relative"],
                       params["trim"], params.get("combined", True),
                       params.get("sub_points", 0),
                       progress=subrange(progress, 0.05, 0.9), cancelled=cancelled)
    occ = occ.view(bool)
    if not occ.any():
        raise InputError(f"{name}: every voxel was carved; raise threshold (now "
                         f"{params['threshold']})")
    dense, surf, _ = colored_grid(occ, origin, vs, views)
    extras = {"method": name, "views": views.n, "visual_hull": n_hull,
              "passes": info["passes"], "carved": info["carved"],
              "carved_combined": info["combined"], "surface": surf}
    grid = VoxelGrid(occ, origin, vs, dense, extras=extras)
    if params.get("mesh"):
        from .mesh import grid_mesh
        extras["mesh"] = grid_mesh(grid)
    report(progress, 1.0, f"{name}: {int(occ.sum())} voxels after {info['passes']} passes")
    return grid
