"""``scan --fuse tsdf|poisson`` and ``--texture``: one model of the object from several views.

A one-sided rig (stereo, structured light, laser sheet, shadow, time of flight, light dome ...)
is turned about the vertical axis through the object (``views`` positions, evenly spaced over
360 degrees: :func:`addon.views.turn_rig`); each position is captured and reconstructed like
a plain scan, and the results are fused into one mesh (:func:`core.surface.fuse_scans`).
Rigs that already see the object from all around (turntable, ring, orbit) fuse their one
result. ``--texture`` unwraps the mesh with xatlas and bakes a texture from every camera of
every view.

Output folder of ``scan --fuse ... --out DIR`` (view 0 is the plain scan, unchanged)::

    DIR/capture/, result.ply, ...   view 0, as ``scan`` without --fuse
    DIR/view_01/capture/, result.ply, metrics.json ...   the other views
    DIR/mesh.ply                    the fused mesh (texture coordinates s, t with --texture;
                                    attribute weight (tsdf) or density (poisson))
    DIR/mesh_texture.png, mesh.obj, mesh.mtl   with --texture
    DIR/metrics.json                gains "fused": accuracy of the mesh against the ground
                                    truth, holes, texture coverage and PSNR, timings (and
                                    "pose_noise" with --fuse-set pose_noise_deg/_frac: the
                                    motions applied, the registered poses' errors, loop closure)
"""

import os
import time

from ..core import registry
from ..core.errors import InputError, RegistryError
from ..core.surface import FUSE_METHODS

#: Rigs whose single capture already sees the object from all around: one view by default.
ALL_AROUND_RIGS = ("turntable", "ring", "orbit")

#: ``--fuse-set`` settings that make the fusion blind to the views' poses: each view after
#: the first is moved (the object turned between views) by ``pose_noise_deg`` about a random
#: axis through the object's centre and ``pose_noise_frac`` of its diagonal in a random
#: direction, amounts the fusion is not told; the views are registered back by the merge
#: pipeline (:func:`core.surface.merge.register_scans`) before they are fused.
POSE_NOISE_PARAMS = (
    registry.Param("pose_noise_deg", float, 0.0, "rotation of every view after the first "
                   "about a random axis through the object (deg), not told to the fusion",
                   0.0, 180.0),
    registry.Param("pose_noise_frac", float, 0.0, "shift of every view after the first "
                   "(share of the object's diagonal), not told to the fusion", 0.0, 1.0),
    registry.Param("pose_noise_seed", int, 0, "seed of the random axes and directions",
                   0, None),
)

#: Default number of rig positions for a one-sided rig.
DEFAULT_VIEWS = 3


def resolve_options(rig, fuse=None, texture=False, views=None, texture_size=1024,
                    fuse_params=None):
    """Checked fusion options of a scan (before anything is rendered).

    Parameters
    ----------
    rig : str
    fuse : {"tsdf", "poisson"} or None
    texture : bool
    views : int, optional
        Rig positions; default 3 with ``fuse`` on a one-sided rig, else 1.
    texture_size : int
        Texture edge (texels), 64 - 8192.
    fuse_params : dict, optional
        Parameters of the fusion step (``registry.step(fuse).params``: ``resolution`` /
        ``voxel_size`` / ``truncation`` (tsdf), ``depth`` / ``screening`` / ``trim``
        (poisson)); values or command-line strings.

    Returns
    -------
    dict or None
        ``fuse``, ``texture``, ``views``, ``texture_size``, ``params``; None when neither
        fusion nor texture is asked for.
    """
    if fuse is not None and fuse not in FUSE_METHODS:
        raise InputError(f"--fuse {fuse!r} is not one of {', '.join(FUSE_METHODS)}")
    if fuse is None and not texture:
        if views not in (None, 1):
            raise InputError("--views needs --fuse tsdf|poisson (the views are fused)")
        if fuse_params:
            raise InputError("--fuse-set needs --fuse tsdf|poisson")
        return None
    if views is None:
        views = DEFAULT_VIEWS if fuse is not None and rig not in ALL_AROUND_RIGS else 1
    if isinstance(views, bool) or not float(views).is_integer() or not 1 <= int(views) <= 36:
        raise InputError(f"--views {views!r} must be a whole number from 1 to 36")
    if int(views) > 1 and fuse is None:
        raise InputError("--views above 1 needs --fuse tsdf|poisson to merge the views")
    if isinstance(texture_size, bool) or not float(texture_size).is_integer() or \
            not 64 <= int(texture_size) <= 8192:
        raise InputError(f"--texture-size {texture_size!r} must be a whole number from 64 "
                         "to 8192")
    step = registry.step(fuse) if fuse is not None else None
    params = dict(step.job_defaults) if step else {}
    known = {p.name: p for p in step.params} if step else {}
    if step:
        known.update({p.name: p for p in POSE_NOISE_PARAMS})
    for k, v in (fuse_params or {}).items():
        if k not in known:
            raise InputError(f"--fuse-set {k}: {fuse or 'texture without --fuse'} takes "
                             f"{', '.join(known) or 'no parameters'}")
        try:
            params[k] = known[k].coerce(v, f"--fuse-set {fuse}")
        except RegistryError as err:
            raise InputError(str(err)) from None
    if "voxel_size" in params:
        params.pop("resolution", None)
    noise = {p.name: params.pop(p.name) for p in POSE_NOISE_PARAMS if p.name in params}
    if noise:
        noise = {p.name: noise.get(p.name, p.default) for p in POSE_NOISE_PARAMS}
        if int(views) < 2:
            raise InputError("--fuse-set pose_noise_* needs --views 2 or more (view 0 stays "
                             "put, the others are moved)")
    return {"fuse": fuse, "texture": bool(texture), "views": int(views),
            "texture_size": int(texture_size), "params": params, "pose_noise": noise or None}


def register_noisy_views(results, captures, noise, progress=None, cancelled=None):
    """Views 1.. moved by unknown rigid motions, then registered back without being told.

    Moving a view's result by ``M`` is what scanning the object turned by ``M`` from the same
    rig gives (up to which side of it is seen). Every view is lifted to oriented points,
    views 1.. are moved by random motions of ``noise["pose_noise_deg"]`` (about a random
    axis through the object's centre) and ``noise["pose_noise_frac"]`` of the diagonal, and
    all are registered by :func:`core.surface.merge.register_scans` from the rig's nominal
    poses, in view 0's frame.

    Parameters
    ----------
    results : list of results
        One per view, world coordinates.
    captures : list of Capture
        Their captures (the object box gives the centre and diagonal).
    noise : dict
        ``pose_noise_deg``, ``pose_noise_frac``, ``pose_noise_seed``.

    Returns
    -------
    results : list of PointCloud
        The registered views (world = view 0's frame), normals outward; a view that could
        not be registered is left out (and named in the report).
    captures : list of Capture
        The captures of those views.
    report : dict
        Applied motions, recovered pose errors (deg, share of the diagonal), pairs, loop
        closure before / after relaxation, unmatched views.
    """
    import numpy as np
    from ..core.results import PointCloud
    from ..core.surface._common import rigid, rodrigues, rotation_angle_deg, transform_points
    from ..core.surface.fuse import _oriented
    from ..core.surface.merge import register_scans, registration_json
    lo, hi = (np.asarray(b, np.float64) for b in captures[0].bounds)
    centre, diag = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
    rng = np.random.default_rng(int(noise["pose_noise_seed"]))
    pts, nrm, cols, moves = [], [], [], []
    for k, res in enumerate(results):
        part = _oriented(res, estimate=True)
        if part is None:
            raise InputError(f"pose noise: view {k} has no valid points to register")
        axis = rng.normal(size=3)
        shift = rng.normal(size=3)
        R = rodrigues(np.radians(noise["pose_noise_deg"]) * axis / np.linalg.norm(axis))
        M = np.eye(4) if k == 0 else \
            rigid(R, centre - R @ centre + noise["pose_noise_frac"] * diag *
                  shift / np.linalg.norm(shift))
        pts.append(transform_points(M, part[0]))
        nrm.append(part[1] @ M[:3, :3].T)
        cols.append(part[2])
        moves.append(M)
    names = ["view 0"] + [f"view_{k:02d}" for k in range(1, len(results))]
    reg = register_scans(pts, nrm, names=names, progress=progress, cancelled=cancelled)
    out, views = [], []
    for k, P in enumerate(reg.poses):
        entry = {"view": names[k]}
        if k:
            entry.update(applied_deg=round(rotation_angle_deg(moves[k][:3, :3]), 4),
                         applied_frac=round(float(np.linalg.norm(
                             transform_points(moves[k], centre[None])[0] - centre)) / diag, 5))
        if P is None:
            entry["registered"] = False
        else:
            # the registered pose undoes the motion: P M is identity when exact
            E = P @ moves[k]
            entry.update(registered=True,
                         error_deg=round(rotation_angle_deg(E[:3, :3]), 5),
                         error_frac=round(float(np.linalg.norm(
                             transform_points(E, centre[None])[0] - centre)) / diag, 7))
            c = None if cols[k] is None else np.asarray(cols[k])
            out.append(PointCloud(transform_points(P, pts[k]), c, nrm[k] @ P[:3, :3].T))
        views.append(entry)
    body = registration_json(reg, names)
    report = {"pose_noise_deg": noise["pose_noise_deg"],
              "pose_noise_frac": noise["pose_noise_frac"], "views": views,
              "unmatched": body["unmatched"], "loop_closure_before": body["loop_closure_before"],
              "loop_closure_after": body["loop_closure_after"], "pairs": body["pairs"]}
    return out, [captures[k] for k, P in enumerate(reg.poses) if P is not None], report


def check_memory(capture, options):
    """MemoryLimitError before the other views are captured when the fusion volume of
    ``options`` over the object box of ``capture`` (view 0) would not fit."""
    from ..core.memory import check_allocation
    from ..core.surface.fuse import cap0_bounds
    from ..core.surface.poisson import CELL_BYTES
    from ..core.surface.tsdf import COLOR_BYTES, VOXEL_BYTES, fusion_grid_shape
    params = options["params"]
    if options["fuse"] == "tsdf":
        box = cap0_bounds([capture])
        if box is not None:
            shape = fusion_grid_shape(box[0], box[1], params.get("voxel_size"),
                                      params.get("resolution", 256), params.get("truncation"))
            check_allocation("TSDF volume", shape, VOXEL_BYTES + COLOR_BYTES,
                             "lower --fuse-set resolution or raise voxel_size")
    elif options["fuse"] == "poisson":
        n = 2 ** int(params.get("depth", 8))
        check_allocation("Poisson grid", (n + 1, n, n), CELL_BYTES, "lower --fuse-set depth")


def capture_more_views(root, folder, method, values, options, progress=None, cancelled=None):
    """Capture and reconstruct views 1 .. views-1 of the rig at ``root`` (needs ``bpy``).

    Each view goes to ``folder/view_KK/`` like a plain scan (capture, result files,
    metrics.json). The rig is put back at its first position afterwards.

    Returns
    -------
    list of (Capture, dict)
        Per view its capture and the summary of :func:`.runner.run_and_save`.
    """
    from ..addon.capture import capture_rig
    from ..addon.views import turn_rig
    from .runner import run_and_save
    from ..core.capture import Capture
    from ..core.progress import subrange
    n = options["views"]
    out = []
    if n > 1:
        check_memory(Capture.load(os.path.join(folder, "capture")), options)
    base = root.matrix_world.copy()
    try:
        for k in range(1, n):
            sub = subrange(progress, (k - 1) / max(1, n - 1), k / max(1, n - 1))
            turn_rig(root, 360.0 * k / n, base)
            view = os.path.join(folder, f"view_{k:02d}")
            os.makedirs(view)
            t0 = time.perf_counter()
            cap_dir = capture_rig(root, os.path.join(view, "capture"),
                                  progress=subrange(sub, 0.0, 0.7), cancelled=cancelled)
            cap = Capture.load(cap_dir)
            summary = run_and_save(cap, method, values, view, subrange(sub, 0.7, 1.0),
                                   cancelled, {"capture_s": round(time.perf_counter() - t0, 3)})
            out.append((cap, summary))
    finally:
        turn_rig(root, 0.0, base)
    return out
