"""Surfaces: the range-processing pipeline of the lecture (align, merge, mesh) and a textured
asset at the end.

One module per step:

- :mod:`.icp` -- :func:`icp` (point-to-point / point-to-plane, trimmed and robust,
  coarse to fine) and :func:`align_pairs_global` (relaxation over all overlapping pairs);
- :mod:`.tsdf` -- :func:`tsdf_fuse`, volumetric fusion of depth maps after Curless and Levoy,
  and :func:`tsdf_from_points` for oriented points;
- :mod:`.poisson` -- :func:`poisson_reconstruct`, screened Poisson reconstruction on a dense
  grid (multigrid-preconditioned conjugate gradients in numba);
- :mod:`.clean` -- :func:`clean_mesh` (small components removed, holes reported),
  :func:`boundary_loops`;
- :mod:`.texture` -- :func:`uv_atlas` (xatlas), :func:`bake_texture` (z-buffer visibility,
  view-angle weights, seam padding), :func:`render_textured`;
- :mod:`.fuse` -- :func:`fuse` (``scan --fuse``), :func:`fuse_scans` (the fused / textured
  model of scans with its accuracy), :func:`align_files` (``scanlab align``),
  :func:`mesh_file` (``scanlab mesh``).

These are steps applied to results, not capture methods: :mod:`.methods` registers the two
fusion methods as :class:`core.registry.Step` entries with their parameters.
"""

from ._common import estimate_normals, signed_volume, vertex_normals
from .clean import CleanReport, boundary_loops, clean_mesh, face_components
from .fuse import (FUSE_METHODS, align_files, colour_views, fuse, fuse_scans, mesh_file,
                   surface_mesh)
from .icp import Alignment, GlobalAlignment, align_pairs_global, icp
from .poisson import poisson_reconstruct
from .texture import (bake_texture, rasterize, render_textured, sample_texture, uv_atlas,
                      write_textured)
from .tsdf import extract_mesh, tsdf_from_points, tsdf_fuse
from . import methods  # noqa: F401,E402 - registers the fusion steps

__all__ = [
    "icp", "align_pairs_global", "Alignment", "GlobalAlignment",
    "tsdf_fuse", "tsdf_from_points", "extract_mesh",
    "poisson_reconstruct",
    "clean_mesh", "boundary_loops", "face_components", "CleanReport",
    "uv_atlas", "bake_texture", "render_textured", "rasterize", "sample_texture",
    "write_textured",
    "fuse", "fuse_scans", "colour_views", "surface_mesh", "align_files", "mesh_file",
    "FUSE_METHODS",
    "estimate_normals", "vertex_normals", "signed_volume",
]
