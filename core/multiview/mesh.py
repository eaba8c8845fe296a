"""Output helpers: a coloured marching-cubes mesh of a voxel grid."""

import numpy as np

from ..errors import InputError
from ..results import Mesh


def grid_mesh(grid, fill=True, smooth=0.5):
    """Marching-cubes surface of a :class:`core.results.VoxelGrid`, coloured.

    Parameters
    ----------
    grid : VoxelGrid
        Occupancy (X, Y, Z) bool, origin (3,) and voxel_size (metres), optional colours
        (X, Y, Z, 3).
    fill : bool
        Fill enclosed cavities first (a shell of coloured voxels, as voxel colouring returns,
        becomes a solid).
    smooth : float
        Gaussian blur of the occupancy before contouring (voxels, 0 = none); removes the
        staircase of a binary grid.

    Returns
    -------
    Mesh
        Vertices (N, 3) world metres, faces (M, 3), outward normals, and colours (N, 3) from
        the nearest coloured voxel.
    """
    from scipy import ndimage
    from scipy.spatial import cKDTree
    from skimage.measure import marching_cubes

    occ = np.asarray(grid.occupancy, bool)
    if not occ.any():
        raise InputError("the voxel grid is empty: there is no surface to mesh")
    if fill:
        occ = ndimage.binary_fill_holes(occ)
    vol = np.pad(occ, 2).astype(np.float32)
    if smooth > 0:
        blurred = ndimage.gaussian_filter(vol, float(smooth))
        # a lone voxel (or a one-voxel line) blurs below the 0.5 level: contour it unblurred
        vol = blurred if blurred.max() > 0.5 else vol
    verts, faces, normals, _ = marching_cubes(vol, level=0.5)
    vs = float(grid.voxel_size)
    verts = np.asarray(grid.origin, np.float64) + (verts.astype(np.float64) - 2.0) * vs
    normals = normals.astype(np.float64)  # outward for a solid (scikit-image's orientation)
    faces = faces.astype(np.int64)
    colors = None
    if grid.colors is not None:
        colored = np.asarray(grid.occupancy, bool) & (np.abs(grid.colors).sum(axis=3) > 0)
        if not colored.any():
            colored = np.asarray(grid.occupancy, bool)
        ijk = np.argwhere(colored)
        centres = np.asarray(grid.origin) + ijk * vs
        _, idx = cKDTree(centres).query(verts, workers=-1)
        colors = grid.colors[tuple(ijk[idx].T)].astype(np.float32)
    return Mesh(verts, faces, colors=colors, normals=normals)
