"""Time of flight: range from the round-trip time, r = c dt / 2, with a sensor noise model.

The true range of each pixel is the length of its ray to the surface (from the ground-truth
depth: ``r = z |d|`` with ``d`` the ray direction scaled to unit camera z). The sensor measures

``dt = 2 r / c + n_j``, ``n_j ~ N(0, sigma_j^2)`` (timing jitter, ps), then quantises ``dt`` to
bins of ``bin_ps`` (uniform error of variance ``bin^2 / 12``). A continuous-wave sensor
(``modulation_mhz > 0``) measures the phase ``2 pi f dt`` modulo ``2 pi``: the range wraps at
``c / (2 f)``. The predicted range noise is ``sigma_r = c / 2 sqrt(sigma_j^2 + bin^2 / 12)``.

Confidence: ``A / (A + A_half)`` from the amplitude image A (the capture's frame under the
co-located emitter), ``A_half = amplitude_half x median(A over the valid pixels)``.
"""

import numpy as np

from ..errors import CaptureError, InputError
from ..progress import report
from ..registry import Param
from ..results import DepthMap

C = 299_792_458.0  # m/s

PARAMS = (
    Param("jitter_ps", float, 20.0, "timing jitter, standard deviation (picoseconds)", min=0.0,
          max=1e6),
    Param("bin_ps", float, 0.0, "time-to-digital converter bin (picoseconds; 0 = no "
          "quantisation)", min=0.0, max=1e6),
    Param("modulation_mhz", float, 0.0, "continuous-wave modulation frequency (MHz); the range "
          "wraps at c / 2f. 0 = pulsed (direct) time of flight", min=0.0, max=10000.0),
    Param("amplitude_half", float, 0.1, "amplitude giving confidence 0.5, as a fraction of the "
          "median amplitude", min=0.0, max=100.0),
    Param("min_confidence", float, 0.0, "drop pixels below this confidence", min=0.0, max=1.0),
    Param("seed", int, 0, "random seed of the noise", min=0),
    Param("use_mask", bool, True, "keep only pixels of the capture's object mask"),
)


def range_noise(jitter_ps, bin_ps=0.0):
    """Predicted range standard deviation (metres): c / 2 sqrt(jitter^2 + bin^2 / 12)."""
    if jitter_ps < 0 or bin_ps < 0:
        raise InputError("jitter and bin width must be non-negative picoseconds")
    return C / 2.0 * np.sqrt((jitter_ps * 1e-12) ** 2 + (bin_ps * 1e-12) ** 2 / 12.0)


def measure_range(true_range, jitter_ps=20.0, bin_ps=0.0, modulation_mhz=0.0, rng=None):
    """Simulated measured range (metres) of true ranges (any shape; NaN stays NaN)."""
    r = np.asarray(true_range, np.float64)
    rng = rng if rng is not None else np.random.default_rng(0)
    dt = 2.0 * r / C + rng.normal(0.0, jitter_ps * 1e-12, r.shape)
    if bin_ps > 0:
        b = bin_ps * 1e-12
        dt = (np.floor(dt / b) + 0.5) * b
    if modulation_mhz > 0:
        period = 1.0 / (modulation_mhz * 1e6)
        dt = np.mod(dt, period)
    return C * dt / 2.0


def confidence(amplitude, valid, half=0.1):
    """(H, W) float32 confidence A / (A + half median(A[valid]))."""
    A = np.asarray(amplitude, np.float64)
    med = float(np.median(A[valid])) if valid.any() else 1.0
    h = max(half * med, 1e-12)
    return (np.maximum(A, 0.0) / (np.maximum(A, 0.0) + h)).astype(np.float32)


def run_tof(capture, params, progress=None, cancelled=None):
    """Method ``tof``: DepthMap of the camera from simulated time-of-flight ranges.

    ``extras``: ``range`` (measured, m), ``true_range``, ``confidence``, ``sigma_range`` (the
    model's standard deviation, m), ``unambiguous_range`` (m, CW only), ``range_rms`` (RMS of
    measured minus true over the kept pixels, m).
    """
    cam = capture.camera()
    if not capture.has_ground_truth(cam.name, "depth"):
        raise CaptureError(f"tof reads the true range from the ground-truth depth of camera "
                           f"{cam.name!r}; capture with ground truth")
    depth = capture.gt(cam.name, "depth").astype(np.float64)
    _, d = cam.pixel_rays()
    scale = np.linalg.norm(d, axis=1).reshape(depth.shape)
    true_r = depth * scale
    valid = np.isfinite(true_r) & (true_r > 0)
    if params.get("use_mask", True) and capture.has_ground_truth(cam.name, "mask"):
        valid &= capture.gt(cam.name, "mask")
    idx = capture.frames_of(cam.name)
    amp = capture.image(idx[0], gray=True) if idx else np.ones(depth.shape, np.float32)
    conf = confidence(amp, valid, params["amplitude_half"])
    valid &= conf >= params["min_confidence"]
    rng = np.random.default_rng(params["seed"])
    meas = measure_range(np.where(valid, true_r, 0.0), params["jitter_ps"], params["bin_ps"],
                         params["modulation_mhz"], rng)
    meas = np.where(valid, meas, np.nan)
    z = (meas / scale).astype(np.float32)
    err = (meas - true_r)[valid]
    extras = {"range": meas.astype(np.float32), "true_range": true_r.astype(np.float32),
              "confidence": conf, "sigma_range": float(range_noise(params["jitter_ps"],
                                                                   params["bin_ps"])),
              "range_rms": float(np.sqrt(np.mean(err ** 2))) if err.size else float("nan"),
              "method": "tof"}
    if params["modulation_mhz"] > 0:
        extras["unambiguous_range"] = C / (2.0 * params["modulation_mhz"] * 1e6)
    report(progress, 1.0, "ranges measured")
    return DepthMap(z, cam, colors=amp, mask=valid, extras=extras)
