"""Many scans of unknown pose into one mesh: the range-processing pipeline of the Digital
Michelangelo project (Levoy et al. 2000) end to end.

1. initial alignment: the poses the caller gives (default identity: every scan in its own
   frame), and, per pair, a coarse global registration from features (:mod:`.register`,
   FPFH + RANSAC) so no manual alignment is needed;
2. / 3. robust ICP of every pair (:func:`.register.align_pair`: point-to-point on the
   voxel-downsampled clouds, then point-to-plane, trimmed, Tukey-weighted, boundary pairs
   rejected); the best start is the one with the largest :func:`.register.tight_overlap`
   (share of the smaller scan on the other's surface within three times their noise), pairs
   below ``min_overlap`` dropped;
4. global relaxation: the poses of a maximum-overlap spanning tree relaxed over every
   pair's virtual correspondences at once (:func:`.icp.relax_poses`), which spreads the
   loop-closure error over all pairs; a pair that disagrees with the tree by more than a
   voxel, or with the relaxed poses by more than four times the median pair, is a wrong
   pairwise alignment: it is rejected (the worst first) and the rest relaxed again;
5. volumetric merge of the posed scans (:func:`.fuse.fuse`: TSDF or screened Poisson).

Everything is in the first scan's frame. A scan that overlaps no scan connected to the first
is reported in ``unmatched`` and left out, never silently.

The parameters are declared with :class:`core.registry.Param` (typed, ranged, checked) in
:data:`MERGE_PARAMS`; merge runs on scans, not on a capture, so it is not a method but the
registry's step ``merge`` (:mod:`.methods`), listed with them by ``scanlab methods``.
"""

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..progress import check_cancelled, report, subrange
from ..registry import Param
from ._common import (as_normals, as_points, diagonal, rotation_angle_deg, transform_points)

#: ``scanlab merge --set NAME=VALUE`` parameters, checked like a method's.
MERGE_PARAMS = (
    Param("voxel_frac", float, 0.02, "coarse-registration voxel as a share of the largest "
          "scan's bounding-box diagonal", 0.002, 0.1),
    Param("min_overlap", float, 0.2, "pairs whose aligned overlap (share of the smaller scan "
          "on the other's surface within three times their noise) is lower are not used",
          0.01, 1.0),
    Param("coarse", bool, True, "feature-based starts (FPFH + RANSAC) beside the given "
          "alignment; off: ICP from the given alignment only"),
    Param("ransac_iterations", int, 50000, "RANSAC hypotheses per pair", 100, 10_000_000),
    Param("icp_method", str, "point_to_plane", "pairwise ICP variant",
          choices=("point_to_plane", "point_to_point")),
    Param("icp_trim", float, 0.9, "share of the closest ICP pairs kept", 0.05, 1.0),
    Param("relax_iterations", int, 20, "Gauss-Newton iterations of the global relaxation",
          0, 1000),
    Param("samples", int, 3000, "virtual correspondences per pair in the relaxation",
          10, 1_000_000),
    Param("resolution", int, 192, "tsdf: voxels along the longest side of the volume",
          16, 1024),
    Param("voxel_size", float, 0.0, "tsdf: voxel edge in metres (0: from resolution)",
          0.0, None),
    Param("truncation", float, 0.0, "tsdf: truncation distance in metres (0: automatic)",
          0.0, None),
    Param("depth", int, 8, "poisson: octree depth (grid 2^depth)", 4, 10),
    Param("screening", float, 1.0, "poisson: weight of the points against smoothness",
          0.0, None),
    Param("trim", float, 0.0, "poisson: drop faces whose point density is below this "
          "quantile", 0.0, 0.5),
)

MERGE_METHODS = ("tsdf", "poisson")


def resolve_params(overrides=None):
    """Defaults of :data:`MERGE_PARAMS` updated by ``overrides`` (name -> value or string)."""
    by_name = {p.name: p for p in MERGE_PARAMS}
    values = {p.name: p.default for p in MERGE_PARAMS}
    for k, v in (overrides or {}).items():
        if k not in by_name:
            raise InputError(f"merge: no parameter {k!r}; the parameters are "
                             f"{', '.join(by_name)}")
        values[k] = by_name[k].coerce(v, "merge")
    return values


@dataclass
class Registration:
    """The result of :func:`register_scans`.

    Attributes
    ----------
    poses : list of (4, 4) float64 or None
        Per scan, its frame into the first scan's frame (None for an unmatched scan).
    pairs : list of dict
        Per pair tried: ``i``, ``j``, ``overlap``, ``used``, and for used pairs ``transform``
        (scan i onto scan j), ``rmse`` (m), ``fitness``, ``start`` (initial / features),
        ``residual_before``, ``residual_after`` (RMS disagreement with the poses, m).
    unmatched : list of int
        Scans left out: no overlap with a scan connected to scan 0.
    loop_before, loop_after : dict
        Loop-closure error with the spanning-tree poses and after the relaxation:
        ``rms_m`` (over every pair's virtual correspondences), ``max_pair_m``,
        ``max_rotation_deg`` (worst pair's rotation disagreement).
    voxel : float
        Coarse-registration voxel (m).
    diagonal : float
        Largest scan's bounding-box diagonal (m).
    """

    poses: list
    pairs: list
    unmatched: list
    loop_before: dict
    loop_after: dict
    voxel: float
    diagonal: float
    tree_edges: list = field(default_factory=list)


def _links_error(poses, links, pairs_used):
    """Per-pair RMS disagreement (m) and rotation disagreement (deg) of poses and pairs."""
    out = []
    for (i, j, p, q), pr in zip(links, pairs_used):
        a = transform_points(poses[i], p)
        b = transform_points(poses[j], q)
        rms = float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))
        E = np.linalg.inv(poses[j] @ pr["transform"]) @ poses[i]
        out.append((rms, rotation_angle_deg(E[:3, :3]), len(p)))
    return out


def _loop_summary(errs):
    if not errs:
        return {"rms_m": 0.0, "max_pair_m": 0.0, "max_rotation_deg": 0.0}
    tot = sum(r * r * m for r, _, m in errs)
    cnt = sum(m for _, _, m in errs)
    return {"rms_m": float(np.sqrt(tot / max(cnt, 1))),
            "max_pair_m": float(max(r for r, _, _ in errs)),
            "max_rotation_deg": float(max(a for _, a, _ in errs))}


def register_scans(points, normals, init_poses=None, params=None, names=None, progress=None,
                   cancelled=None):
    """Poses of several overlapping scans in the first scan's frame.

    Parameters
    ----------
    points : list of (N_i, 3) arrays
        The scans, each in its own frame (metres).
    normals : list of (N_i, 3) arrays
        Their unit normals (pointing out of the object).
    init_poses : list of (4, 4) arrays, optional
        Rough poses (scan frame -> common frame), e.g. Blender object transforms; default
        identity. The result is relative to the first: ``P_0`` = identity.
    params : dict, optional
        :data:`MERGE_PARAMS` values (see :func:`resolve_params`).
    names : list of str, optional
        Scan names for the progress messages.

    Returns
    -------
    Registration
    """
    from .icp import relax_poses
    from .register import align_pair, prepare
    prm = resolve_params(params)
    n = len(points)
    if n < 2:
        raise InputError("merge needs at least two scans")
    if len(normals) != n:
        raise InputError("merge: give one normals array per scan")
    names = names or [f"scan {k}" for k in range(n)]
    pts = [as_points(p, names[k], min_count=20) for k, p in enumerate(points)]
    nrm = [as_normals(v, len(pts[k]), f"{names[k]} normals") for k, v in enumerate(normals)]
    init = [np.eye(4) if init_poses is None else np.asarray(init_poses[k], dtype=np.float64)
            for k in range(n)]
    base = np.linalg.inv(init[0])
    init = [base @ P for P in init]  # relative to the first scan
    diag = max(diagonal(p) for p in pts)
    voxel = prm["voxel_frac"] * diag
    prep = []
    for k in range(n):
        check_cancelled(cancelled)
        report(progress, 0.1 * k / n, f"features of {names[k]}")
        prep.append(prepare(pts[k], nrm[k], voxel, names[k], features=prm["coarse"]))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    tried = []
    for c, (i, j) in enumerate(pairs):
        check_cancelled(cancelled)
        report(progress, 0.1 + 0.6 * c / len(pairs), f"pair {names[i]} - {names[j]}")
        guess = np.linalg.inv(init[j]) @ init[i]
        # the smaller scan goes onto the larger: its share of overlap is the figure that
        # says whether the two see the same surface
        a, b = (i, j) if len(prep[i]["points"]) <= len(prep[j]["points"]) else (j, i)
        g = guess if a == i else np.linalg.inv(guess)
        entry = {"i": i, "j": j, "overlap": 0.0, "start": "initial", "used": False}
        try:
            r = align_pair(pts[a], pts[b], nrm[a], nrm[b], init=g, coarse=prm["coarse"],
                           voxel=voxel, prepared=(prep[a], prep[b]), method=prm["icp_method"],
                           trim=prm["icp_trim"], ransac_iterations=prm["ransac_iterations"],
                           seed=c, cancelled=cancelled)
        except InputError:
            r = None  # no pairs at all: these two do not overlap
        if r is not None:
            entry.update(overlap=round(float(r.overlap), 4), start=r.start)
        if r is not None and r.overlap >= prm["min_overlap"]:
            Tij = r.transform if a == i else np.linalg.inv(r.transform)
            # virtual correspondences always as points of scan i (partners follow from T_ij)
            p_a = pts[a][r.inliers]
            p_i = p_a if a == i else transform_points(r.transform, p_a)
            entry.update(used=True, transform=Tij, rmse=float(r.rmse),
                         fitness=float(r.fitness), _p=p_i)
        tried.append(entry)
    rng = np.random.default_rng(0)
    for e in tried:
        p = e.pop("_p", None)
        if p is not None:
            if len(p) > prm["samples"]:
                p = p[rng.choice(len(p), prm["samples"], replace=False)]
            e["_link"] = (p, transform_points(e["transform"], p))
    # drop wrong pairwise alignments (e.g. a smooth patch laid onto another) one at a time,
    # the worst first: against the spanning tree, then after the relaxation while a pair
    # disagrees by more than four times the median pair and half a voxel; the loop-closure
    # figures are those of the final set of pairs
    while True:
        check_cancelled(cancelled)
        used = [e for e in tried if e["used"]]
        poses, tree_edges = _spanning_tree(n, used)
        link_pairs = [e for e in used if poses[e["i"]] is not None and poses[e["j"]] is not None]
        connected = [k for k in range(n) if poses[k] is not None]
        index = {k: c for c, k in enumerate(connected)}
        sub_links = [(index[e["i"]], index[e["j"]]) + e["_link"] for e in link_pairs]
        sub_poses = [poses[k] for k in connected]
        before = _links_error(sub_poses, sub_links, link_pairs)
        # a pair off the tree that disagrees with the tree's poses by more than a voxel
        # closes no loop: it is a wrong alignment (a linearised relaxation cannot absorb a
        # pair that is degrees off; it would bend every pose instead)
        res = np.array([b[0] for b in before])
        worst = int(np.argmax(res)) if len(res) else 0
        if len(res) and res[worst] > voxel:
            link_pairs[worst]["used"] = False
            link_pairs[worst]["rejected"] = "disagrees with the spanning tree of better pairs"
            continue
        report(progress, 0.75, "global relaxation")
        relaxed = relax_poses(sub_poses, sub_links, prm["relax_iterations"], cancelled)
        after = _links_error(relaxed, sub_links, link_pairs)
        if len(after) < 2:
            break
        res = np.array([a[0] for a in after])
        worst = int(np.argmax(res))
        if res[worst] <= max(4.0 * float(np.median(res)), 0.5 * voxel):
            break
        link_pairs[worst]["used"] = False
        link_pairs[worst]["rejected"] = "disagrees with the other pairs after relaxation"
    for e, b, a in zip(link_pairs, before, after):
        e["residual_before"] = b[0]
        e["residual_after"] = a[0]
    for e in tried:
        e.pop("_link", None)
    for k, P in zip(connected, relaxed):
        poses[k] = P
    unmatched = [k for k in range(n) if poses[k] is None]
    for e in tried:
        if e["used"] and (poses[e["i"]] is None or poses[e["j"]] is None):
            e["used"] = False
            e["rejected"] = "not connected to the first scan"
    report(progress, 0.8, "poses relaxed")
    return Registration(poses, tried, unmatched, _loop_summary(before), _loop_summary(after),
                        float(voxel), float(diag), tree_edges)


def _spanning_tree(n, used):
    """Poses from the maximum-overlap spanning tree of the used pairs grown from scan 0
    (Prim), and the tree's edges; scans it does not reach get None."""
    poses = [None] * n
    poses[0] = np.eye(4)
    tree_edges = []
    while True:
        best = None
        for e in used:
            for u, v in ((e["j"], e["i"]), (e["i"], e["j"])):
                if poses[u] is not None and poses[v] is None:
                    if best is None or e["overlap"] > best[0]["overlap"]:
                        best = (e, u, v)
        if best is None:
            return poses, tree_edges
        e, u, v = best
        # T_ij maps scan i into scan j: P_i = P_j T_ij, P_j = P_i T_ij^-1
        poses[v] = poses[u] @ (e["transform"] if v == e["i"] else np.linalg.inv(e["transform"]))
        tree_edges.append((e["i"], e["j"]))


def fuse_posed(points, normals, poses, method="tsdf", params=None, colors=None, progress=None,
               cancelled=None):
    """The volumetric merge of scans placed by ``poses`` (None entries are skipped).

    Returns
    -------
    Mesh
        In the common frame, small components removed.
    """
    from ..results import PointCloud
    from .fuse import fuse
    if method not in MERGE_METHODS:
        raise InputError(f"merge: method {method!r} is not one of {', '.join(MERGE_METHODS)}")
    prm = resolve_params(params)
    P, N, C = [], [], []
    for k, T in enumerate(poses):
        if T is None:
            continue
        T = np.asarray(T, dtype=np.float64)
        P.append(transform_points(T, np.asarray(points[k], np.float64)))
        N.append(np.asarray(normals[k], np.float64) @ T[:3, :3].T)
        if colors is not None:
            C.append(None if colors[k] is None else np.asarray(colors[k], np.float64))
    if not P:
        raise InputError("merge: no scan to fuse")
    cols = None
    if C and all(c is not None for c in C):
        cols = np.concatenate(C)
    cloud = PointCloud(np.concatenate(P), cols, np.concatenate(N))
    if method == "tsdf":
        kw = {"resolution": prm["resolution"]}
        if prm["voxel_size"] > 0:
            kw = {"voxel_size": prm["voxel_size"]}
        if prm["truncation"] > 0:
            kw["truncation"] = prm["truncation"]
    else:
        kw = {"depth": prm["depth"], "screening": prm["screening"], "trim": prm["trim"]}
    return fuse(cloud, method=method, progress=progress, cancelled=cancelled, **kw)


def merge_scans(points, normals, method="tsdf", init_poses=None, params=None, names=None,
                colors=None, progress=None, cancelled=None):
    """Register and merge scans: :func:`register_scans` then :func:`fuse_posed`.

    Parameters
    ----------
    points, normals : list of (N_i, 3) arrays
        The scans in their own frames (metres) and their outward unit normals.
    method : {"tsdf", "poisson"}
    init_poses, params, names
        As for :func:`register_scans`.
    colors : list of (N_i, 3) arrays or None, optional

    Returns
    -------
    mesh : Mesh
        In the first scan's frame.
    registration : Registration
    """
    if method not in MERGE_METHODS:
        raise InputError(f"merge: method {method!r} is not one of {', '.join(MERGE_METHODS)}")
    reg = register_scans(points, normals, init_poses, params, names,
                         progress=subrange(progress, 0.0, 0.7), cancelled=cancelled)
    if len(reg.unmatched) == len(points) - 1:
        nm = names or [f"scan {k}" for k in range(len(points))]
        raise InputError(f"merge: no scan overlaps {nm[0]}; nothing to merge (are these scans "
                         "of one object? try --set min_overlap=0.1)")
    mesh = fuse_posed(points, normals, reg.poses, method, params, colors,
                      progress=subrange(progress, 0.7, 1.0), cancelled=cancelled)
    report(progress, 1.0, "merged")
    return mesh, reg


def registration_json(reg, names=None):
    """A JSON-ready dict of a :class:`Registration` (the ``merge.json`` body)."""
    names = names or [f"scan {k}" for k in range(len(reg.poses))]

    def pair(e):
        d = {"i": e["i"], "j": e["j"], "scans": [names[e["i"]], names[e["j"]]],
             "overlap": e["overlap"], "used": e["used"], "start": e["start"]}
        if "rejected" in e:
            d["rejected"] = e["rejected"]
        if "transform" in e:
            T = e["transform"]
            d.update(rmse_m=e["rmse"], fitness=round(e["fitness"], 4),
                     rotation_deg=round(rotation_angle_deg(T[:3, :3]), 4),
                     translation_m=float(np.linalg.norm(T[:3, 3])),
                     residual_before_m=e.get("residual_before"),
                     residual_after_m=e.get("residual_after"),
                     transform=np.asarray(T).tolist())
        return d

    return {"frame": names[0], "diagonal_m": reg.diagonal, "voxel_m": reg.voxel,
            "scans": names,
            "poses": {names[k]: (None if P is None else np.asarray(P).tolist())
                      for k, P in enumerate(reg.poses)},
            "unmatched": [names[k] for k in reg.unmatched],
            "spanning_tree": [[names[i], names[j]] for i, j in reg.tree_edges],
            "loop_closure_before": reg.loop_before, "loop_closure_after": reg.loop_after,
            "pairs": [pair(e) for e in reg.pairs]}


def read_scan(path):
    """One scan for :func:`merge_files`: a PLY file, or a ScanLab result folder (its
    ``result.ply``).

    Returns
    -------
    points, normals : (N, 3) float64
        Normals from the file, else vertex normals of its faces, else PCA normals turned away
        from the centroid (``estimated`` True).
    colors : (N, 3) float64 in [0, 1] or None
    estimated : bool
    """
    import os
    from ..io.ply import read_ply
    from ._common import estimate_normals, vertex_normals
    p = os.fspath(path)
    if os.path.isdir(p):
        ply = os.path.join(p, "result.ply")
        if not os.path.isfile(ply):
            raise InputError(f"merge: {p} is a folder without result.ply (not a ScanLab "
                             "result folder)")
        p = ply
    elif not os.path.isfile(p):
        raise InputError(f"merge: scan {p} does not exist")
    d = read_ply(p)
    pts = as_points(d["points"], p, min_count=20)
    nrm, estimated = d.get("normals"), False
    if nrm is None and d.get("faces") is not None and len(d["faces"]):
        nrm = vertex_normals(pts, d["faces"])
    if nrm is None:
        nrm, estimated = estimate_normals(pts, orient="outward"), True
    nrm = np.asarray(nrm, np.float64)
    length = np.linalg.norm(nrm, axis=1)
    ok = np.isfinite(length) & (length > 1e-12)
    if ok.sum() < 20:
        raise InputError(f"merge: {p} has fewer than 20 points with a usable normal")
    cols = d.get("colors")
    cols = None if cols is None else np.asarray(cols, np.float64)[ok]
    return pts[ok], nrm[ok] / length[ok, None], cols, estimated


def merge_files(paths, out, method="tsdf", params=None, report_path=None, progress=None,
                cancelled=None):
    """``scanlab merge SCAN SCAN ... --out MESH.ply``: register and merge the scans, write the
    mesh (first scan's frame) to ``out`` and the registration to ``report_path``.

    Parameters
    ----------
    paths : list of str
        PLY files or ScanLab result folders.
    out : str
        Mesh file (PLY).
    method : {"tsdf", "poisson"}
    params : dict, optional
        ``--set`` values (:data:`MERGE_PARAMS`).
    report_path : str, optional
        Where to write the JSON report (:func:`registration_json` plus inputs and timing).

    Returns
    -------
    mesh : Mesh
    report : dict
    """
    import json
    import os
    import time
    from ..io.atomic import atomic_write_files
    from ..io.ply import ply_bytes
    if len(paths) < 2:
        raise InputError("merge needs at least two scans")
    if method not in MERGE_METHODS:
        raise InputError(f"merge: method {method!r} is not one of {', '.join(MERGE_METHODS)}")
    resolve_params(params)  # a bad --set fails before any work
    t0 = time.time()
    names = []
    for p in paths:
        base = os.path.basename(os.path.normpath(os.fspath(p)))
        name, k = base, 2
        while name in names:
            name, k = f"{base} ({k})", k + 1
        names.append(name)
    pts, nrm, cols, notes = [], [], [], []
    for k, p in enumerate(paths):
        report(progress, 0.02 * k / len(paths), f"reading {names[k]}")
        a, b, c, est = read_scan(p)
        pts.append(a)
        nrm.append(b)
        cols.append(c)
        if est:
            notes.append(f"{names[k]}: no normals in the file; PCA normals turned away from "
                         "its centroid")
    colors = cols if all(c is not None for c in cols) else None
    mesh, reg = merge_scans(pts, nrm, method, params=params, names=names, colors=colors,
                            progress=subrange(progress, 0.02, 1.0), cancelled=cancelled)
    body = registration_json(reg, names)
    body.update(inputs=[os.path.abspath(os.fspath(p)) for p in paths], method=method,
                params=resolve_params(params), notes=notes, mesh=os.path.abspath(out),
                vertices=int(len(mesh.vertices)), faces=int(len(mesh.faces)),
                seconds=round(time.time() - t0, 2))
    files = [(out, ply_bytes(mesh.vertices, mesh.colors, mesh.normals, mesh.faces,
                             mesh.attributes))]
    if report_path is not None:
        files.append((report_path, json.dumps(body, indent=2).encode()))
    atomic_write_files(files)  # the mesh and its report together, or neither
    return mesh, body
