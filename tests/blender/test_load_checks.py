"""Objects a capture cannot use are refused at load time, degraded ones get a warning (issue 17):
before, an all-degenerate mesh failed deep in the capture ("probabilities contain NaN"), NaN
vertices and a missing glTF texture were dropped without a word, and an absolute glTF buffer
URI was read (a missing one gave Blender's 40-line traceback)."""

import base64
import json
import struct
import warnings

import pytest

from scanlab.core.errors import FileFormatError, InputError, ScanLabWarning


def _load(path):
    from scanlab.addon.scene import load_object, reset_scene
    reset_scene()
    return load_object(str(path))


def test_a_mesh_of_degenerate_triangles_is_refused(tmp_path):
    path = tmp_path / "flat.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n")
    with pytest.raises(InputError, match="no triangle of positive area"):
        _load(path)


def test_nan_vertices_in_an_obj_give_a_warning(tmp_path):
    path = tmp_path / "nan.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 0\nv 0 0 1\nf 1 2 3\nf 1 2 5\nf 1 4 5\n")
    with pytest.warns(ScanLabWarning, match="1 vertex line"):
        obj = _load(path)
    assert len(obj.data.polygons) >= 1  # the finite part is imported


def _triangle_gltf(path, buffer_uri=None, image_uri=None):
    data = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0) + struct.pack("<6f", 0, 0, 1, 0, 0, 1)
    uri = buffer_uri or "data:application/octet-stream;base64," + base64.b64encode(data).decode()
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1},
                                       "material": 0}]}],
           "buffers": [{"uri": uri, "byteLength": len(data)}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                           {"buffer": 0, "byteOffset": 36, "byteLength": 24}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                          "min": [0, 0, 0], "max": [1, 1, 0]},
                         {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC2"}],
           "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
           "textures": [{"source": 0}], "images": [{"uri": image_uri or "tex.png"}]}
    path.write_text(json.dumps(doc))
    return path


def test_a_gltf_with_an_absolute_buffer_uri_is_refused(tmp_path):
    outside = tmp_path / "elsewhere.bin"
    outside.write_bytes(b"\0" * 60)
    (tmp_path / "in").mkdir()
    path = _triangle_gltf(tmp_path / "in" / "abs.gltf", buffer_uri=str(outside))
    with pytest.raises(FileFormatError, match="absolute"):
        _load(path)
    path = _triangle_gltf(tmp_path / "in" / "missing.gltf", buffer_uri="gone.bin")
    with pytest.raises(FileFormatError, match="does not exist"):
        _load(path)


def test_a_gltf_with_a_missing_texture_gives_a_warning(tmp_path):
    path = _triangle_gltf(tmp_path / "notex.gltf")
    with pytest.warns(ScanLabWarning, match="texture image .*tex.png does not exist"):
        obj = _load(path)
    assert len(obj.data.vertices) == 3


def test_a_clean_gltf_loads_without_warning(tmp_path):
    from scanlab.core.io.images import write_png
    import numpy as np
    write_png(tmp_path / "tex.png", np.full((4, 4), 0.5, np.float32))
    path = _triangle_gltf(tmp_path / "ok.gltf")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScanLabWarning)
        obj = _load(path)
    assert len(obj.data.vertices) == 3
