"""Structured light: Gray-code and phase-shift decoding, projector-camera triangulation.

A capture of rig ``structured_light`` has one camera, a ``projector`` (a pinhole camera in
``capture.json``: name, width, height, K, R, t) and frames whose keys describe the projected
pattern (:mod:`.patterns`): ``white``, ``black``, Gray bits with their inverses for columns
(``axis`` x) and optionally rows (y), and phase-shifted sinusoids along x.

``gray_code``: each pixel's projector column (and row) from the bits; triangulation of the
camera ray with the plane of the projector column (ray-plane) or, with rows too, with the
projector ray (midpoint). ``phase_shift``: the wrapped sub-pixel column from the sinusoids,
unwrapped with the Gray-code column, then the same ray-plane triangulation.
"""

import numpy as np

from ..errors import CaptureError, InputError
from ..progress import check_cancelled, report
from ..registry import Param
from ..stereo.triangulate import triangulate_midpoint
from .common import OUTPUT_PARAMS, frame_indices, grid_cloud, gray_stack, object_mask
from .geometry import column_planes, projector_camera, ray_plane
from .patterns import decode_gray, decode_phase, unwrap_with_gray

GRAY_PARAMS = (
    Param("min_contrast", float, 0.02, "lit pixels: white - black image above this fraction of "
          "the brightest white pixel (masks the projector's shadow)", min=0.0, max=1.0),
    Param("min_bit_contrast", float, 0.02, "ambiguous pixels: some bit's |pattern - inverse| "
          "below this fraction of the pixel's white - black (masked)", min=0.0, max=1.0),
    Param("use_rows", bool, True, "with row patterns in the capture: triangulate the camera ray "
          "with the projector ray (midpoint) instead of the column plane"),
) + OUTPUT_PARAMS

PHASE_PARAMS = (
    Param("min_modulation", float, 0.1, "fringe contrast B / A below which a pixel is masked",
          min=0.0, max=1.0),
    Param("max_unwrap_error", float, 0.35, "mask pixels whose unwrapped column differs from the "
          "Gray-code column by more than this fraction of the period", min=0.05, max=0.5),
) + GRAY_PARAMS[:2] + OUTPUT_PARAMS


def _gray_axis(capture, cam, axis):
    """(patterns, inverses) (n, H, W) stacks of one axis (bits in order), or None."""
    pos, neg = [], []
    bits = None
    for i, fr in enumerate(capture.frames):
        if fr.get("camera") != cam.name or fr.get("pattern") != "gray" or \
                fr.get("axis") != axis:
            continue
        bits = int(fr["bits"])
        (neg if fr.get("inverse") else pos).append((int(fr["bit"]), i))
    if bits is None:
        return None
    pos, neg = sorted(pos), sorted(neg)
    if [b for b, _ in pos] != list(range(bits)) or [b for b, _ in neg] != list(range(bits)):
        raise CaptureError(f"the Gray code along {axis} is incomplete: it needs bits 0..{bits - 1}"
                           " each with its inverse")
    return gray_stack(capture, [i for _, i in pos]), gray_stack(capture, [i for _, i in neg])


def decode(capture, params, progress=None, cancelled=None):
    """Decode the Gray code (and phase) of a structured-light capture.

    Returns
    -------
    dict with ``camera``, ``projector`` (Camera), ``white``, ``black`` (H, W), ``col`` (H, W)
    int64 Gray column, ``valid_col`` (H, W) bool, ``margin_col``, and when present ``row`` /
    ``valid_row``.
    """
    cam = capture.camera()
    proj = projector_camera(capture)
    if not np.linalg.norm(proj.center - cam.center) > 1e-6 * (capture.diagonal or 1.0):
        raise InputError("the projector and the camera share a centre (zero baseline), so "
                         "no depth can be triangulated; place the projector beside the camera")
    white = gray_stack(capture, frame_indices(capture, cam.name, pattern="white"))[0]
    black = gray_stack(capture, frame_indices(capture, cam.name, pattern="black"))[0]
    out = {"camera": cam, "projector": proj, "white": white, "black": black}
    thr = params["min_contrast"] * float(np.max(white - black))
    for axis, key in (("x", "col"), ("y", "row")):
        check_cancelled(cancelled)
        st = _gray_axis(capture, cam, axis)
        if st is None:
            if axis == "x":
                raise CaptureError("the capture has no Gray-code column patterns (frames with "
                                   "pattern 'gray', axis 'x')")
            continue
        code, valid, margin = decode_gray(st[0], st[1], white, black, thr,
                                          params["min_bit_contrast"])
        n = proj.width if axis == "x" else proj.height
        valid &= (code >= 0) & (code < n)
        out[key], out["valid_" + key], out["margin_" + key] = code, valid, margin
        report(progress, 0.3 if axis == "x" else 0.5, f"decoded Gray code along {axis}")
    return out


def triangulate_columns(camera, projector, u, valid):
    """World points (H, W, 3) of camera pixels from their projector column ``u`` (H, W)
    (ray-plane; NaN where not ``valid``)."""
    H, W = valid.shape
    pts = np.full((H * W, 3), np.nan)
    sel = valid.ravel()
    if sel.any():
        o, d = camera.pixel_rays()
        planes = column_planes(projector, np.asarray(u, np.float64).ravel()[sel])
        pts[sel] = ray_plane(o[sel], d[sel], planes)
    return pts.reshape(H, W, 3)


def triangulate_pixels(camera, projector, u, v, valid):
    """World points (H, W, 3) from projector pixels (u, v) per camera pixel (midpoint of the
    camera and projector rays; NaN where not ``valid``)."""
    H, W = valid.shape
    pts = np.full((H * W, 3), np.nan)
    sel = valid.ravel()
    if sel.any():
        o, d = camera.pixel_rays()
        uv = np.stack([np.asarray(u, np.float64).ravel()[sel],
                       np.asarray(v, np.float64).ravel()[sel]], axis=1)
        po, pd = projector.pixel_rays(uv)
        pts[sel] = triangulate_midpoint(o[sel], d[sel], po, pd)[0]
    return pts.reshape(H, W, 3)


def run_gray_code(capture, params, progress=None, cancelled=None):
    """Method ``gray_code``: PointCloud from the decoded projector columns (and rows)."""
    dec = decode(capture, params, progress, cancelled)
    cam, proj = dec["camera"], dec["projector"]
    valid = dec["valid_col"].copy()
    mask = object_mask(capture, cam, params.get("use_mask", True))
    if mask is not None:
        valid &= mask
    if params.get("use_rows", True) and "row" in dec:
        valid &= dec["valid_row"]
        pts = triangulate_pixels(cam, proj, dec["col"], dec["row"], valid)
    else:
        pts = triangulate_columns(cam, proj, dec["col"], valid)
    report(progress, 0.9, "triangulated")
    return grid_cloud(capture, cam, pts, valid, dec["white"], params,
                      extras={"projector_column": dec["col"], "margin": dec["margin_col"],
                              "method": "gray_code"})


def run_phase_shift(capture, params, progress=None, cancelled=None):
    """Method ``phase_shift``: sub-pixel projector columns from phase-shifted sinusoids,
    unwrapped with the Gray code, then ray-plane triangulation."""
    dec = decode(capture, params, progress, cancelled)
    cam, proj = dec["camera"], dec["projector"]
    idx = [i for i in capture.frames_of(cam.name, pattern="phase")
           if capture.frames[i].get("axis", "x") == "x"]
    if len(idx) < 3:
        raise CaptureError(f"phase_shift needs at least 3 phase-shifted frames (pattern 'phase'), "
                           f"the capture has {len(idx)}; capture with phase_shifts >= 3")
    idx = sorted(idx, key=lambda i: int(capture.frames[i]["shift"]))
    shifts = [int(capture.frames[i]["shift"]) for i in idx]
    N = int(capture.frames[idx[0]]["shifts"])
    if shifts != list(range(N)):
        raise CaptureError(f"phase shifts {shifts} are not 0..{N - 1}")
    period = float(capture.frames[idx[0]]["period"])
    check_cancelled(cancelled)
    uw, mod = decode_phase(gray_stack(capture, idx), period)
    u = unwrap_with_gray(uw, dec["col"], period)
    valid = dec["valid_col"] & (mod >= params["min_modulation"])
    valid &= np.abs(u - dec["col"]) <= params["max_unwrap_error"] * period
    valid &= (u > -0.5) & (u < proj.width - 0.5)
    mask = object_mask(capture, cam, params.get("use_mask", True))
    if mask is not None:
        valid &= mask
    pts = triangulate_columns(cam, proj, u, valid)
    report(progress, 0.9, "triangulated")
    return grid_cloud(capture, cam, pts, valid, dec["white"], params,
                      extras={"projector_column": u.astype(np.float32), "modulation": mod,
                              "method": "phase_shift"})
