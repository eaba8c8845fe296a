"""Normal maps -> their images, a relief mesh of the integrated depth, a plane facing the camera."""

import json

import numpy as np

from ...core import results as R
from ...core.errors import InputError
from ..materials import normal_map_material
from .objects import (RESULTS_COLLECTION, _object, _set_uvs, import_image, import_normal_image,
                      mesh_from_arrays)


def normal_map_images(result, name):
    """The images of a :class:`~scanlab.core.results.NormalMap`, packed into the .blend.

    Returns
    -------
    dict of str -> bpy.types.Image
        ``normal``: world normals as ``0.5 + 0.5 n`` (Non-Color, black outside the object);
        ``tangent_normal``: the tangent space of the image plane
        (:func:`core.photometric.normal_maps.tangent_space_normals`, flat outside), for a plane
        facing the camera (:func:`import_normal_plane`) or any UV-mapped surface whose tangent
        frame follows image right / up; ``albedo`` (linear colour) when the result has one.
        Rows are stored bottom-up, so UV (0, 0) is the image's bottom-left corner.
    """
    from ...core.photometric.normal_maps import encode_normals, tangent_space_normals
    images = {"normal": import_normal_image(result.normals, f"{name} normals", result.mask)}
    ts = tangent_space_normals(result.normals, result.camera, result.mask)
    images["tangent_normal"] = import_image(encode_normals(ts), f"{name} tangent normals")
    if result.albedo is not None:
        images["albedo"] = import_image(result.albedo, f"{name} albedo", is_data=False)
    for img in images.values():
        img.pack()  # generated images are not saved with the .blend otherwise
    return images


def _relief_object(result, name, images, collection, meta):
    """The integrated depth as a mesh with a UV per pixel centre and the normal-map material."""
    dm = R.DepthMap(result.depth, result.camera, mask=result.mask,
                    colors=0.5 + 0.5 * np.nan_to_num(result.normals))
    m = dm.to_mesh()
    me = mesh_from_arrays(name, m.vertices, m.faces, m.colors)
    h, w = result.depth.shape
    rows, cols = np.nonzero(dm.valid())  # the vertex order of DepthMap.to_mesh
    uv = np.stack([(cols + 0.5) / w, 1.0 - (rows + 0.5) / h], axis=1)
    if len(m.faces):
        _set_uvs(me, uv[np.asarray(m.faces).ravel()])
    me.materials[0] = normal_map_material(f"{name} normal map", images["normal"],
                                          images.get("albedo"), space="OBJECT")
    return _object(name, me, collection, meta)


def import_normal_plane(result, name, collection=RESULTS_COLLECTION, distance=None):
    """A plane facing the result's camera that shades like the relief: the tangent-space map.

    The plane spans the camera's image at ``distance`` (default: the median depth of the
    result, else 1 m) along the optical axis, so seen from the camera it covers the image
    exactly; its UVs run along image right and up, the tangent frame
    :func:`core.photometric.normal_maps.tangent_space_normals` encodes. Copy its material
    (or the ``tangent_normal`` image with a Normal Map node in Tangent space) onto any
    UV-mapped surface.

    Returns
    -------
    bpy.types.Object
        A 4-vertex mesh in world coordinates with the material
        ``<name> tangent normal map``.
    """
    from ...core.photometric.normal_maps import camera_plane_frame
    cam = result.camera
    if distance is None:
        ok = np.isfinite(result.depth) if result.depth is not None else None
        distance = float(np.median(result.depth[ok])) if ok is not None and ok.any() else 1.0
    if not distance > 0:
        raise InputError(f"the plane distance must be positive, got {distance}")
    images = normal_map_images(result, name)
    w, h = cam.width, cam.height
    corners = np.array([[-0.5, h - 0.5], [w - 0.5, h - 0.5], [w - 0.5, -0.5], [-0.5, -0.5]])
    o, d = cam.pixel_rays(corners)
    axis = np.asarray(cam.R, np.float64)[2]
    verts = o + d * (distance / (d @ axis))[:, None]  # on the plane at camera z = distance
    me = mesh_from_arrays(name, verts, np.array([[0, 1, 2], [0, 2, 3]]))
    _set_uvs(me, np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]]))
    me.materials[0] = normal_map_material(f"{name} tangent normal map",
                                          images["tangent_normal"], images.get("albedo"),
                                          space="TANGENT")
    obj = _object(name, me, collection, {"scanlab_result": "normal_plane",
                                         **{f"{k}_image": i.name for k, i in images.items()}})
    frame = camera_plane_frame(cam)
    obj["scanlab_tangent_frame"] = json.dumps(frame.tolist())
    return obj


def _import_normals(result, name, collection, meta, capture, texture):
    """A relief mesh of the integrated depth with the normal-map material, or an empty mesh
    holding the images' names when there is no depth."""
    images = normal_map_images(result, name)
    meta.update({f"{k}_image": img.name for k, img in images.items()})
    if result.depth is not None:
        return _relief_object(result, name, images, collection, meta)
    valid = np.ones(result.normals.shape[:2], bool) if result.mask is None else result.mask
    obj = _object(name, mesh_from_arrays(name, np.zeros((0, 3))), collection, meta)
    obj["scanlab_pixels"] = int(valid.sum())
    return obj
