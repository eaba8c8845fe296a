"""Multi-baseline stereo after M. Okutomi and T. Kanade, "A multiple-baseline stereo",
PAMI 15(4), 1993.

A reference camera and N - 1 cameras displaced from it along its x axis, all parallel with the
same intrinsics (rig ``stereo_array``). For inverse depth ``zeta = 1 / Z`` the point seen at
reference pixel (x, y) appears in camera k at ``x - (fx b_k zeta - (cx_k - cx_ref))`` (b_k the
signed displacement), so every baseline's SSD is a function of the same variable ``zeta``.
Summing the SSDs over the baselines (the SSSD-in-inverse-distance) keeps the true minimum,
where all baselines agree, and averages away the spurious minima of a repetitive texture,
which lie at different ``zeta`` for different baselines.

Steps: per-pixel squared differences summed over baselines and channels with linear
interpolation along x (numba), box-sum window (:func:`..stereo.cost.box_filter_volume`),
winner-take-all and parabola sub-sample refinement (:func:`..stereo.postprocess.winner_take_all`).
"""

import math

import numpy as np
from numba import njit, prange

from ..errors import InputError
from ..memory import check_allocation
from ..progress import check_cancelled, report
from ..registry import Method, Param, register
from ..results import DepthMap
from ..stereo.cost import box_filter_volume, check_window, min_filter_volume
from ..stereo.postprocess import winner_take_all

#: Largest rotation (degrees) and off-axis displacement (fraction of the baseline) accepted as
#: a parallel array.
PARALLEL_TOL_DEG = 0.05
OFF_AXIS_TOL = 1e-3


@njit(cache=True, nogil=True, inline="always")
def _sample_row(img, c, y, xf):
    """Linear interpolation of ``img[c, y, :]`` at ``xf`` (edges repeated)."""
    W = img.shape[2]
    if xf <= 0.0:
        return img[c, y, 0]
    if xf >= W - 1:
        return img[c, y, W - 1]
    x0 = int(xf)
    a = xf - x0
    return (1.0 - a) * img[c, y, x0] + a * img[c, y, x0 + 1]


@njit(cache=True, nogil=True, parallel=True)
def _sum_squared_differences(ref, views, shifts, out):
    """out[y, x, j] = sum over views k and channels c of
    (ref[c, y, x] - views[k, c, y, x - shifts[k, j]])^2.

    ref (C, H, W), views (V, C, H, W) float32; shifts (V, D) float64 pixels; out (H, W, D).
    """
    C, H, W = ref.shape
    V, D = shifts.shape
    for y in prange(H):
        for x in range(W):
            for j in range(D):
                s = 0.0
                for k in range(V):
                    xf = x - shifts[k, j]
                    for c in range(C):
                        t = ref[c, y, x] - _sample_row(views[k], c, y, xf)
                        s += t * t
                out[y, x, j] = s


def check_parallel(reference, cameras, method="multibaseline"):
    """Signed baselines of ``cameras`` relative to ``reference`` for a parallel array.

    Parameters
    ----------
    reference : Camera
    cameras : list of Camera
        The other cameras.

    Returns
    -------
    (V,) float64
        Displacement of each camera centre along the reference x axis (metres).

    Raises
    ------
    InputError
        A camera that is turned, off the reference x axis, of another focal length or image
        size, or orthographic: the multi-baseline model does not hold.
    """
    hint = ("multibaseline needs parallel cameras on a line along the reference camera's x "
            "axis with the same intrinsics (rig stereo_array); use plane_sweep for cameras in "
            "general position")
    if reference.model != "perspective":
        raise InputError(f"{method}: camera {reference.name!r} is orthographic; {hint}")
    K0 = reference.K
    out = []
    for cam in cameras:
        if cam.model != "perspective":
            raise InputError(f"{method}: camera {cam.name!r} is orthographic; {hint}")
        dR = cam.R @ reference.R.T
        ang = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(dR) - 1.0) / 2.0))))
        if ang > PARALLEL_TOL_DEG:
            raise InputError(f"{method}: camera {cam.name!r} is turned {ang:.2f} deg from the "
                             f"reference {reference.name!r}; {hint}")
        if (cam.width, cam.height) != (reference.width, reference.height):
            raise InputError(f"{method}: camera {cam.name!r} is {cam.width}x{cam.height}, the "
                             f"reference {reference.width}x{reference.height}; {hint}")
        if np.abs(cam.K[[0, 0, 1, 1], [0, 1, 1, 2]] - K0[[0, 0, 1, 1], [0, 1, 1, 2]]).max() > \
                1e-6 * K0[0, 0]:
            raise InputError(f"{method}: camera {cam.name!r} has other intrinsics (focal "
                             f"length, skew or cy) than the reference; {hint}")
        off = reference.R @ (cam.center - reference.center)
        b = float(off[0])
        if abs(b) < 1e-12 or np.hypot(off[1], off[2]) > OFF_AXIS_TOL * abs(b):
            raise InputError(f"{method}: camera {cam.name!r} is displaced by "
                             f"({off[0]:.4g}, {off[1]:.4g}, {off[2]:.4g}) m in the reference "
                             f"frame, not along its x axis; {hint}")
        out.append(b)
    return np.asarray(out, np.float64)


def inverse_depth_range(reference, bounds, min_depth=0.0, max_depth=0.0, margin=0.1):
    """(zeta_min, zeta_max) in 1/m: from ``min_depth`` / ``max_depth`` when positive, else
    from the object bounds' corners seen by ``reference`` (depth range widened by ``margin``
    of itself on each side)."""
    zlo, zhi = float(min_depth or 0.0), float(max_depth or 0.0)
    if zlo <= 0 or zhi <= 0:
        if bounds is None:
            raise InputError("the capture has no object bounds: give min_depth and max_depth "
                             "(metres from the reference camera)")
        lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        zc = reference.world_to_camera(corners)[:, 2]
        if zc.max() <= 0:
            raise InputError(f"the object is behind the reference camera {reference.name!r}")
        span = zc.max() - max(zc.min(), 0.0)
        zlo = zlo if zlo > 0 else max(zc.min() - margin * span, 1e-3 * zc.max())
        zhi = zhi if zhi > 0 else zc.max() + margin * span
    if zlo >= zhi:
        raise InputError(f"min_depth {zlo} m must be below max_depth {zhi} m")
    return 1.0 / zhi, 1.0 / zlo


def _planar(img):
    a = np.asarray(img, np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    return np.ascontiguousarray(np.moveaxis(a, 2, 0))


def sssd_volume(reference, views, shifts, window=9, aggregation="box"):
    """The SSSD of a reference image against views at given pixel shifts.

    Parameters
    ----------
    reference : (H, W) or (H, W, C) float32
    views : list of (H, W) or (H, W, C) float32
        Images of the other cameras (same size and channels).
    shifts : (V, D) float
        Pixel shift of view k for label j: the reference pixel x is compared with x - shift.
    window : int
        Odd box window (pixels).
    aggregation : {"box", "shifted"}
        ``shifted``: the best of all the windows that contain the pixel (less fattening of
        foreground edges, where the views see different background).

    Returns
    -------
    (H, W, D) float32
        Window mean of the squared differences summed over the views and channels.
    """
    if aggregation not in ("box", "shifted"):
        raise InputError(f"aggregation {aggregation!r} is not box or shifted")
    window = check_window(window)
    ref = _planar(reference)
    V = len(views)
    shifts = np.ascontiguousarray(shifts, np.float64).reshape(V, -1)
    stack = np.ascontiguousarray(np.stack([_planar(v) for v in views]))
    if stack.shape[1:] != ref.shape:
        raise InputError(f"views of shape {stack.shape[1:]} (C, H, W) do not match the "
                         f"reference {ref.shape}")
    C, H, W = ref.shape
    D = shifts.shape[1]
    check_allocation("SSSD volume", (H, W, D), 4 * 3,
                     "use a smaller image, fewer inverse-depth steps (a larger step) or a "
                     "narrower depth range")
    vol = np.empty((H, W, D), np.float32)
    _sum_squared_differences(ref, stack, shifts, vol)
    if window > 1:
        vol = box_filter_volume(vol, window // 2)
        if aggregation == "shifted":
            vol = min_filter_volume(vol, window // 2)
    return vol


def array_views(capture, views=0, method="multibaseline"):
    """Reference camera (the first), the other cameras (up to ``views`` - 1 of them, nearest
    first; 0 = all) and their first images."""
    cams = [c for c in capture.cameras if capture.frames_of(c.name)]
    if len(cams) < 2:
        raise InputError(f"{method} needs a reference and at least one more camera with an "
                         f"image; the capture has {len(cams)}")
    ref, others = cams[0], cams[1:]
    if views and views >= 2:
        others = sorted(others, key=lambda c: np.linalg.norm(c.center - ref.center))[:views - 1]
    return ref, others


def run(capture, params, progress=None, cancelled=None):
    """Multi-baseline stereo on a capture: a DepthMap of the reference (first) camera.

    Parameters
    ----------
    capture : core.capture.Capture
        Parallel cameras on a line (rig ``stereo_array``); the first is the reference.
    params : dict
        ``window``, ``step``, ``views``, ``min_depth``, ``max_depth``, ``color``.

    Returns
    -------
    DepthMap
        Depth (metres) of the reference camera, its disparity for the shortest baseline,
        the reference image as colours, the reference's ground-truth mask when the capture has
        one. ``extras``: ``inverse_depths`` (D,) 1/m, ``cost`` (H, W) winning SSSD,
        ``baselines`` (V,) metres, ``disparity_baseline`` (metres, the baseline of
        ``disparity``), ``views``.
    """
    ref, others = array_views(capture, params.get("views", 0))
    baselines = check_parallel(ref, others)
    check_cancelled(cancelled)
    report(progress, 0.0, "multibaseline: loading images")
    gray = not params.get("color", True)
    I0 = capture.image(capture.frames_of(ref.name)[0], gray=gray)
    imgs = [capture.image(capture.frames_of(c.name)[0], gray=gray) for c in others]
    z0, z1 = inverse_depth_range(ref, capture.bounds, params.get("min_depth", 0.0),
                                 params.get("max_depth", 0.0))
    fx = float(ref.K[0, 0])
    # one step moves the longest baseline's match by `step` pixels
    dz = float(params.get("step", 1.0)) / (fx * np.abs(baselines).max())
    D = int(math.ceil((z1 - z0) / dz)) + 1
    zetas = z0 + dz * np.arange(D)
    dcx = np.array([c.K[0, 2] - ref.K[0, 2] for c in others])
    shifts = fx * baselines[:, None] * zetas[None, :] - dcx[:, None]
    report(progress, 0.1, f"multibaseline: SSSD over {len(others)} baselines, {D} inverse "
                          "depths")
    vol = sssd_volume(I0, imgs, shifts, params.get("window", 5),
                      params.get("aggregation", "box"))
    check_cancelled(cancelled)
    report(progress, 0.8, "multibaseline: winner-take-all")
    label, cost = winner_take_all(vol, 0, subpixel=True)
    zeta = (z0 + dz * label).astype(np.float64)
    depth = (1.0 / zeta).astype(np.float32)
    b1 = float(baselines[np.argmin(np.abs(baselines))])
    disparity = (fx * abs(b1) * zeta).astype(np.float32)
    mask = capture.gt(ref.name, "mask") if capture.has_ground_truth(ref.name, "mask") else None
    report(progress, 1.0, "multibaseline done")
    colors = capture.image(capture.frames_of(ref.name)[0])
    return DepthMap(depth, ref, disparity=disparity, colors=colors, mask=mask,
                    extras={"inverse_depths": zetas.astype(np.float32), "cost": cost,
                            "baselines": baselines, "disparity_baseline": abs(b1),
                            "views": [ref.name] + [c.name for c in others],
                            "method": "multibaseline"})


def baseline_curves(capture, pixel, window=5, step=1.0, views=0, color=True, min_depth=0.0,
                    max_depth=0.0):
    """SSD of each baseline and their sum (SSSD) at one reference pixel, vs inverse depth.

    The curves of Okutomi and Kanade's figure: each baseline alone has minima wherever the
    texture repeats; the sum keeps the one where all agree.

    Parameters
    ----------
    capture : core.capture.Capture
        As for :func:`run`.
    pixel : (int, int)
        Reference pixel (x, y).

    Returns
    -------
    zetas : (D,) float64
        Inverse depths (1/m).
    ssd : (V, D) float32
        Window SSD of each baseline (nearest camera first).
    sssd : (D,) float32
        Their sum.
    baselines : (V,) float64
        Metres.
    """
    ref, others = array_views(capture, views)
    baselines = check_parallel(ref, others)
    gray = not color
    I0 = capture.image(capture.frames_of(ref.name)[0], gray=gray)
    x, y = int(pixel[0]), int(pixel[1])
    if not (0 <= x < ref.width and 0 <= y < ref.height):
        raise InputError(f"pixel ({x}, {y}) is outside the {ref.width}x{ref.height} reference")
    r = check_window(window) // 2
    rows = slice(max(0, y - r), min(ref.height, y + r + 1))
    z0, z1 = inverse_depth_range(ref, capture.bounds, min_depth, max_depth)
    fx = float(ref.K[0, 0])
    dz = float(step) / (fx * np.abs(baselines).max())
    zetas = z0 + dz * np.arange(int(math.ceil((z1 - z0) / dz)) + 1)
    order = np.argsort(np.abs(baselines))
    curves = []
    for k in order:
        cam = others[k]
        img = capture.image(capture.frames_of(cam.name)[0], gray=gray)
        sh = fx * baselines[k] * zetas - (cam.K[0, 2] - ref.K[0, 2])
        vol = sssd_volume(I0[rows], [img[rows]], sh[None, :], window)
        curves.append(vol[y - rows.start, x])
    ssd = np.stack(curves)
    return zetas, ssd, ssd.sum(axis=0), baselines[order]


PARAMS = (
    # small windows suffice: the baselines average the noise, and a small window bends
    # less over slanted surfaces, whose foreshortening differs from baseline to baseline
    Param("window", int, 5, "SSD window size (odd, pixels)", min=1, max=101),
    Param("aggregation", str, "box", "window: box (centred, as Okutomi and Kanade), or shifted "
          "(the best of the windows containing the pixel: sharper object edges)",
          choices=("box", "shifted")),
    Param("step", float, 1.0, "inverse-depth step, as the disparity change of the longest "
          "baseline (pixels; sub-sample refinement interpolates between steps)",
          min=0.05, max=16.0),
    Param("views", int, 0, "cameras used, the reference and its nearest neighbours (0 = all)",
          min=0, max=1000),
    Param("min_depth", float, 0.0, "nearest depth searched (metres); 0 = from the object "
          "bounds", min=0.0, max=1e6),
    Param("max_depth", float, 0.0, "farthest depth searched (metres); 0 = from the object "
          "bounds", min=0.0, max=1e6),
    Param("color", bool, True, "compare all colour channels (off: luminance only)"),
)

register(Method(
    name="multibaseline", family="multiview", rigs=("stereo_array",), result="depth",
    label="Multi-baseline stereo",
    summary="Okutomi-Kanade multiple-baseline stereo: SSD summed over all baselines as a "
            "function of inverse depth (SSSD), box window, winner-take-all, sub-sample "
            "parabola; depth of the reference (first) camera",
    params=PARAMS, run=run))
