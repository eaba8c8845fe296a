"""One-call entry points for the pipeline and the command line: ``fuse`` (``scan --fuse``),
``fuse_scans`` (the fused / textured model of one or more scans with its accuracy),
``align_files`` (``scanlab align``) and ``mesh_file`` (``scanlab mesh``)."""

import time

import numpy as np

from ..errors import InputError
from ..io.ply import read_ply, write_ply
from ..results import CameraSet, DepthMap, Mesh, NormalMap, PointCloud, VoxelGrid
from ._common import estimate_normals, transform_points, vertex_normals
from .clean import clean_mesh
from .poisson import poisson_reconstruct
from .tsdf import tsdf_from_points, tsdf_fuse

FUSE_METHODS = ("tsdf", "poisson")


def _oriented(result, k=12, estimate=False):
    """(points, normals, colors or None) of one result, normals oriented outward / to the camera.

    Points without normals get PCA normals turned away from the centroid when ``estimate``
    (always for voxel surfaces and structure-from-motion points, which never have normals)."""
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
        if len(result.faces) == 0:
            return _oriented(PointCloud(result.vertices, result.colors, result.normals), k,
                             estimate)
        nrm = result.normals if result.normals is not None else \
            vertex_normals(result.vertices, result.faces)
        return np.asarray(result.vertices, np.float64), np.asarray(nrm, np.float64), result.colors
    if isinstance(result, VoxelGrid):
        mesh = result.extras.get("mesh")
        return _oriented(mesh if mesh is not None else result.surface_points(), k, True)
    if isinstance(result, CameraSet):
        return _oriented(result.points, k, True)
    if isinstance(result, PointCloud):
        if result.normals is None and not estimate:
            raise InputError("fuse: a point cloud without normals cannot be meshed; give "
                             "oriented points (normals), depth maps with their cameras, or "
                             "estimate_missing_normals=True")
        if len(result.points) < 3:
            return None
        pts = np.asarray(result.points, np.float64)
        # points without normals (voxel surfaces, sparse structure from motion): PCA normals
        # turned away from the centroid, right for the closed, roughly convex objects scanned
        nrm = estimate_normals(pts, k=k, orient="outward") if result.normals is None else \
            np.asarray(result.normals, np.float64)
        return pts, nrm, result.colors
    raise InputError(f"fuse: cannot fuse a {type(result).__name__}; give depth maps, normal "
                     "maps, point clouds, voxel grids or meshes")


def fuse(results, method="tsdf", clean=True, estimate_missing_normals=False, progress=None,
         cancelled=None, **params):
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
    estimate_missing_normals : bool
        Give point clouds without normals PCA normals turned away from their centroid
        (right for closed, roughly convex objects) instead of refusing them.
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
        parts = [p for p in (_oriented(r, estimate=estimate_missing_normals) for r in results)
                 if p is not None]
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


def colour_views(capture):
    """One colour image per camera of a capture, for texturing.

    Per camera the frame the rig marks as its plain colour image (``ambient``, the
    ``white`` pattern of structured light, the ``amplitude`` of a time-of-flight camera), the
    only frame when there is one, else the per-pixel maximum over the camera's frames (a laser
    or shadow sweep lights every point in some frame).

    Returns
    -------
    cameras : list of Camera
    images : list of (H, W, 3) float32
        Linear colour.
    """
    cams, imgs = [], []
    for cam in capture.cameras:
        idx = capture.frames_of(cam.name)
        if not idx:
            continue
        marked = [i for i in idx if capture.frames[i].get("ambient") or
                  capture.frames[i].get("amplitude") or
                  capture.frames[i].get("pattern") == "white"]
        if marked:
            img = capture.image(marked[0])
        elif len(idx) == 1:
            img = capture.image(idx[0])
        else:
            img = capture.image(idx[0])
            for i in idx[1:]:
                img = np.maximum(img, capture.image(i))
        img = np.asarray(img, np.float32)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        cams.append(cam)
        imgs.append(img[:, :, :3])
    if not cams:
        raise InputError("the capture has no images to texture from")
    return cams, imgs


def surface_mesh(result):
    """The triangle mesh of a result, for texturing without fusion (a depth map's grid mesh,
    a voxel grid's marching-cubes mesh, a mesh); InputError for results without triangles."""
    mesh = None
    if isinstance(result, DepthMap):
        mesh = result.to_mesh()
    elif isinstance(result, NormalMap) and result.depth is not None:
        mesh = DepthMap(result.depth, result.camera, mask=result.mask).to_mesh()
    elif isinstance(result, VoxelGrid):
        mesh = result.extras.get("mesh")
    elif isinstance(result, Mesh):
        mesh = result
    if mesh is None or len(mesh.faces) == 0:
        raise InputError(f"--texture: a {result.kind} result has no triangles to texture; "
                         "add --fuse poisson (or tsdf) to mesh it first")
    return mesh


def cap0_bounds(captures, margin=0.05):
    """The first capture's object box grown by ``margin`` of its diagonal, or None."""
    b = captures[0].bounds
    if b is None:
        return None
    pad = margin * float(np.linalg.norm(b[1] - b[0]))
    return b[0] - pad, b[1] + pad


def _psnr(rendered, captured):
    """PSNR (dB) of ``rendered`` against ``captured`` linear pixels in [0, 1]: ``(srgb,
    peak)``, the first on sRGB-encoded values with peak 1 (what the 8-bit pictures show),
    the second on linear values with the brightest captured pixel as the peak (stricter for
    dark captures, whose linear PSNR against 1 says little)."""
    from ..io.images import linear_to_srgb
    a = np.clip(np.asarray(rendered, np.float64), 0.0, 1.0)
    b = np.clip(np.asarray(captured, np.float64), 0.0, 1.0)

    def db(peak, mse):
        if peak <= 0:
            return float("nan")
        return float("inf") if mse == 0 else float(10.0 * np.log10(peak * peak / mse))

    mse_srgb = float(np.mean((linear_to_srgb(a).astype(np.float64) - linear_to_srgb(b)) ** 2))
    return db(1.0, mse_srgb), db(float(b.max()), float(np.mean((a - b) ** 2)))


def fuse_scans(results, captures, method=None, texture=False, texture_size=1024,
               progress=None, cancelled=None, **params):
    """The fused and / or textured model of one or more scans of one object, with its accuracy.

    Parameters
    ----------
    results : list of results
        One result per scan (each in world coordinates, e.g. the views of a rig turned about
        the object).
    captures : list of Capture
        The scans' captures (colour images to bake from; ground truth for the metrics).
    method : {"tsdf", "poisson"} or None
        Fusion method; None textures the single result's own mesh (:func:`surface_mesh`).
    texture : bool
        Unwrap the mesh (xatlas) and bake a texture from every camera of every capture.
    texture_size : int
        Texture edge (texels).
    params
        Passed to :func:`fuse` (``resolution``, ``depth``, ``screening``, ``trim`` ...).

    Returns
    -------
    mesh : Mesh
        World metres; with ``texture`` the attributes ``s``, ``t`` (texture coordinates).
    texture : (T, T, 3) float32 or None
        Linear colour.
    metrics : dict
        ``method``, ``views``, ``vertices``, ``faces``, ``components_removed``, ``holes``,
        ``watertight``, ``surface`` (accuracy / completeness against the ground truth),
        ``texture`` (``coverage``; ``psnr_db`` per camera (``view_KK/<camera>`` for several
        captures): the textured mesh re-rendered
        from the camera against its image over the true object mask, on sRGB-encoded values;
        ``psnr_linear_peak_db``: on linear values, peak the brightest object pixel; their
        means) and ``timings``.
    """
    from ..metrics import accuracy_completeness
    from ..progress import report, subrange
    from .texture import bake_texture, render_textured, uv_atlas
    results = list(results) if isinstance(results, (list, tuple)) else [results]
    captures = list(captures) if isinstance(captures, (list, tuple)) else [captures]
    if not results or len(results) != len(captures):
        raise InputError("fuse_scans: give one capture per result (at least one)")
    if method is None and not texture:
        raise InputError("fuse_scans: nothing to do (give a fusion method or texture=True)")
    if method is None and len(results) > 1:
        raise InputError("fuse_scans: several scans need a fusion method (tsdf or poisson)")
    timings = {}
    t0 = time.perf_counter()
    if method == "tsdf" and "bounds" not in params and cap0_bounds(captures) is not None \
            and all(isinstance(r, DepthMap) for r in results):
        # the capture's object box (plus a margin) keeps stray depth out of the volume
        params["bounds"] = cap0_bounds(captures)
    if method is not None:
        mesh = fuse(results, method=method, clean=False, estimate_missing_normals=True,
                    progress=subrange(progress, 0.0, 0.5), cancelled=cancelled, **params)
        if len(mesh.faces) == 0:
            raise InputError(f"fuse: {method} gave an empty mesh; check the scans overlap the "
                             "object (or lower trim)")
    else:
        mesh = surface_mesh(results[0])
    mesh, cleaned = clean_mesh(mesh)
    timings["fuse_s" if method else "mesh_s"] = round(time.perf_counter() - t0, 3)
    metrics = {"method": method, "views": len(results), "vertices": int(len(mesh.vertices)),
               "faces": int(len(mesh.faces)), "components_removed": cleaned.components_removed,
               "holes": len(cleaned.holes), "watertight": bool(cleaned.watertight),
               "hole_perimeters_m": [round(float(x), 6) for x in cleaned.hole_perimeters]}
    tex = None
    if texture:
        t1 = time.perf_counter()
        cams, imgs, gt_masks, labels = [], [], [], []
        for v, cap in enumerate(captures):
            c, i = colour_views(cap)
            cams += c
            imgs += i
            gt_masks += [cap.gt(cam.name, "mask") if cap.has_ground_truth(cam.name, "mask")
                         else None for cam in c]
            # the views of a turned rig repeat the camera names
            labels += [cam.name if len(captures) == 1 else f"view_{v:02d}/{cam.name}"
                       for cam in c]
        report(progress, 0.55, "uv atlas")
        mesh = uv_atlas(mesh, resolution=texture_size)
        tex, _, coverage = bake_texture(mesh, cams, imgs, size=texture_size,
                                        progress=subrange(progress, 0.6, 0.95),
                                        cancelled=cancelled)
        timings["texture_s"] = round(time.perf_counter() - t1, 3)
        psnr, psnr_peak = {}, {}
        for cam, img, gm, label in zip(cams, imgs, gt_masks, labels):
            if gm is None:
                continue  # PSNR over the object needs its true mask
            out, covered = render_textured(mesh, tex, cam)
            sel = covered & gm
            if sel.sum() > 0:
                a, b = _psnr(out[sel], img[sel])
                psnr[label], psnr_peak[label] = round(a, 3), round(b, 3)

        def mean(d):
            return round(float(np.mean(list(d.values()))), 3) if d else None

        metrics["texture"] = {"size": int(texture_size), "coverage": round(coverage, 4),
                              "cameras": len(cams), "psnr_db": psnr, "psnr_db_mean": mean(psnr),
                              "psnr_linear_peak_db": psnr_peak,
                              "psnr_linear_peak_db_mean": mean(psnr_peak)}
    cap0 = captures[0]
    surface = cap0.surface_points()
    if surface is not None and cap0.diagonal and len(mesh.vertices):
        # of the mesh as written (the atlas splits vertices along its seams)
        metrics["surface"] = accuracy_completeness(mesh.vertices, surface, cap0.diagonal,
                                                   surface_normals=cap0.surface_normals())
    metrics["timings"] = timings
    report(progress, 1.0, "fused model done")
    return mesh, tex, metrics


def _cloud_from_ply(path):
    d = read_ply(path)
    extra = {k: v for k, v in d.items() if k not in ("points", "normals", "colors", "faces")
             and np.ndim(v) == 1 and len(v) == len(d["points"])}
    return d, PointCloud(d["points"], d.get("colors"), d.get("normals"), extra)


def align_files(source, target, out, method="point_to_plane", trim=0.9, max_distance=None,
                coarse=False, voxel_frac=0.02):
    """``scanlab align SOURCE.ply TARGET.ply --out ALIGNED.ply``.

    Aligns SOURCE onto TARGET by :func:`.register.align_pair` (ICP on voxel-downsampled
    clouds, ``voxel_frac`` of the diagonal, then on all points; ``coarse`` adds feature-based
    starts for clouds with no initial alignment), writes SOURCE with the transform applied to
    ``out`` (same points in the same order, normals rotated, colours, faces and other
    properties kept) and returns ``(T, rmse)``: the (4, 4) transform and the inlier RMSE
    (metres).
    """
    from .register import align_pair
    src_d, src = _cloud_from_ply(source)
    _, tgt = _cloud_from_ply(target)
    for path, cloud in ((source, src), (target, tgt)):
        _check_has_shape(cloud.points, path)
    res = align_pair(src.points, tgt.points, src.normals, tgt.normals, coarse=coarse,
                     voxel_frac=voxel_frac, method=method, trim=trim, max_distance=max_distance)
    T = res.transform
    pts = transform_points(T, src.points)
    nrm = None if src.normals is None else src.normals @ T[:3, :3].T
    write_ply(out, pts, colors=src.colors, normals=nrm, faces=src_d.get("faces"),
              attributes=src.attributes)
    return T, res.rmse


def _check_has_shape(points, path):
    """Refuse a cloud whose points coincide or lie on one line: any rotation about it fits as
    well, so the transform would be arbitrary."""
    p = np.asarray(points, np.float64)
    scale = float(np.abs(p).max()) if len(p) else 0.0
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False) if len(p) >= 2 else np.zeros(3)
    # float32 PLY coordinates carry a relative rounding of 6e-8
    tol = 1e-6 * max(scale, 1e-300) * np.sqrt(max(len(p), 1))
    if len(p) < 3 or sv[0] <= tol:
        raise InputError(f"{path}: its {len(p)} points all coincide; there is no shape to "
                         "align (the transform would be arbitrary)")
    if sv[1] <= 1e-5 * sv[0]:
        raise InputError(f"{path}: its {len(p)} points lie on one line; the rotation about it "
                         "cannot be found (the transform would be arbitrary)")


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
