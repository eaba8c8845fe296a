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
                                    truth, holes, texture coverage and PSNR, timings
"""

import os
import time

from ..core import registry
from ..core.errors import InputError, RegistryError
from ..core.surface import FUSE_METHODS

#: Rigs whose single capture already sees the object from all around: one view by default.
ALL_AROUND_RIGS = ("turntable", "ring", "orbit")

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
    return {"fuse": fuse, "texture": bool(texture), "views": int(views),
            "texture_size": int(texture_size), "params": params}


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
