"""Volumetric multi-view methods (model-centric): silhouettes, voxel colouring, space carving.

Importing this package registers ``visual_hull``, ``voxel_coloring`` and ``space_carving``.
Each returns a :class:`core.results.VoxelGrid` (occupancy, origin, voxel size, colours on the
surface voxels); with ``mesh=true`` its ``extras["mesh"]`` holds the coloured marching-cubes
:class:`core.results.Mesh` as well.
"""

from ..registry import Method, Param, register
from .carving import carve_space, space_carving
from .coloring import color_voxels, voxel_coloring
from .grid import grid_from_bounds
from .mesh import grid_mesh
from .silhouette import carve_silhouettes, visual_hull
from .views import SILHOUETTE_SOURCES, load_views
from .visibility import colored_grid, surface_colors
from . import multibaseline  # noqa: F401,E402 - registers multibaseline
from . import plane_sweep  # noqa: F401,E402 - registers plane_sweep
from . import pmvs  # noqa: F401,E402 - registers pmvs

RIGS = ("turntable", "ring")

_GRID = (
    Param("resolution", int, 128, "voxels along the longest side of the object's bounds "
          "(memory grows with its cube)", min=8, max=1024),
    Param("margin", float, 0.05, "space added around the object bounds on each side, as a "
          "fraction of their longest side", min=0.0, max=1.0),
    Param("silhouette", str, "auto", "where the silhouettes come from: the capture's object "
          "masks, a mask image per frame, or a threshold against a plain background",
          choices=SILHOUETTE_SOURCES),
    Param("background_threshold", float, 0.1, "with silhouette=background: smallest colour "
          "difference to the background (median of the image border) that counts as object",
          min=0.0, max=10.0),
    Param("mesh", bool, False, "also build a coloured marching-cubes mesh (extras['mesh'])"),
)

def _photo(threshold, min_views, sub_points=0, trim=0.25):
    return (
        Param("threshold", float, threshold, "photo-consistency: largest standard deviation "
              "over the cameras of a voxel's colour for it to stay, as a fraction of its mean "
              "brightness (with relative=false: in linear radiance)", min=0.0, max=10.0),
        Param("min_views", int, min_views, "cameras that must see a voxel before its colours "
              "are judged (more resist carving on thin evidence)", min=1, max=1000),
        Param("use_silhouettes", bool, True, "also reject voxels that project outside a "
              "silhouette (and ignore background pixels)"),
        Param("best_match", bool, True, "with sub_points=0: judge each camera by its "
              "footprint pixel closest to the common colour (tolerates where in a voxel the "
              "surface passes)"),
        Param("shading_invariant", bool, False, "compare brightness-normalised colours "
              "(robust at edges between differently lit faces, and to lights that turn with "
              "a turntable)"),
        Param("relative", bool, True, "threshold as a fraction of the voxel's brightness "
              "(one threshold for lit faces and shadows, whatever the exposure)"),
        Param("trim", float, trim, "share of a voxel's cameras left out of its colour test as "
              "outliers, the farthest from the mean first (mixed pixels, grazing views, render "
              "noise)", min=0.0, max=0.75),
        Param("max_shading_ratio", float, 3.0, "with shading_invariant: a voxel whose "
              "brightness differs between cameras by more than this factor is inconsistent "
              "anyway (so textures of one hue still carve; 0 = off)", min=0.0, max=100.0),
        Param("sub_points", int, sub_points, "judge a voxel at sub_points^3 points spread "
              "through it (bilinear samples, every camera at the same point) and keep the "
              "most consistent; 0 = each camera's footprint pixels (best_match)",
              min=0, max=5),
    )


register(Method(
    name="visual_hull", family="multiview", rigs=RIGS, result="voxels", label="Visual hull",
    summary="silhouette carving: the voxels whose projection lies inside every silhouette "
            "(coarse-to-fine blocks); concavities stay filled",
    params=_GRID + (
        Param("conservative", bool, True, "keep voxels whose projected cube touches every "
              "silhouette (contains the object); off: the voxel centre must project inside"),
        Param("dilate", float, 0.0, "grow every silhouette test by this many pixels "
              "(tolerance to calibration and mask errors)", min=0.0, max=64.0),
        Param("colors", bool, True, "colour the surface voxels from the cameras that see them"),
    ),
    run=visual_hull))

register(Method(
    name="voxel_coloring", family="multiview", rigs=RIGS, result="voxels",
    label="Voxel coloring",
    summary="Seitz-Dyer voxel colouring: one near-to-far sweep in layers of distance from the "
            "cameras' convex hull, occlusion bitmaps, colour-variance test; cameras must all "
            "lie on one side of the object (e.g. a ring above it)",
    params=_GRID + _photo(0.08, 2, 3),
    run=voxel_coloring))

register(Method(
    name="space_carving", family="multiview", rigs=RIGS, result="voxels", label="Space carving",
    summary="Kutulakos-Seitz space carving by multi-pass plane sweeps in the six principal "
            "directions from the visual hull, each pass closed by a check with every camera "
            "that sees a voxel: the photo hull; cameras anywhere",
    params=_GRID + _photo(0.065, 5, 3, 0.4) + (
        Param("max_passes", int, 20, "passes of six sweeps at most (stops earlier when a pass "
              "carves nothing)", min=1, max=100),
        Param("min_angle_deg", float, 10.0, "a camera judges a sweep plane only once it lies "
              "this far behind it, seen from the grid centre (degrees)", min=0.0, max=60.0),
        Param("dilate", float, 0.0, "grow the silhouette tests of the starting visual hull by "
              "this many pixels", min=0.0, max=64.0),
        Param("max_view_angle_deg", float, 60.0, "consult only the cameras within this angle "
              "of the carved model's outward normal at a voxel (grazing views see other "
              "surface points than the voxel stands for; 180 = every camera)",
              min=10.0, max=180.0),
        Param("combined", bool, True, "after the six sweeps of each pass, judge every surface "
              "voxel with all the cameras that see it (visibility from z-buffers of the "
              "current shape), as Kutulakos and Seitz's combined check"),
    ),
    run=space_carving))

__all__ = ["visual_hull", "voxel_coloring", "space_carving", "carve_silhouettes",
           "color_voxels", "carve_space", "grid_mesh", "grid_from_bounds", "load_views",
           "colored_grid", "surface_colors"]
