"""Depth maps -> a mesh without triangles across depth jumps."""

from ...core import results as R
from .objects import _object, mesh_from_arrays


def _capture_colors(result, capture):
    """Colours of the reference image for a depth map without colours, when sizes match."""
    if capture is None or result.colors is not None:
        return result.colors
    try:
        frames = capture.frames_of(result.camera.name)
        if frames:
            img = capture.image(frames[0])
            if img.shape[:2] == result.depth.shape:
                return img
    except Exception:  # noqa: BLE001 - colours are optional; the geometry still imports
        return None
    return None


def _import_depth(result, name, collection, meta, capture, texture):
    """A mesh of the depth map without triangles across depth jumps, coloured by the capture's
    reference image when the result has no colours."""
    colors = _capture_colors(result, capture)
    if colors is not None and colors is not result.colors:
        result = R.DepthMap(result.depth, result.camera, result.disparity, colors,
                            result.mask, result.extras)
    m = result.to_mesh()
    return _object(name, mesh_from_arrays(name, m.vertices, m.faces, m.colors), collection, meta)
