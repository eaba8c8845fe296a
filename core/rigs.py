"""Rig kinds and their settings, declared without bpy so the CLI and panel can list them.

The Blender side (``addon/rigs/<kind>.py``) builds each rig from these settings.
"""

from .registry import Param, register_coverage, register_needs, register_rig

#: Settings every rig accepts.
COMMON = (
    Param("resolution_x", int, 160, "image width in pixels", min=16, max=8192),
    Param("resolution_y", int, 120, "image height in pixels", min=16, max=8192),
    Param("samples", int, 16, "Cycles samples per pixel for the images", min=1, max=4096),
    Param("focal_mm", float, 50.0, "lens focal length (mm, 36 mm sensor width)", min=1.0, max=2000.0),
    Param("margin", float, 1.15, "framing margin around the object (1 = tight)", min=1.0, max=10.0),
)

register_rig("stereo", "two cameras looking at the object: parallel, toed-in, or in a general relative pose", COMMON + (
    Param("baseline", float, 0.0, "distance between the cameras (metres); 0 = 1/8 of the "
          "camera distance", min=0.0, max=100.0),
    Param("toe_in_deg", float, 0.0, "each camera turned inward by this angle (degrees); "
          "non-zero makes a converging pair that is rectified before matching", min=0.0, max=45.0),
    # a general relative pose: the right camera displaced and turned away from the ideal pair
    Param("right_rise", float, 0.0, "the right camera moved up along its own y axis, as a "
          "fraction of the baseline (a general pose, rectified before matching)",
          min=-0.5, max=0.5),
    Param("right_pitch_deg", float, 0.0, "the right camera tilted about its own x axis "
          "(degrees)", min=-20.0, max=20.0),
    Param("right_roll_deg", float, 0.0, "the right camera turned about its viewing axis "
          "(degrees)", min=-20.0, max=20.0),
))

#: Material override of the photometric rigs (the same object with different reflectance).
MATERIAL = Param("material", str, "asis", "surface material: the object's own (asis), or a "
                 "Diffuse BSDF (diffuse), glossy (diffuse + specular lobe), velvet (sheen) or "
                 "metal override", choices=("asis", "diffuse", "glossy", "velvet", "metal"))

register_rig("light_dome", "one fixed camera and N lights on a hemisphere, one linear, "
             "undenoised render per light (photometric stereo)", COMMON + (
    Param("lights", int, 12, "number of lights on the dome", min=3, max=256),
    Param("elevation_min_deg", float, 20.0, "lowest light elevation above the plane facing "
          "the camera (degrees)", min=0.0, max=89.0),
    Param("elevation_max_deg", float, 70.0, "highest light elevation (degrees)", min=1.0, max=90.0),
    Param("light_type", str, "sun", "distant suns (angle 0) or point lights with 1/r^2 falloff",
          choices=("sun", "point")),
    Param("light_distance", float, 0.0, "point lights: distance from the object's centre "
          "(metres; 0 = 5 object radii)", min=0.0, max=1000.0),
    Param("light_strength", float, 3.0, "sun irradiance (W/m^2); point power is set for the "
          "same irradiance at the object's centre", min=0.0, max=1e6),
    Param("orthographic", bool, False, "orthographic camera (distant viewer) instead of "
          "perspective"),
    MATERIAL,
    Param("reference_spheres", bool, False, "place a chrome sphere, a diffuse sphere (albedo "
          "0.8) and a sphere of the object's material in view, beside the object"),
))

register_rig("helmholtz", "reciprocal pairs: two cameras with radius-0 point lights at their "
             "centres, each image lit from the other camera (Helmholtz stereo)", COMMON + (
    Param("pairs", int, 3, "reciprocal pairs (2 x pairs cameras; every camera also pairs with "
          "the reference)", min=3, max=32),
    Param("spread_deg", float, 18.0, "cone half-angle of the cameras around the reference "
          "view axis (degrees)", min=2.0, max=60.0),
    MATERIAL,
))

register_rig("orbit", "one camera moving around the object (orbit, turntable or hand-held "
             "path), one image per frame; the true poses are kept as ground truth only "
             "(structure from motion)", COMMON + (
    Param("frames", int, 60, "number of frames (camera positions) along the path", min=3,
          max=2000),
    Param("path", str, "orbit", "orbit: the camera circles the object; turntable: the object "
          "turns in front of a fixed camera (equal steps about one axis); handheld: an orbit "
          "with wandering height and distance and jitter", choices=("orbit", "turntable",
                                                                     "handheld")),
    Param("arc_deg", float, 360.0, "angle the path covers around the object (degrees)",
          min=1.0, max=360.0),
    Param("jitter", float, 0.0, "random displacement of each camera position (fraction of the "
          "camera distance; handheld uses 0.02 when 0)", min=0.0, max=0.5),
    Param("elevation_deg", float, 20.0, "height of the path above the object's centre "
          "(degrees of elevation)", min=-89.0, max=89.0),
    Param("orthographic", bool, False, "orthographic camera (the affine case of the "
          "factorization) instead of perspective"),
    Param("known_intrinsics", bool, True, "the methods may read the focal length and principal "
          "point from the capture; otherwise they estimate the focal length"),
))

register_rig("turntable", "the object turned on a turntable through N angles in front of one "
             "fixed camera (recorded as an equivalent ring of cameras), optional second ring",
             COMMON + (
    Param("views", int, 24, "turntable angles per ring (evenly spaced over 360 degrees)",
          min=2, max=720),
    Param("elevation_deg", float, 30.0, "camera elevation above the turntable plane through "
          "the object centre (degrees)", min=-89.0, max=89.0),
    Param("distance", float, 0.0, "camera distance to the object centre (metres); 0 = frame "
          "the object from the focal length and margin", min=0.0, max=10000.0),
    Param("second_ring", bool, False, "also capture every angle from a second elevation"),
    Param("second_elevation_deg", float, -20.0, "elevation of the second ring (degrees)",
          min=-89.0, max=89.0),
    Param("lights_turn_with_object", bool, True, "the key and fill lights turn with the "
          "table (a turntable inside a light box, or lights mounted on it), so every view sees "
          "a surface point under the same shading, as photo-consistency (voxel colouring, "
          "space carving) assumes; false keeps them fixed beside the camera, so the shading "
          "of a point changes from view to view"),
))

register_rig("ring", "N inward-looking cameras on one or more rings, or spread over a band "
             "of the upper hemisphere, around the object", COMMON + (
    Param("views", int, 24, "cameras per ring (with layout=hemisphere: in total)",
          min=2, max=720),
    Param("elevation_deg", float, 30.0, "elevation of the first ring (degrees); with "
          "layout=hemisphere the lower edge of the band", min=-89.0, max=89.0),
    Param("distance", float, 0.0, "camera distance to the object centre (metres); 0 = frame "
          "the object from the focal length and margin", min=0.0, max=10000.0),
    Param("rings", int, 1, "number of rings, spaced evenly from elevation_deg to "
          "second_elevation_deg (alternate rings staggered by half a step)", min=1, max=16),
    Param("second_elevation_deg", float, 60.0, "elevation of the last ring (degrees); with "
          "layout=hemisphere the upper edge of the band", min=-89.0, max=89.0),
    Param("layout", str, "rings", "rings, or a hemisphere band (Fibonacci spiral, equal area "
          "per camera)", choices=("rings", "hemisphere")),
))

# --- active scanning rigs (core/active) -------------------------------------------------------
register_rig("structured_light", "one camera and a pinhole projector (a spot light with an "
             "image texture) showing Gray codes with inverses and phase-shifted sinusoids",
             COMMON + (
    Param("projector_width", int, 256, "projector columns (pixels)", min=8, max=4096),
    Param("projector_height", int, 192, "projector rows (pixels)", min=8, max=4096),
    Param("rows", bool, False, "also project the Gray code of the projector rows"),
    Param("phase_shifts", int, 4, "phase-shifted sinusoids along the columns (0 = none, else "
          ">= 3)", min=0, max=64),
    Param("period", float, 16.0, "sinusoid period (projector pixels)", min=2.0, max=4096.0),
    Param("projector_angle_deg", float, 15.0, "angle between camera and projector seen from "
          "the object (the triangulation baseline)", min=2.0, max=60.0),
    Param("projector_strength", float, 40.0, "spot light power (W)", min=0.0, max=1e7),
))

# the laser frames are point-sampled (pixel_filter): a point light's direct light is then the
# same at every sample, so one sample is exact and more only repeat it
_LASER_SAMPLES = Param("samples", int, 1, "Cycles samples per pixel for the images (with "
                       "pixel_filter 0.01 the laser frames are exact at 1; the room light's "
                       "ambient is noisy but the same in every frame)", min=1, max=4096)
_LASER_COMMON = tuple(_LASER_SAMPLES if p.name == "samples" else p for p in COMMON)

register_rig("laser_sheet", "one camera and a laser sheet (a point light emitting a thin plane) "
             "swept across the object, with desk and back-wall reference planes, and a flood "
             "frame (the laser without its sheet optics: the albedo under the stripe)",
             _LASER_COMMON + (
    Param("steps", int, 40, "sweep positions (one frame each)", min=1, max=5000),
    Param("sweep", str, "rotate", "rotate the sheet about the laser's vertical axis, or "
          "translate it along its normal", choices=("rotate", "translate")),
    Param("sweep_fraction", float, 1.1, "swept range as a fraction of the object's width",
          min=0.05, max=10.0),
    Param("sheet_width_px", float, 0.7, "Gaussian standard deviation of the sheet at the "
          "object, in camera pixels", min=0.05, max=20.0),
    Param("laser_angle_deg", float, 30.0, "angle between camera and laser seen from the object",
          min=2.0, max=80.0),
    Param("pixel_filter", float, 0.01, "Cycles pixel filter width for the laser frames "
          "(pixels): 0.01 samples each pixel at its centre, noise-free at 1 sample; Blender's "
          "default 1.5 (Blackman-Harris) integrates over the pixel but needs 16 or more samples "
          "and then the points lie 2.4x farther off (0.12 % of the diagonal against 0.05 % "
          "at the defaults)", min=0.01, max=10.0),
    Param("laser_strength", float, 1000.0, "laser (point light) power (W; only the sheet "
          "is lit)", min=0.0, max=1e9),
    Param("reference_planes", bool, True, "add a desk under and a wall behind the object (the "
          "calibrate mode needs them)"),
    Param("positions", int, 1, "turntable positions: the sweep is repeated with the object "
          "turned about the vertical axis through its centre by 360 / positions degrees each "
          "time; the laser method merges them into one cloud", min=1, max=72),
))

register_rig("shadow", "Bouguet-Perona desk scanner: one camera, a point lamp, a stick "
             "(invisible to the camera) whose shadow sweeps the object, desk and back wall",
             COMMON + (
    Param("steps", int, 100, "stick positions (one frame each)", min=2, max=5000),
    Param("lamp_radius", float, 0.01, "lamp radius as a fraction of its distance (soft shadow "
          "edge, needed for sub-frame interpolation)", min=0.0, max=0.2),
    Param("lamp_strength", float, 60.0, "lamp power (W)", min=0.0, max=1e7),
))

register_rig("tof", "a time-of-flight camera: one camera with a co-located emitter; the ranges "
             "come from the ground-truth depth and the method's noise model", COMMON + (
    Param("emitter_strength", float, 20.0, "co-located point emitter power (W)", min=0.0,
          max=1e7),
))

register_rig("spacetime", "two cameras and a projector between them showing T random patterns "
             "(spacetime stereo)", COMMON + (
    Param("patterns", int, 16, "random patterns (frames per camera)", min=1, max=1000),
    Param("block", int, 2, "pattern block size (projector pixels)", min=1, max=64),
    Param("baseline", float, 0.0, "camera baseline (metres); 0 = 1/5 of the camera distance",
          min=0.0, max=100.0),
    Param("projector_strength", float, 40.0, "projector power (W)", min=0.0, max=1e7),
))

register_rig("stereo_array", "N parallel cameras on a horizontal line with equal baselines, "
             "the first (leftmost) camera the reference with ground truth (multi-baseline "
             "stereo)", COMMON + (
    Param("cameras", int, 5, "number of cameras on the line", min=2, max=64),
    Param("baseline", float, 0.0, "distance between neighbouring cameras (metres); 0 = 1/16 "
          "of the camera distance", min=0.0, max=100.0),
))

# --- coverage rules (core/coverage.py) ---------------------------------------------------------
# What a method recovers of a surface point, by the viewpoints that see it unoccluded within an
# angle of its normal. Two-view and depth-map methods need the reference camera; active methods
# the emitter too; photometric stereo three lights; silhouettes only carve at rims.
register_coverage("stereo", {"min_views": 2, "reference": True, "max_angle_deg": 75.0})
register_coverage("stereo_array", {"min_views": 2, "reference": True, "max_angle_deg": 75.0})
register_coverage("ring", {"min_views": 3, "max_angle_deg": 60.0})
register_coverage("turntable", {"min_views": 3, "max_angle_deg": 60.0})
register_coverage("orbit", {"min_views": 2, "max_angle_deg": 60.0})
register_coverage("light_dome", {"min_views": 1, "reference": True, "min_emitters": 3,
                                 "max_angle_deg": 80.0})
register_coverage("helmholtz", {"min_views": 3, "reference": True, "max_angle_deg": 70.0})
for _kind in ("structured_light", "laser_sheet", "shadow", "tof"):
    register_coverage(_kind, {"min_views": 1, "reference": True, "min_emitters": 1,
                              "max_angle_deg": 80.0})
register_coverage("spacetime", {"min_views": 2, "reference": True, "min_emitters": 1,
                                "max_angle_deg": 75.0})
for _kind in ("ring", "turntable"):
    # the visual hull comes near the surface only where a silhouette carves beside it
    register_needs("visual_hull", _kind, coverage={"silhouette": True, "tolerance": 0.01})
    # the photo-consistency methods carve from the visual hull (use_silhouettes)
    register_needs("voxel_coloring", _kind, coverage={"min_views": "min_views",
                                                      "max_angle_deg": 70.0,
                                                      "from_hull": "use_silhouettes"})
    # Kutulakos-Seitz needs a few consistent cameras facing the voxel (README: the cup on
    # three rings, 66 % seen by 3 cameras within 60 deg, 57 % completeness)
    register_needs("space_carving", _kind, coverage={"min_views": 3,
                                                     "max_angle_deg": "max_view_angle_deg",
                                                     "from_hull": "use_silhouettes"})
    register_needs("pmvs", _kind, coverage={"min_views": "min_views",
                                            "max_angle_deg": "max_angle_deg"})
    register_needs("plane_sweep", _kind, coverage={"min_views": 2, "max_angle_deg": 60.0})
del _kind

# --- what a method needs of the rig that captures for it (registry.fit_rig) -------------------
# Two-view stereo at 160x120 leaves 90 % of a thin tube's points within 1.46 % of the
# diagonal, at 320x240 within 0.72 % (issue 20): the family's 1 % needs the finer pixels.
register_needs("*", "stereo", settings={"resolution_x": ("~", 320), "resolution_y": ("~", 240)},
               why="window matching needs the finer pixels on thin parts")
register_needs("example_based", "light_dome", settings={"reference_spheres": True},
               why="the sphere of the object's material gives the examples")
register_needs("chrome_sphere", "light_dome", settings={"reference_spheres": True},
               why="the chrome sphere calibrates the light directions")
# Volumetric and multi-view stereo methods on a concave object: one ring at 30 deg leaves the
# underside and the inside of a cup (core/coverage.py predicts 66 % for space carving on the
# cup); a ring at 60 deg sees into it, one at -30 deg under it (90 % predicted, 32 views).
_ALL_ROUND = {"rings": (">=", 2), "elevation_deg": ("~", -30.0),
              "second_elevation_deg": ("~", 60.0), "views": ("~", 16)}
_WHY_RINGS = "a ring below and one above see under the object and into its concavities"
for _method in ("visual_hull", "pmvs", "plane_sweep"):
    register_needs(_method, "ring", settings=_ALL_ROUND, why=_WHY_RINGS)
# pmvs on the zoo's pretzel with those rings: 1.11 % / 77 % at 160x120, 0.35 % / 100 % at
# 320x240 (bench_defaults): the 0.5 % needs the finer pixels
register_needs("pmvs", "ring", settings={"resolution_x": ("~", 320), "resolution_y": ("~", 240)},
               why="patches need the finer pixels for 0.5 %")
# space carving on the cup: 6 rings of 10 from -45 to 80 deg at 128x96 reach 1.06 % / 90.3 %
# (tests/blender/test_voxel_cup.py), three rings 5.2 % / 57 %
register_needs("space_carving", "ring", settings={
    "rings": (">=", 6), "elevation_deg": ("~", -45.0), "second_elevation_deg": ("~", 80.0),
    "views": ("~", 10), "resolution_x": ("~", 128), "resolution_y": ("~", 96)},
    why="six rings from -45 to 80 deg see every side of a concave object at 3 views within "
        "60 deg")
# voxel colouring orders voxels near to far: every camera above the object
register_needs("voxel_coloring", "ring", settings={"rings": (">=", 2),
                                                   "second_elevation_deg": ("~", 60.0),
                                                   "views": ("~", 16)},
               why="a second ring at 60 deg sees into concavities (cameras stay above the "
                   "object, as voxel colouring's near-to-far order needs)")
for _method in ("visual_hull", "space_carving", "voxel_coloring", "pmvs", "plane_sweep"):
    register_needs(_method, "turntable", settings={"second_ring": True,
                                                   "second_elevation_deg": ("~", 60.0)},
                   why="a second ring at 60 deg sees into concavities")
register_needs("space_carving", "turntable", limit=(
    "a turntable has two rings at most: on a cup-like object space carving stays short of "
    "1.5 % / 90 % (the deep cup: 3.7 % / 64 %); --rig ring fits six rings for it"))
del _method
register_needs("bundle_adjustment", "orbit", limit=(
    "on a thin tube (the zoo's knot) bundle adjustment converged to wrong poses both at the "
    "defaults (60 frames, 160x120: 156 deg mean rotation error, every frame placed) and at 24 "
    "frames of 200x150; metrics.json trust says when it happens"))
register_needs("example_based", "light_dome", limit=(
    "on the zoo's glossy blob example_based stays at 7.3 deg mean normal error (7.1 deg at "
    "320x240) against the 5 deg aimed at"))
register_needs("helmholtz", "helmholtz", limit=(
    "on the zoo's glossy blob helmholtz reached 42 deg mean normal error at the defaults "
    "(160x120, 3 pairs), far from the 5 deg aimed at; metrics.json trust flags such a result"))
