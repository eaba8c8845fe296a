"""addon/compat.py: one test per difference between the supported Blender versions.

The running Blender (the main venv's 5.2) exercises its own side of each difference for real;
the 4.5 side is exercised with what 4.5.18 has, as measured with its bpy wheel (the enum of
``file_format`` and the channel names of its multilayer EXR, recorded below), and for real by
``make test-compat`` (tests/compat/matrix.py), which runs the capture on 4.5.18.
"""

import os
import sys

import numpy as np
import pytest

import bpy

from scanlab.addon import compat
from scanlab.addon.capture import SceneState, _ground_truth, read_exr_layers
from scanlab.core.errors import ScanLabError

#: ImageFormatSettings.file_format items of bpy 4.5.18 (no media_type there).
FILE_FORMATS_4_5 = ("BMP", "IRIS", "PNG", "JPEG", "JPEG2000", "TARGA", "TARGA_RAW", "CINEON",
                    "DPX", "OPEN_EXR_MULTILAYER", "OPEN_EXR", "HDR", "TIFF", "WEBP", "FFMPEG")
#: The one part of a 4.5.18 multilayer EXR (no part name) with the ground-truth passes on.
CHANNELS_4_5 = ["ViewLayer.Combined.R", "ViewLayer.Combined.G", "ViewLayer.Combined.B",
                "ViewLayer.Combined.A", "ViewLayer.Depth.Z", "ViewLayer.IndexOB.X",
                "ViewLayer.Noisy Image.R", "ViewLayer.Noisy Image.G", "ViewLayer.Noisy Image.B",
                "ViewLayer.Noisy Image.A", "ViewLayer.Normal.X", "ViewLayer.Normal.Y",
                "ViewLayer.Normal.Z", "ViewLayer.Position.X", "ViewLayer.Position.Y",
                "ViewLayer.Position.Z"]
#: The parts of a 5.2.4 multilayer EXR: one per pass, named after it.
PARTS_5_2 = [("ViewLayer.Combined", ["ViewLayer.Combined.R", "ViewLayer.Combined.G",
                                     "ViewLayer.Combined.B", "ViewLayer.Combined.A"]),
             ("ViewLayer.Depth", ["ViewLayer.Depth.Z"]),
             ("ViewLayer.Position", ["ViewLayer.Position.X", "ViewLayer.Position.Y",
                                     "ViewLayer.Position.Z"]),
             ("ViewLayer.Normal", ["ViewLayer.Normal.X", "ViewLayer.Normal.Y",
                                   "ViewLayer.Normal.Z"]),
             ("ViewLayer.Object Index", ["ViewLayer.Object Index.X"])]


# --- image format settings --------------------------------------------------------------------
def test_use_exr_on_this_blender_writes_float_exr_and_puts_the_users_format_back():
    im = bpy.context.scene.render.image_settings
    if hasattr(im, "media_type"):
        im.media_type = "IMAGE"
    im.file_format, im.color_mode, im.color_depth = "JPEG", "RGB", "8"
    user = compat.image_format(im), im.color_mode, im.color_depth
    state = SceneState()
    compat.use_exr(state, im)
    assert compat.image_format(im)[1] == "OPEN_EXR" and im.color_depth == "32"
    compat.use_exr(state, im, multilayer=True)  # the ground truth after the images
    assert compat.image_format(im)[1] == "OPEN_EXR_MULTILAYER"
    assert im.color_mode == "RGBA" and im.color_depth == "32" and im.exr_codec == "ZIP"
    if hasattr(im, "media_type"):  # 5.x: JPEG is refused while the media type is multilayer
        assert im.media_type == "MULTI_LAYER_IMAGE"
    assert state.restore() == []
    assert (compat.image_format(im), im.color_mode, im.color_depth) == user


class ImageSettings45:
    """ImageFormatSettings as bpy 4.5.18 has it: no media_type, its own file_format items."""

    __slots__ = ("_file_format", "color_mode", "color_depth", "exr_codec")

    def __init__(self):
        self._file_format, self.color_mode, self.color_depth = "PNG", "RGBA", "8"
        self.exr_codec = "DWAA"

    @property
    def file_format(self):
        return self._file_format

    @file_format.setter
    def file_format(self, value):
        if value not in FILE_FORMATS_4_5:
            raise TypeError(f"enum {value!r} not found in {FILE_FORMATS_4_5}")
        self._file_format = value

    def as_pointer(self):
        return id(self)


def test_use_exr_without_media_type_sets_the_file_format_alone():
    im = ImageSettings45()
    state = SceneState()
    compat.use_exr(state, im, multilayer=True)  # setting media_type would raise AttributeError
    assert compat.image_format(im) == (None, "OPEN_EXR_MULTILAYER")
    assert (im.color_mode, im.color_depth, im.exr_codec) == ("RGBA", "32", "ZIP")
    compat.use_exr(state, im)
    assert compat.image_format(im) == (None, "OPEN_EXR")
    assert state.restore() == []
    assert (im.file_format, im.color_mode, im.color_depth, im.exr_codec) == \
        ("PNG", "RGBA", "8", "DWAA")


# --- multilayer EXR pass names ----------------------------------------------------------------
def _planes(channels, h=3, w=4):
    """(H, W, C) with channel c = c + 1 everywhere, so each value says which channel it was."""
    values = np.arange(1, len(channels) + 1, dtype=np.float32)
    return np.broadcast_to(values, (h, w, len(channels)))


def test_exr_passes_of_the_4_5_layout_one_part_with_every_channel():
    passes = compat.exr_passes([(None, CHANNELS_4_5, _planes(CHANNELS_4_5))])
    index = {name: i + 1.0 for i, name in enumerate(CHANNELS_4_5)}
    assert {"Combined", "Depth", "Normal", "Object Index", "Position"} <= set(passes)
    assert "IndexOB" not in passes
    for name, chans in (("Combined", "RGBA"), ("Depth", "Z"), ("Normal", "XYZ"),
                        ("Position", "XYZ")):
        want = [index[f"ViewLayer.{name}.{c}"] for c in chans]
        assert passes[name].shape == (3, 4, len(chans))
        np.testing.assert_array_equal(passes[name][0, 0], want)
    assert passes["Object Index"][0, 0, 0] == index["ViewLayer.IndexOB.X"]


def test_exr_passes_of_the_5_x_layout_one_part_per_pass_channels_in_file_order():
    # an EXR stores channels sorted by name; OpenImageIO may hand them over as A, B, G, R
    parts = []
    for part, channels in PARTS_5_2:
        channels = sorted(channels)
        parts.append((part, channels, _planes(channels) * 10 + len(parts)))
    passes = compat.exr_passes(parts)
    assert sorted(passes) == ["Combined", "Depth", "Normal", "Object Index", "Position"]
    # Combined stored A, B, G, R (values 1..4) comes back R, G, B, A
    np.testing.assert_array_equal(passes["Combined"][1, 2], [40, 30, 20, 10])
    np.testing.assert_array_equal(passes["Normal"][0, 0], [13, 23, 33])
    assert passes["Depth"].shape == (3, 4, 1) and passes["Depth"].dtype == np.float32


def test_exr_passes_of_a_single_layer_image():
    rgb = compat.exr_passes([(None, ["R", "G", "B"], _planes("RGB"))])
    assert list(rgb) == ["Combined"]
    np.testing.assert_array_equal(rgb["Combined"][0, 0], [1, 2, 3])


def test_ground_truth_names_the_pass_a_file_lacks():
    parts = [(None, CHANNELS_4_5[:4], _planes(CHANNELS_4_5[:4]))]
    with pytest.raises(ScanLabError, match="Depth") as err:
        _ground_truth(compat.exr_passes(parts), 1)
    assert "\n" not in str(err.value) and "Combined" in str(err.value)


def test_multilayer_render_of_this_blender_has_every_ground_truth_pass(tmp_path, empty_scene,
                                                                        fast_render):
    scene = empty_scene
    fast_render(scene, samples=1)
    bpy.ops.mesh.primitive_plane_add(size=2.0, rotation=(np.pi / 2, 0, 0))  # faces -y
    bpy.context.object.pass_index = 1
    bpy.ops.object.camera_add(location=(0, -5, 0), rotation=(np.pi / 2, 0, 0))
    scene.camera = bpy.context.object
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    scene.render.film_transparent = True
    for p in ("use_pass_z", "use_pass_normal", "use_pass_object_index", "use_pass_position"):
        setattr(bpy.context.view_layer, p, True)
    state = SceneState()
    compat.use_exr(state, scene.render.image_settings, multilayer=True)
    scene.render.filepath = str(tmp_path / "gt.exr")
    bpy.ops.render.render(write_still=True)
    layers = read_exr_layers(str(tmp_path / "gt.exr"))
    state.restore()
    assert {"Combined", "Depth", "Normal", "Object Index", "Position"} <= set(layers)
    depth, normals, mask = _ground_truth(layers, 1)
    # a 2 m square facing the camera 5 m away: 18 of 32 columns, planar depth 5, normal -y
    # (measured: 18 columns, depth exact, normals within 4e-8)
    assert mask[12, 16] and not mask[0, 0] and np.isnan(depth[0, 0])
    assert 16 <= mask[12].sum() <= 20
    np.testing.assert_allclose(depth[mask], 5.0, atol=1e-4)
    np.testing.assert_allclose(normals[mask], np.broadcast_to([0, -1, 0], normals[mask].shape),
                               atol=1e-4)


# --- OpenImageIO ------------------------------------------------------------------------------
def test_openimageio_is_found_in_blenders_own_python_when_not_on_sys_path(monkeypatch):
    sites = compat.python_site_packages()
    assert sites, bpy.utils.system_resource("PYTHON")
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in sites])
    monkeypatch.delitem(sys.modules, "OpenImageIO", raising=False)
    oiio = compat.openimageio()
    assert hasattr(oiio, "ImageInput")
    assert any(p in sys.path for p in sites)


def test_a_blender_without_openimageio_gets_one_line_naming_it(monkeypatch, tmp_path):
    # as the 4.2.23 wheel: its own site-packages has no OpenImageIO
    monkeypatch.setitem(sys.modules, "OpenImageIO", None)  # "import OpenImageIO" raises
    monkeypatch.setattr(compat, "python_site_packages", lambda: [str(tmp_path)])
    with pytest.raises(ScanLabError, match="no OpenImageIO") as err:
        compat.openimageio()
    assert "\n" not in str(err.value) and bpy.app.version_string in str(err.value)
    assert os.fspath(tmp_path) in str(err.value)


# --- node trees -------------------------------------------------------------------------------
def test_node_tree_of_new_materials_worlds_and_lights_without_deprecation_warnings():
    import warnings
    blocks = (bpy.data.materials.new("compat m"), bpy.data.worlds.new("compat w"),
              bpy.data.lights.new("compat l", "POINT"))
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            trees = [compat.node_tree(b) for b in blocks]
        assert all(t is not None and t == b.node_tree for t, b in zip(trees, blocks))
        assert [w for w in caught if "use_nodes" in str(w.message)] == []  # 5.x deprecates it
    finally:
        bpy.data.materials.remove(blocks[0])
        bpy.data.worlds.remove(blocks[1])
        bpy.data.lights.remove(blocks[2])


class Material45:
    """A new material as bpy 4.5.18 has it: use_nodes False, no node tree until it is set."""

    def __init__(self):
        self.node_tree, self._use_nodes = None, False

    @property
    def use_nodes(self):
        return self._use_nodes

    @use_nodes.setter
    def use_nodes(self, value):
        self._use_nodes = value
        self.node_tree = self.node_tree or object()


def test_node_tree_switches_nodes_on_where_a_new_block_has_none():
    mat = Material45()
    tree = compat.node_tree(mat)
    assert tree is not None and mat.use_nodes
    assert compat.node_tree(mat) is tree  # the same tree the second time


# --- one place ------------------------------------------------------------------------------------
def test_version_differences_are_handled_only_in_compat():
    """What differs between versions is looked at in addon/compat.py alone."""
    import pathlib
    import re
    root = pathlib.Path(__file__).resolve().parents[2]
    pattern = re.compile(r"\.media_type\b|\buse_nodes\b|bpy\.app\.version\b(?!_string)|"
                         r"^\s*(import|from) OpenImageIO|system_resource\(\"PYTHON\"\)")
    found = []
    for folder in ("addon", "operators", "jobs", "core"):
        for path in sorted((root / folder).rglob("*.py")):
            if path.name == "compat.py" and path.parent.name == "addon":
                continue
            for i, line in enumerate(path.read_text().splitlines(), 1):
                if pattern.search(line):
                    found.append(f"{path.relative_to(root)}:{i}: {line.strip()}")
    assert found == [], "\n".join(found)
