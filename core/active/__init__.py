"""Active scanning: structured light, laser sheet, shadow scanning, time of flight, spacetime
stereo.

Importing this package registers ``gray_code`` and ``phase_shift`` (rig ``structured_light``),
``laser`` (rig ``laser_sheet``), ``shadow_scan`` (rig ``shadow``), ``tof`` (rig ``tof``) and
``spacetime_stereo`` (rig ``spacetime``).

Modules: :mod:`.patterns` (Gray code, phase shift, random patterns and their decoding),
:mod:`.geometry` (planes, ray-plane triangulation, projector planes, grid normals),
:mod:`.structured_light`, :mod:`.laser`, :mod:`.shadow`, :mod:`.tof`, :mod:`.spacetime`,
:mod:`.common` (capture access, point-cloud results). Numpy renderings of analytic scenes for
the tests: ``tests/scenes/active.py``.
"""

from ..registry import Method, register
from . import laser as _laser
from . import shadow as _shadow
from . import spacetime as _spacetime
from . import structured_light as _sl
from . import tof as _tof
from .geometry import column_planes, fit_plane, grid_normals, ray_plane, row_planes
from .laser import calibrate_sheet, stripe_centres
from .patterns import (decode_gray, decode_phase, gray_decode, gray_encode, pattern_image,
                       random_sequence, structured_light_sequence, unwrap_with_gray)
from .shadow import shadow_times
from .spacetime import spacetime_pair
from .tof import measure_range, range_noise

__all__ = ["calibrate_sheet", "column_planes", "decode_gray", "decode_phase", "fit_plane",
           "gray_decode", "gray_encode", "grid_normals", "measure_range", "pattern_image",
           "random_sequence", "range_noise", "ray_plane", "row_planes", "shadow_times",
           "spacetime_pair", "stripe_centres", "structured_light_sequence", "unwrap_with_gray"]

register(Method(
    name="gray_code", family="active", rigs=("structured_light",), result="points",
    params=_sl.GRAY_PARAMS, run=_sl.run_gray_code, label="Gray code",
    summary="projector column (and row) per pixel from Gray-code patterns and their inverses, "
            "masked where unlit or ambiguous; ray-plane (or ray-ray) projector-camera "
            "triangulation"))

register(Method(
    name="phase_shift", family="active", rigs=("structured_light",), result="points",
    params=_sl.PHASE_PARAMS, run=_sl.run_phase_shift, label="Phase shift",
    summary="sub-pixel projector columns from N phase-shifted sinusoids, unwrapped with the "
            "Gray code; ray-plane triangulation"))

register(Method(
    name="laser", family="active", rigs=("laser_sheet",), result="points",
    params=_laser.PARAMS, run=_laser.run_laser, label="Laser sheet",
    summary="sub-pixel stripe centres per row (centre of mass or Gaussian fit over the ambient), "
            "ray-plane triangulation with the rig's sheet planes or planes calibrated on the "
            "reference planes"))

register(Method(
    name="shadow_scan", family="active", rigs=("shadow",), result="points",
    params=_shadow.PARAMS, run=_shadow.run_shadow_scan, label="Shadow scanning",
    summary="Bouguet-Perona: per-pixel shadow time at (Imax + Imin) / 2, shadow planes from the "
            "lamp and the desk edge (or desk and back-wall edges), triangulation"))

register(Method(
    name="tof", family="active", rigs=("tof",), result="depth",
    params=_tof.PARAMS, run=_tof.run_tof, label="Time of flight",
    summary="range r = c dt / 2 from the true ray length with timing jitter (ps), TDC "
            "quantisation and CW phase wrapping (MHz); amplitude-dependent confidence"))

register(Method(
    name="spacetime_stereo", family="active", rigs=("spacetime",), result="depth",
    params=_spacetime.PARAMS, run=_spacetime.run_spacetime, label="Spacetime stereo",
    summary="two cameras under T random projector patterns: NCC over a spatio-temporal window "
            "(the stereo NCC over the stacked frames), sub-pixel winner-take-all"))
