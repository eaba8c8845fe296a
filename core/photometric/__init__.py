"""Photometric methods: light calibration, photometric stereo, depth from normals,
example-based and Helmholtz stereo.

Importing this package registers ``photometric_stereo``, ``chrome_sphere``, ``integrate``,
``example_based`` (rig ``light_dome``) and ``helmholtz`` (rig ``helmholtz``).

Modules: :mod:`.lights` (lights as arrays, the image stack), :mod:`.lambertian`
(least-squares photometric stereo, shadow trick, robust discard), :mod:`.calibration`
(chrome and diffuse spheres), :mod:`.integrate` (Frankot-Chellappa, Poisson),
:mod:`.example_based` (Hertzmann-Seitz), :mod:`.helmholtz` (Zickler-Belhumeur-Kriegman),
:mod:`.normal_maps` (world / tangent-space normal-map images, baking onto a mesh's UVs),
:mod:`.methods` (capture adapters). Numpy renderings for the tests: ``tests/scenes/photometric.py``.
"""

from ..registry import Method, Param, register
from . import methods as _m
from .calibration import calibrate_lights, fit_sphere, chrome_directions, diffuse_strengths
from .example_based import example_based
from .helmholtz import helmholtz_stereo, reciprocal_pairs
from .integrate import (fit_to_bounds, frankot_chellappa, integrate_normals,
                        poisson_integrate, solve_laplacian)
from .lambertian import angular_error, photometric_stereo, solve_point_lights
from .lights import LightArrays, dome_stack

__all__ = ["LightArrays", "angular_error", "calibrate_lights", "chrome_directions",
           "diffuse_strengths", "dome_stack", "example_based", "fit_sphere", "fit_to_bounds",
           "frankot_chellappa", "helmholtz_stereo", "integrate_normals", "photometric_stereo",
           "poisson_integrate", "reciprocal_pairs", "solve_laplacian", "solve_point_lights"]

register(Method(
    name="photometric_stereo", family="photometric", rigs=("light_dome",), result="normals",
    params=_m.COMMON + _m.PS_PARAMS, run=_m.run_photometric_stereo, label="Photometric stereo",
    summary="Lambertian least squares over N >= 3 lights: normal and albedo per pixel, with the "
            "shadow trick or a robust discard of shadowed and specular samples"))

register(Method(
    name="chrome_sphere", family="photometric", rigs=("light_dome",), result="normals",
    params=(_m.COMMON[1], _m.COMMON[2], _m.PS_PARAMS[0],
            Param("highlight_fraction", float, 0.5, "highlight = chrome-sphere pixels above this "
                  "fraction of the sphere's brightest", min=0.05, max=0.99)),
    run=_m.run_chrome_sphere, label="Chrome-sphere lights",
    summary="calibrate light directions (mirror reflection at the chrome sphere's highlight) and "
            "strengths (diffuse sphere), then Lambertian photometric stereo with them"))

register(Method(
    name="integrate", family="photometric", rigs=("light_dome",), result="depth",
    params=(_m.COMMON[0], _m.COMMON[1],
            Param("source", str, "photometric_stereo", "where the normals come from",
                  choices=("photometric_stereo", "example_based", "ground_truth")),
            Param("solver", str, "poisson", "least squares on the mask with a sparse solver, or "
                  "Frankot-Chellappa in the Fourier domain",
                  choices=("poisson", "frankot_chellappa")),
            Param("perspective", str, "auto", "perspective-correct integration (auto: when the "
                  "camera is perspective)", choices=("auto", "on", "off"))),
    run=_m.run_integrate, label="Depth from normals",
    summary="integrate a normal map into a depth map and mesh (Frankot-Chellappa or Poisson)"))

register(Method(
    name="example_based", family="photometric", rigs=("light_dome",), result="normals",
    params=(_m.COMMON[1], _m.COMMON[2],
            Param("k", int, 4, "nearest reference pixels averaged per match", min=1, max=64),
            Param("rematch_distance", float, 0.05, "pixels matched worse than this (distance of "
                  "unit intensity vectors) that have dark samples are matched again on their lit "
                  "samples only, for cast shadows (0 = off)", min=0.0, max=2.0)),
    run=_m.run_example_based, label="Example-based PS",
    summary="Hertzmann-Seitz: each pixel's normalised intensity vector matched (k-d tree) to a "
            "reference sphere of the same material; any BRDF the sphere shares"))

register(Method(
    name="helmholtz", family="photometric", rigs=("helmholtz",), result="normals",
    params=(
        Param("n_depths", int, 256, "depth samples along each reference ray", min=8, max=4096),
        Param("near", float, 0.0, "nearest depth searched (metres; 0 = from the object's bounds)",
              min=0.0),
        Param("far", float, 0.0, "farthest depth searched (metres; 0 = from the object's bounds)",
              min=0.0),
        Param("depth_margin", float, 0.05, "bounds-derived range widened by this fraction",
              min=0.0, max=2.0),
        # a 3x3 box removes most isolated wrong minima (Cycles glossy sphere: mean depth error
        # on well-seen pixels 1.7 -> 0.7 % of the range with 256 depths)
        Param("window", int, 1, "radius (pixels) of the box the rank cost is averaged over",
              min=0, max=10),
        Param("min_pairs", int, 3, "pairs that must see a point", min=3, max=64),
        Param("max_cost", float, 0.0, "drop pixels whose sigma3/sigma2 exceeds this (0 = keep all)",
              min=0.0, max=1.0),
        Param("mask_threshold", float, 0.0, "without a ground-truth mask: pixels brighter than "
              "this fraction of the maximum", min=0.0, max=1.0)),
    run=_m.run_helmholtz, label="Helmholtz stereo",
    summary="Zickler-Belhumeur-Kriegman: depth where the reciprocity matrix W of all pairs is "
            "closest to rank 2, normal as its null vector; any reciprocal BRDF"))
