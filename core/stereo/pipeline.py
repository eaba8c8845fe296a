"""Capture adapter shared by the two-view stereo methods.

``run_capture(capture, params, pair, progress, cancelled)`` reads the "left" and "right"
cameras and images of a capture of rig ``stereo``, rectifies them when they are not already a
rectified parallel pair (toe-in or general pose), takes the disparity range from the object
bounds unless given, runs the method's ``pair`` on the rectified images, converts disparity to
depth (Z = f b / (d + doffs)) and returns a :class:`core.results.DepthMap` **in the original
left camera** (where the capture's ground truth lives). When rectification was applied, each
original left pixel takes the disparity where its ray lands in the rectified left image.

``extras`` of the result: ``rectified`` (bool), ``camera_rectified`` (Camera),
``disparity_rectified`` (H, W), ``baseline`` (m), ``focal_px``, ``doffs``,
``min_disparity``, ``max_disparity``, ``depth_resolution`` (H, W: dZ in metres for one pixel
of disparity error, Z^2 / (b f)), plus whatever the method adds (``cost``, ``dsi``, ``energy``).
"""

import math

import numpy as np

from ..errors import CaptureError, InputError
from ..progress import check_cancelled, report, subrange
from ..results import DepthMap
from .rectify import depth_resolution, rectify_pair, to_original_left

#: Extra pixels of disparity on each side of the range computed from the object bounds.
RANGE_MARGIN = 2


def stereo_cameras(capture):
    """(left_camera, right_camera) of a stereo capture, or a CaptureError naming them."""
    try:
        return capture.camera("left"), capture.camera("right")
    except CaptureError as err:
        raise CaptureError(f"a stereo capture needs cameras 'left' and 'right': {err}") from None


def stereo_images(capture, color=True):
    """(left_camera, right_camera, left_image, right_image) of a stereo capture."""
    camL, camR = stereo_cameras(capture)
    fl, fr = capture.frames_of("left"), capture.frames_of("right")
    if not fl or not fr:
        raise CaptureError("a stereo capture needs one frame of camera 'left' and one of "
                           f"'right' (it has {len(fl)} and {len(fr)})")
    L = capture.image(fl[0], gray=not color)
    R = capture.image(fr[0], gray=not color)
    return camL, camR, L, R


def disparity_range(pair, bounds, margin=RANGE_MARGIN):
    """Inclusive integer disparity range of the object in a rectified pair.

    Parameters
    ----------
    pair : RectifiedPair
    bounds : ((3,), (3,)) or None
        The object's world bounds; None gives 0 .. width / 4.

    Returns
    -------
    (min_disparity, max_disparity) : (int, int)
    """
    cam = pair.camera_left
    W = cam.width
    if bounds is None:
        return 0, max(16, W // 4)
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    zc = cam.world_to_camera(corners)[:, 2]
    fb = pair.focal * pair.baseline
    zmax = float(zc.max())
    if zmax <= 0:
        raise InputError("the object is behind the stereo cameras (its bounds have no point in "
                         "front of the left camera)")
    zmin = float(zc.min())
    dlo = fb / zmax - pair.doffs
    dhi = fb / zmin - pair.doffs if zmin > 1e-9 else W - 1
    dmin = int(math.floor(dlo)) - margin
    dmax = int(math.ceil(dhi)) + margin
    dmax = min(dmax, W - 1)
    dmin = max(dmin, -(W - 1), dmax - (W - 1))
    if dmin > dmax:
        dmin = dmax
    return dmin, dmax


def _capture_range(capture, rp):
    """The automatic disparity range: the one the capture states (a Middlebury folder's
    ``vmin``/``vmax``/``ndisp``, recorded by the importer as ``rig_params["disparity_range"]``)
    when the pair was not resampled, else the object bounds' (:func:`disparity_range`)."""
    stated = capture.rig_params.get("disparity_range")
    if stated is not None and not rp.applied:
        lo, hi = (int(v) for v in stated)
        W = rp.camera_left.width
        return max(lo, -(W - 1)), min(hi, W - 1)
    return disparity_range(rp, capture.bounds)


def run_capture(capture, params, pair, progress=None, cancelled=None, name="stereo"):
    """Run a two-view method on a stereo capture.

    Parameters
    ----------
    capture : core.capture.Capture
        Rig ``stereo``; cameras ``left`` and ``right`` with one frame each.
    params : dict
        Resolved parameters of the method (``min_disparity`` = -1 / ``max_disparity`` = 0
        mean "from the object bounds"; ``color``).
    pair : callable
        ``pair(left, right, min_disparity, max_disparity, params, progress, cancelled)``
        returning a disparity, or ``(disparity, extras)``.

    Returns
    -------
    DepthMap
        Depth in the original left camera (metres, NaN where none), its disparity, the left
        image as colours, the ground-truth object mask of ``left`` when the capture has one.
    """
    color = params.get("color", True)
    camL, camR, L, R = stereo_images(capture, color=True)
    check_cancelled(cancelled)
    report(progress, 0.0, "rectifying")
    rp = rectify_pair(camL, camR, L, R)
    auto_lo, auto_hi = _capture_range(capture, rp)
    dmin = params.get("min_disparity", -1)
    dmax = params.get("max_disparity", 0)
    dmin = auto_lo if dmin is None or dmin < 0 else int(dmin)
    dmax = auto_hi if dmax is None or dmax <= 0 else int(dmax)
    if dmin > dmax:
        raise InputError(f"min_disparity {dmin} is above max_disparity {dmax}")
    p = dict(params)
    # the pair is rectified from its calibration: the feature check is for raw image pairs
    p["check_rectified"] = False
    Lm, Rm = rp.left, rp.right
    if not color and Lm.ndim == 3:
        from .cost import _gray
        Lm, Rm = _gray(Lm), _gray(Rm)
    out = pair(Lm, Rm, dmin, dmax, p, subrange(progress, 0.05, 0.95), cancelled)
    extras = {}
    if isinstance(out, tuple):
        out, extras = out
        extras = dict(extras)
    disp_rect = np.asarray(out, np.float32)
    depth, disp = to_original_left(rp, disp_rect)
    mask = capture.gt("left", "mask") if capture.has_ground_truth("left", "mask") else None
    extras.update(rectified=rp.applied, camera_rectified=rp.camera_left,
                  disparity_rectified=disp_rect, baseline=rp.baseline, focal_px=rp.focal,
                  doffs=rp.doffs, min_disparity=dmin, max_disparity=dmax,
                  depth_resolution=depth_resolution(np.nan_to_num(depth, nan=0.0), rp.focal,
                                                    rp.baseline).astype(np.float32),
                  method=name)
    report(progress, 1.0, "done")
    return DepthMap(depth, camL, disparity=disp, colors=L, mask=mask, extras=extras)


#: Peak working memory of each two-view method besides its two float32 input images:
#: (bytes per pixel of the left image, bytes per cost-volume cell H x W x D). Upper bounds
#: set above the peaks measured by ``bench/bench_memory.py`` (VmHWM of a fresh process over
#: its resident size before the run, random colour pairs 320x240 D 32 and 640x480 D 64:
#: estimate / measured 1.35-1.71). The box-window local methods stream the costs (no volume
#: is stored); dp, sgm and the graph cuts hold their volumes (measured 5, 5.3, 19-24 B/cell).
PAIR_MEMORY = {"ssd": (96, 0), "sad": (96, 0), "ncc": (128, 0), "census": (128, 0),
               "dp": (64, 8), "sgm": (64, 7), "gc_expansion": (64, 28), "gc_swap": (64, 28),
               "coarse_to_fine": (128, 12)}

#: Bytes per cell of a local method's stored volume (``aggregation`` gaussian / shifted or
#: ``save_dsi``): the volume, its aggregated copy and a work copy.
STORED_VOLUME_BYTES = 12

#: Per-pixel memory of a capture run besides the method (rectified copies, depth, disparity,
#: colours and masks of the result, the metrics against the ground truth, the point cloud
#: written): ``reconstruct`` of the synthetic capture peaked at 307-339 B/px in all
#: (bench/bench_memory.py), estimate / measured 1.28-1.99 with this figure.
CAPTURE_BYTES_PER_PIXEL = 256


def pair_memory(name, params, height, width, min_disparity, max_disparity):
    """Working memory of two-view method ``name`` on an (height, width) rectified pair.

    Parameters
    ----------
    name : str
        A registered two-view method.
    params : dict
        Its resolved parameters.
    height, width : int
        Pixels of the left image.
    min_disparity, max_disparity : int
        Inclusive disparity range (pixels).

    Returns
    -------
    list of (str, int)
        Parts of the estimate (what, bytes) for :func:`core.memory.check_run`; the images
        themselves are not included.
    """
    H, W = int(height), int(width)
    D = max(1, int(max_disparity) - int(min_disparity) + 1)
    params = params or {}
    if name == "variational":  # the initial method runs first, at full size
        from ..registry import get
        init = get(params.get("initial", "dp"))
        return pair_memory(init.name, init.resolve(), H, W, min_disparity, max_disparity)
    per_px, per_cell = PAIR_MEMORY.get(name, (64, 8))
    if name == "coarse_to_fine":  # the finer levels search a band (the top level is smaller)
        D = min(D, 2 * int(params.get("band", 2)) + 3)
    elif name in ("ssd", "sad", "ncc", "census") and (
            params.get("aggregation", "box") != "box" or params.get("save_dsi")):
        per_cell = STORED_VOLUME_BYTES
    if params.get("refine", "none") != "none":
        per_px += 64
    parts = [("per-pixel arrays", H * W * per_px)]
    if per_cell:
        parts.insert(0, (f"cost volume ({H}, {W}, {D})", H * W * D * per_cell))
    return parts


def planned_range(capture, params):
    """The disparity range a capture run will search, from the cameras alone (no image read).

    Returns
    -------
    (height, width, min_disparity, max_disparity) : int
        The rectified left image's size and the inclusive range :func:`run_capture` uses.
    """
    from .rectify import RectifiedPair, is_rectified, rectification
    camL, camR = stereo_cameras(capture)
    b = float(np.linalg.norm(camR.center - camL.center))
    if is_rectified(camL, camR):
        cl, cr, applied = camL, camR, False
    else:
        cl, cr, _, _ = rectification(camL, camR)
        applied = True
    rp = RectifiedPair(None, None, cl, cr, np.eye(3), np.eye(3), b, float(cl.K[0, 0]),
                       float(cr.K[0, 2] - cl.K[0, 2]), applied, camL)
    lo, hi = _capture_range(capture, rp)
    dmin, dmax = params.get("min_disparity", -1), params.get("max_disparity", 0)
    dmin = lo if dmin is None or dmin < 0 else int(dmin)
    dmax = hi if dmax is None or dmax <= 0 else int(dmax)
    return cl.height, cl.width, dmin, max(dmin, dmax)
