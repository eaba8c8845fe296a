"""Two-view stereo: matching costs, aggregation, optimisation, refinement, rectification.

Importing this package registers its methods (``ssd``, ``sad``, ``ncc``, ``census``, ``dp``,
``coarse_to_fine``, ``variational`` here; ``gc_expansion`` / ``gc_swap`` from
:mod:`.graphcut`). Each method has ``pair(left, right, min_disparity, max_disparity, params,
progress=None, cancelled=None) -> (H, W) float32`` disparity (NaN where none) for a rectified
pair and ``run(capture, params, progress=None, cancelled=None) -> DepthMap`` for a capture of
rig ``stereo`` (see :mod:`.pipeline`).

Layout (after the Scharstein-Szeliski taxonomy): :mod:`.cost` (matching cost + aggregation,
the DSI), :mod:`.local` (winner-take-all methods), :mod:`.dp` (scanline dynamic programming),
:mod:`.coarse_to_fine`, :mod:`.variational`, :mod:`.postprocess` (LR check, sub-pixel,
occlusion filling, median, DSI files), :mod:`.rectify`, :mod:`.triangulate`,
:mod:`.evaluate`, :mod:`.pipeline` (capture adapter).
"""

import importlib

from ..registry import Method, register
from .pipeline import run_capture

__all__ = ["register_pair_method"]


def register_pair_method(name, pair, params, summary, label="", match=None, kernels=None):
    """Register a two-view method from its ``pair`` function.

    ``match`` (optional) has the signature of ``pair`` but returns ``(disparity, extras)``;
    the capture adapter then keeps the extras (cost, DSI, energy) in the DepthMap.
    ``kernels``: the numba kernels (dispatchers) the method runs at its defaults; when their
    compiled code is not in the cache yet, the first call says so through ``progress`` before
    it compiles (:func:`.common.compile_notice`).
    """
    from .common import compile_notice
    inner = match or pair
    mods = tuple(kernels or ())

    def noticed(left, right, min_disparity, max_disparity, params=None, progress=None,
                cancelled=None):
        compile_notice(progress, name, mods)
        return pair(left, right, min_disparity, max_disparity, params, progress, cancelled)

    def noticed_match(left, right, min_disparity, max_disparity, params=None, progress=None,
                      cancelled=None):
        compile_notice(progress, name, mods)
        return inner(left, right, min_disparity, max_disparity, params, progress, cancelled)

    noticed.__name__, noticed.__doc__ = pair.__name__, pair.__doc__

    def run(capture, params, progress=None, cancelled=None):
        return run_capture(capture, params, noticed_match, progress, cancelled, name=name)

    run.__name__ = f"{name}_run"
    return register(Method(name=name, family="stereo", rigs=("stereo",), result="depth",
                           params=tuple(params), run=run, summary=summary, pair=noticed,
                           label=label or name))


def _register_local():
    from . import cost as costs, local, postprocess

    def matcher(cost):
        def m(left, right, dmin, dmax, params=None, progress=None, cancelled=None):
            return local.match(left, right, dmin, dmax, cost, params, progress, cancelled)
        return m

    for cost, label, summary in (
            ("ssd", "SSD", "window sum of squared differences, winner-take-all, sub-pixel"),
            ("sad", "SAD", "window sum of absolute differences, winner-take-all, sub-pixel"),
            ("ncc", "NCC", "window normalised cross-correlation (gain and offset invariant), "
                           "winner-take-all"),
            ("census", "Census", "window sum of census Hamming distances (robust to exposure "
                                 "changes), winner-take-all")):
        extra = {"census": (costs._census,), "ncc": (costs.box_sum,)}.get(cost, ())
        register_pair_method(cost, local.make_pair(cost), local.PARAMS, summary, label,
                             match=matcher(cost),
                             kernels=(costs._strips, postprocess._fill) + extra)


_register_local()

for _mod in ("dp", "sgm", "coarse_to_fine", "variational", "graphcut"):
    try:
        importlib.import_module(f"{__name__}.{_mod}")
    except ModuleNotFoundError as _err:
        if _err.name != f"{__name__}.{_mod}":
            raise
