"""The surface family's entries in :mod:`core.registry`: the fusion steps ``tsdf`` and
``poisson`` (``scan --fuse``, ``reconstruct --fuse``, the operator's Fuse, ``scanlab mesh``)
and the ``merge`` step (``scanlab merge``, its parameters declared in :mod:`.merge`).

Their parameters are listed once, here: the command line checks ``--fuse-set`` and
``mesh --set`` against them, the operator describes its Fusion parameters from them and
``scanlab methods --markdown`` (docs/methods.md) prints them. The defaults are those of the
core functions (:func:`.tsdf.tsdf_fuse`, :func:`.poisson.poisson_reconstruct`); scans and
reconstructions use smaller grids (``job_defaults``) so that the UV atlas stays quick.
"""

from ..registry import Param, Step, register_step
from .merge import MERGE_PARAMS

TSDF = register_step(Step("tsdf", "fusion", (
    Param("resolution", int, 256, "voxels along the longest side of the fused box (when "
          "voxel_size is not given)", 8, 2048),
    Param("voxel_size", float, None, "voxel edge (metres); default from resolution", 0.0),
    Param("truncation", float, None, "truncation distance mu (metres); default 4 voxels", 0.0),
), "volumetric fusion of signed distances (Curless and Levoy): a watertight mesh",
    job_defaults=(("resolution", 128),)))

POISSON = register_step(Step("poisson", "fusion", (
    Param("depth", int, 8, "grid of 2^depth cells per side (8 = 256^3, as Open3D's depth)", 4,
          10),
    Param("screening", float, 1.0, "weight of the screening term (0 = unscreened); larger "
          "follows the points more closely, their noise too", 0.0),
    Param("trim", float, 0.0, "drop vertices whose sampling density is below trim times the "
          "median (0 keeps the surface watertight; 0.1 - 0.5 opens surface closed over holes)",
          0.0),
), "screened Poisson reconstruction of oriented points: a watertight mesh",
    job_defaults=(("depth", 7),)))

MERGE = register_step(Step("merge", "registration", MERGE_PARAMS,
                           "scans of unknown pose into one mesh: coarse registration, ICP of "
                           "every overlapping pair, global relaxation, volumetric merge"))
