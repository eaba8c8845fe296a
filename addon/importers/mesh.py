"""Meshes -> smooth-shaded objects with UVs, per-vertex scalars and a baked texture."""

import os

import numpy as np

from ...core.errors import InputError
from ..materials import texture_material
from .objects import _object, _set_uvs, import_image, mesh_from_arrays


#: Per-vertex scalars of fused meshes stored as float point attributes for inspection: the
#: TSDF's accumulated weight (its certainty) and the Poisson sampling density.
MESH_SCALARS = ("weight", "density")


def _mesh_object(result, name, collection, meta, texture=None):
    """A mesh result as an object: smooth shaded, ``s``/``t`` attributes as the UV map,
    ``weight``/``density`` as point attributes, the baked ``texture`` on a material."""
    me = mesh_from_arrays(name, result.vertices, result.faces, result.colors, result.normals)
    attrs = result.attributes or {}
    n = len(me.vertices)
    if "s" in attrs and "t" in attrs and len(me.loops):
        st = np.stack([np.asarray(attrs["s"]), np.asarray(attrs["t"])], axis=1)
        _set_uvs(me, st[np.asarray(result.faces, np.int64).ravel()])  # loops follow the faces
    for key in MESH_SCALARS:
        if key in attrs and np.shape(attrs[key]) == (n,):
            attr = me.attributes.new(key, "FLOAT", "POINT")
            attr.data.foreach_set("value", np.nan_to_num(np.asarray(attrs[key], np.float32)))
    if len(me.polygons):
        me.shade_smooth()
    if texture is not None:
        if not me.uv_layers:
            raise InputError(f"{name}: a texture needs texture coordinates (s, t) on the mesh")
        image = import_image(texture, f"{name} texture", is_data=False)
        image.pack()  # generated images are not saved with the .blend otherwise
        me.materials[0] = texture_material(f"{name} texture", image)
        meta = dict(meta, texture_image=image.name)
    return _object(name, me, collection, meta)


def _import_mesh(result, name, collection, meta, capture, texture):
    return _mesh_object(result, name, collection, meta, texture)


def _texture_beside(path):
    """The linear colour of ``<stem>_texture.png`` next to a mesh file (as
    :func:`core.surface.write_textured` names it), or None."""
    from ...core.io.images import read_image, srgb_to_linear
    png = os.path.splitext(os.fspath(path))[0] + "_texture.png"
    if not os.path.isfile(png):
        return None
    img = read_image(png)
    return srgb_to_linear(img if img.ndim == 3 else np.repeat(img[:, :, None], 3, axis=2))[..., :3]
