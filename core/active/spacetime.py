"""Spacetime stereo (Davis, Ramamoorthi, Rusinkiewicz 2003; Zhang, Curless, Seitz 2003).

Two calibrated cameras ``left`` / ``right`` see the object under T random projector patterns
(frames with ``pattern = random`` and ``index`` t). Each camera's T images are stacked as T
channels, the pair is rectified, and the matching cost is 1 - NCC over a spatio-temporal
window (window x window pixels x T frames): the two-view stereo ``ncc`` cost of
:mod:`core.stereo.cost` over the stacked channels (all channels of a window form one vector),
winner-take-all with parabola sub-pixel refinement, then depth in the original left camera.
The temporal variation gives texture to surfaces that have none.
"""

import numpy as np

from ..errors import CaptureError, InputError
from ..progress import check_cancelled, report
from ..registry import Param
from ..results import DepthMap
from ..stereo.cost import box_wta
from ..stereo.pipeline import disparity_range
from ..stereo.rectify import rectify_pair, to_original_left

PARAMS = (
    Param("window", int, 5, "spatial window size (odd, pixels)", min=1, max=51),
    Param("frames", int, 0, "use the first this many patterns (0 = all)", min=0, max=10000),
    Param("max_cost", float, 0.5, "drop matches whose 1 - NCC exceeds this", min=0.0, max=2.0),
    Param("min_disparity", int, -1, "smallest disparity (pixels); -1 = from the object bounds",
          min=-1, max=8192),
    Param("max_disparity", int, 0, "largest disparity; 0 = from the object bounds", min=0,
          max=8192),
    Param("use_mask", bool, True, "keep only pixels of the capture's object mask"),
)


def pattern_stack(capture, camera, frames=0):
    """(H, W, T) float32: the luminance images of ``camera`` under the random patterns."""
    idx = [i for i in capture.frames_of(camera, pattern="random")]
    if not idx:
        raise CaptureError(f"the capture has no random-pattern frames of camera {camera!r}; "
                           "capture with the spacetime rig")
    idx = sorted(idx, key=lambda i: int(capture.frames[i].get("index", i)))
    if frames:
        idx = idx[:frames]
    return np.ascontiguousarray(np.stack([capture.image(i, gray=True) for i in idx], axis=2))


def spacetime_pair(left, right, min_disparity, max_disparity, window=5, max_cost=0.5,
                   progress=None, cancelled=None):
    """Disparity of a rectified pair of (H, W, T) stacks by spatio-temporal NCC.

    Returns
    -------
    disparity : (H, W) float32 (NaN where the best 1 - NCC exceeds ``max_cost``)
    cost : (H, W) float32 the winning 1 - NCC
    """
    L = np.asarray(left, np.float32)
    R = np.asarray(right, np.float32)
    if L.ndim != 3 or L.shape != R.shape:
        raise InputError(f"spacetime stacks must both be (H, W, T), got {L.shape} and {R.shape}")
    disp, cost, _, _ = box_wta(L, R, min_disparity, max_disparity, cost="ncc", window=window,
                               subpixel=True, want_right=False, progress=progress,
                               cancelled=cancelled)
    disp = np.where(cost <= max_cost, disp, np.nan).astype(np.float32)
    return disp, cost


def run_spacetime(capture, params, progress=None, cancelled=None):
    """Method ``spacetime_stereo``: DepthMap of the left camera."""
    try:
        camL, camR = capture.camera("left"), capture.camera("right")
    except CaptureError as err:
        raise CaptureError(f"spacetime stereo needs cameras 'left' and 'right': {err}") from None
    L = pattern_stack(capture, "left", params["frames"])
    R = pattern_stack(capture, "right", params["frames"])
    if L.shape[2] != R.shape[2]:
        raise CaptureError(f"left has {L.shape[2]} pattern frames, right {R.shape[2]}")
    for name, stack in (("left", L), ("right", R)):
        if not np.all(np.isfinite(stack)):
            raise InputError(f"spacetime stereo: the {name} camera's pattern images contain NaN "
                             "or inf values; replace them before matching")
    check_cancelled(cancelled)
    rp = rectify_pair(camL, camR, L, R)
    lo, hi = disparity_range(rp, capture.bounds)
    dmin = lo if params["min_disparity"] < 0 else params["min_disparity"]
    dmax = hi if params["max_disparity"] <= 0 else params["max_disparity"]
    if dmin > dmax:
        raise InputError(f"min_disparity {dmin} is above max_disparity {dmax}")
    Lr, Rr = rp.left, rp.right
    if Lr.ndim == 2:
        Lr, Rr = Lr[:, :, None], Rr[:, :, None]
    disp, cost = spacetime_pair(Lr, Rr, dmin, dmax, params["window"], params["max_cost"],
                                progress, cancelled)
    depth, disp_o = to_original_left(rp, disp)
    mask = None
    if params.get("use_mask", True) and capture.has_ground_truth("left", "mask"):
        mask = capture.gt("left", "mask")
    report(progress, 1.0, "done")
    return DepthMap(depth, camL, disparity=disp_o, colors=L.mean(axis=2), mask=mask,
                    extras={"cost_rectified": cost, "frames": int(L.shape[2]),
                            "min_disparity": dmin, "max_disparity": dmax,
                            "method": "spacetime_stereo"})
