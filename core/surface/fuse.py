"""One-call entry points for the pipeline and the command line: ``fuse`` (``scan --fuse``),
``align_files`` (``scanlab align``) and ``mesh_file`` (``scanlab mesh``)."""

import numpy as np

from ..errors import InputError
from ..io.ply import read_ply, write_ply
from ..results import DepthMap, Mesh, NormalMap, PointCloud
from ._common import estimate_normals, transform_points, vertex_normals
from .clean import clean_mesh
from .icp import icp
from .poisson import poisson_reconstruct
from .tsdf import tsdf_from_points, tsdf_fuse

FUSE_METHODS = ("tsdf", "poisson")


def _oriented(result, k=12):
    """(points, normals, colors or None) of one result, normals oriented outward / to the camera."""
    if isinstance(result, DepthMap):
        v = result.valid()
        if v.sum() < 3:
            return None
        pts = result.camera.backproject(np.where(v, result.depth, np.nan))[v]
        nrm = estimate_normals(pts, k=k, orient="viewpoint", viewpoint=result.camera.center)
        cols = None if result.colors is None else np.asarray(result.colors, np.float64)
        if cols is not None and cols.ndim == 2:
            cols = np.repeat(cols[:, :, None], 3, axis=2)
        return pts, nrm, None if cols is None else cols[v]
    if isinstance(result, NormalMap):
        if result.depth is None:
            raise InputError("fuse: a normal map without depth has no points to fuse")
        d = np.asarray(result.depth, np.float64)
        v = np.isfinite(d) & (d > 0)
        if result.mask is not None:
            v &= result.mask
        if v.sum() < 3:
            return None
        pts = result.camera.backproject(np.where(v, d, np.nan))[v]
        return pts, np.asarray(result.normals, np.float64)[v], None
    if isinstance(result, Mesh):
        nrm = result.normals if result.normals is not None else \
            vertex_normals(result.vertices, result.faces)
        return np.asarray(result.vertices, np.float64), np.asarray(nrm, np.float64), result.colors
    if isinstance(result, PointCloud):
        if result.normals is None:
            raise InputError("fuse: a point cloud without normals cannot be meshed; give "
                             "oriented points (normals) or depth maps with their cameras")
        return np.asarray(result.points, np.float64), np.asarray(result.normals, np.float64), \
            result.colors
    raise InputError(f"fuse: cannot fuse a {type(result).__name__}; give depth maps, normal "
                     "maps, point clouds with normals or meshes")


def fuse(results, method="tsdf", clean=True, progress=None, cancelled=None, **params):
    """Merge several views / sweeps of one rig into one mesh.

    Parameters
    ----------
    results : result or list of results
        ``DepthMap`` (with cameras: fused by TSDF directly, or lifted to points with normals
        oriented toward the camera for Poisson), ``NormalMap`` with depth, ``PointCloud`` with
        normals, ``Mesh``.
    method : {"tsdf", "poisson"}
    clean : bool
        Remove components smaller than 1 % of the largest afterwards.
    params
        Passed to :func:`tsdf_fuse` / :func:`tsdf_from_points` or :func:`poisson_reconstruct`
        (``resolution``, ``voxel_size``, ``depth``, ``screening``, ``trim`` ...).

    Returns
    -------
    Mesh
        With attribute ``weight`` (tsdf) or ``density`` (poisson), vertex colours when the
        inputs have them.
    """
    if method not in FUSE_METHODS:
        raise InputError(f"fuse: method {method!r} is not one of {', '.join(FUSE_METHODS)}")
    if not isinstance(results, (list, tuple)):
        results = [results]
    if not results:
        raise InputError("fuse: nothing to fuse")
    if method == "tsdf" and all(isinstance(r, DepthMap) for r in results):
        mesh = tsdf_fuse(list(results), progress=progress, cancelled=cancelled, **params)
    else:
        parts = [p for p in (_oriented(r) for r in results) if p is not None]
        if not parts:
            raise InputError("fuse: the results hold no valid points")
        pts = np.concatenate([p[0] for p in parts])
        nrm = np.concatenate([p[1] for p in parts])
        has_c = all(p[2] is not None for p in parts)
        cols = np.concatenate([np.asarray(p[2], np.float64).reshape(-1, 3) for p in parts]) \
            if has_c else None
        if method == "tsdf":
            mesh = tsdf_from_points(pts, nrm, colors=cols, progress=progress,
                                    cancelled=cancelled, **params)
        else:
            mesh = poisson_reconstruct(pts, nrm, progress=progress, cancelled=cancelled, **params)
            if cols is not None and len(mesh.vertices):
                from ._common import kdtree
                nearest = kdtree(pts).query(mesh.vertices, workers=-1)[1]
                mesh.colors = cols[nearest].astype(np.float32)
    if clean and len(mesh.faces):
        mesh, _ = clean_mesh(mesh)
    return mesh


def _cloud_from_ply(path):
    d = read_ply(path)
    extra = {k: v for k, v in d.items() if k not in ("points", "normals", "colors", "faces")
             and np.ndim(v) == 1 and len(v) == len(d["points"])}
    return d, PointCloud(d["points"], d.get("colors"), d.get("normals"), extra)


def align_files(source, target, out, **params):
    """``scanlab align SOURCE.ply TARGET.ply --out ALIGNED.ply``.

    Aligns SOURCE onto TARGET by ICP (``params`` go to :func:`icp`: ``method``, ``trim``,
    ``max_distance``, ``levels`` ...), writes SOURCE with the transform applied to ``out``
    (same points in the same order, normals rotated, colours, faces and other properties
    kept) and returns ``(T, rmse)``: the (4, 4) transform and the inlier RMSE (metres).
    """
    src_d, src = _cloud_from_ply(source)
    _, tgt = _cloud_from_ply(target)
    res = icp(src, tgt, **params)
    T = res.transform
    pts = transform_points(T, src.points)
    nrm = None if src.normals is None else src.normals @ T[:3, :3].T
    write_ply(out, pts, colors=src.colors, normals=nrm, faces=src_d.get("faces"),
              attributes=src.attributes)
    return T, res.rmse


def mesh_file(points_ply, method, out, estimate_missing_normals=False, **params):
    """``scanlab mesh POINTS.ply --method poisson|tsdf --out MESH.ply``.

    Reads oriented points (PLY with ``nx ny nz``; without normals an error, unless
    ``estimate_missing_normals`` orients PCA normals away from the centroid), meshes them by
    screened Poisson (``depth``, ``screening``, ``trim``) or by volumetric fusion of the
    oriented points (``resolution``, ``voxel_size``, ``truncation``), cleans small components,
    writes ``out`` and returns the :class:`Mesh`.
    """
    if method not in FUSE_METHODS:
        raise InputError(f"mesh: method {method!r} is not one of {', '.join(FUSE_METHODS)}")
    _, cloud = _cloud_from_ply(points_ply)
    if cloud.normals is None:
        if not estimate_missing_normals:
            raise InputError(f"{points_ply}: the points have no normals (nx, ny, nz); "
                             f"{method} needs oriented points")
        cloud.normals = estimate_normals(cloud.points, orient="outward")
    mesh = fuse(cloud, method=method, **params)
    mesh.save(out)
    return mesh
