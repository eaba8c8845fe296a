"""Structure from motion: feature tracking, factorization, bundle adjustment.

Steps, one module each: ``tracking`` (Shi-Tomasi corners + pyramidal KLT with a
forward-backward check), ``matching`` (SIFT re-identification joining and verifying the tracks
by the epipolar geometry), ``factorization`` (Tomasi-Kanade with metric constraints and missing
data; Sturm-Triggs projective factorization), ``incremental`` (essential matrix, PnP,
triangulation), ``bundle`` (Levenberg-Marquardt with the Schur complement in numba),
``geometry`` (rotations, triangulation, Umeyama alignment), ``colmap`` (text model export).
Importing the package registers the methods ``factorization`` and ``bundle_adjustment`` for the
``orbit`` rig.
"""

from ..registry import Method, Param, register
from .methods import run_bundle_adjustment, run_factorization

_TRACKING = (
    Param("max_corners", int, 800, "largest number of live tracks (Shi-Tomasi corners)",
          min=8, max=20000),
    Param("quality", float, 0.005, "corner quality level (fraction of the strongest corner)",
          min=1e-5, max=0.5),
    Param("fb_max_px", float, 0.7, "forward-backward check: a track dies when tracking it back "
          "misses its start by more than this (pixels)", min=0.01, max=20.0),
    Param("min_track_length", int, 3, "tracks seen in fewer frames are dropped", min=2,
          max=1000),
    Param("presmooth_px", float, 1.0, "Gaussian blur of the frames before tracking (pixels; "
          "removes render noise and aliasing of fine texture); 0 = none", min=0.0, max=10.0),
    Param("reidentify", bool, True, "join, verify and extend the KLT tracks by SIFT matching "
          "between near frames and key frames all around the sequence, checked by the "
          "epipolar geometry (RANSAC); needed when the frames are far apart (large steps)"),
    Param("features", int, 0, "SIFT keypoints per image for the re-identification; 0 = "
          "max(600, pixels / 200): about 3800 in a 1008 x 756 photograph", min=0, max=100000),
    Param("focal_px", float, 0.0, "focal length guess (pixels) when the rig's intrinsics are "
          "not known; 0 = 1.2 x the larger image side", min=0.0, max=1e6),
)

register(Method(
    name="factorization", family="sfm", rigs=("orbit",), result="cameras",
    params=_TRACKING + (
        Param("camera_model", str, "auto", "affine: Tomasi-Kanade with the metric upgrade "
              "(orthographic or distant cameras); perspective: Sturm-Triggs iterated "
              "projective depths on the largest complete block, upgraded with the intrinsics, "
              "then resection and intersection; auto: affine on the orthographic rig, "
              "perspective otherwise", choices=("auto", "affine", "perspective")),
    ),
    run=run_factorization, label="Factorization (Tomasi-Kanade / Sturm-Triggs)",
    summary="KLT tracks, affine factorization of the measurement matrix (rank-3 SVD) with the "
            "metric upgrade from the orthonormality of the camera rows; missing data by the "
            "largest complete block, then resection and intersection"))

register(Method(
    name="bundle_adjustment", family="sfm", rigs=("orbit",), result="cameras",
    params=_TRACKING + (
        Param("init", str, "incremental", "start from an incremental two-view reconstruction "
              "(essential matrix, PnP, triangulation), from the affine factorization, or from "
              "the Sturm-Triggs perspective factorization",
              choices=("incremental", "factorization", "sturm_triggs")),
        Param("refine_focal", bool, False, "also estimate the focal length (always on when the "
              "rig's intrinsics are not known)"),
        Param("refine_distortion", bool, False, "also estimate radial distortion k1, k2"),
        Param("huber_px", float, 1.0, "Huber loss threshold on the reprojection error "
              "(pixels); 0 = plain least squares", min=0.0, max=100.0),
        Param("max_iterations", int, 50, "Levenberg-Marquardt iterations", min=1, max=1000),
    ),
    run=run_bundle_adjustment, label="Bundle adjustment",
    summary="KLT tracks, incremental or factorization start, Levenberg-Marquardt over cameras "
            "and points with the Schur complement over the points and a Huber loss"))
