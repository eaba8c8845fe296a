"""reset_scene, load_object (mesh files with Blender's importers, .blend, assets), assets."""

import numpy as np
import pytest

import bpy

from scanlab.addon import assets
from scanlab.addon.scene import load_object, reset_scene
from scanlab.core.errors import ScanLabError

TRI_OBJ = "v 0 0 0\nv 1 0 0\nv 0 2 3\nf 1 2 3\n"


def test_reset_scene_is_empty_cycles():
    scene = reset_scene()
    assert len(bpy.data.objects) == 0
    assert scene.render.engine == "CYCLES" and scene.cycles.device == "CPU"
    assert scene.world is not None


@pytest.mark.parametrize("name", assets.ASSETS)
def test_assets(empty_scene, name):
    obj = load_object(name)
    assert obj.type == "MESH" and obj.pass_index == assets.OBJECT_PASS_INDEX
    assert obj.active_material is not None
    others = [o for o in bpy.data.objects if o != obj]
    assert all(o.pass_index != obj.pass_index for o in others)
    assert (name == "demo") == any(o.name.startswith("Ground") for o in others)


def test_cup_is_closed_and_outward(empty_scene):
    obj = assets.build_asset("cup")
    me = obj.data
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3).astype(float)
    me.calc_loop_triangles()
    tri = np.empty(len(me.loop_triangles) * 3, np.int32)
    me.loop_triangles.foreach_get("vertices", tri)
    a, b, c = (co[tri.reshape(-1, 3)[:, i]] for i in range(3))
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    assert volume > 0.05  # a solid shell, outward faces
    # a real concavity: the floor inside is far below the rim
    inner = co[np.hypot(co[:, 0], co[:, 1]) < 0.2]
    assert inner[:, 2].min() < 0.15 and co[:, 2].max() > 0.6
    edges = {}
    for t in tri.reshape(-1, 3):
        for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            k = tuple(sorted(e))
            edges[k] = edges.get(k, 0) + 1
    assert set(edges.values()) == {2}  # watertight


def test_obj_default_axes(empty_scene, tmp_path):
    path = tmp_path / "tri.obj"
    path.write_text(TRI_OBJ)
    obj = load_object(str(path))
    co = np.array([obj.matrix_world @ v.co for v in obj.data.vertices])
    # OBJ is Y-up: file (x, y, z) -> Blender (x, -z, y)
    np.testing.assert_allclose(co[np.argmax(np.abs(co).sum(1))], [0, -3, 2], atol=1e-6)


def test_stl_ply_gltf_and_blend(empty_scene, tmp_path):
    src = assets.build_asset("sphere")
    bpy.ops.object.select_all(action="DESELECT")
    src.select_set(True)
    bpy.context.view_layer.objects.active = src
    bpy.ops.wm.stl_export(filepath=str(tmp_path / "s.stl"), export_selected_objects=True)
    bpy.ops.wm.ply_export(filepath=str(tmp_path / "s.ply"), export_selected_objects=True)
    bpy.ops.export_scene.gltf(filepath=str(tmp_path / "s.glb"), use_selection=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "s.blend"), copy=True)
    reset_scene()
    for ext in ("stl", "ply", "glb"):
        obj = load_object(str(tmp_path / f"s.{ext}"))
        assert obj.type == "MESH" and len(obj.data.vertices) > 100
    obj = load_object(str(tmp_path / "s.blend"), object_name="Sphere")
    assert obj.name.startswith("Sphere") and obj.name in bpy.context.scene.objects
    with pytest.raises(ScanLabError, match="has no object 'Nope'; it has .*Sphere"):
        load_object(str(tmp_path / "s.blend"), object_name="Nope")
    with pytest.raises(ScanLabError, match="name the object"):
        load_object(str(tmp_path / "s.blend"))


def test_load_errors(empty_scene, tmp_path):
    with pytest.raises(ScanLabError, match="does not exist"):
        load_object(str(tmp_path / "missing.obj"))
    (tmp_path / "x.fbx").write_text("")
    with pytest.raises(ScanLabError, match="unsupported file type '.fbx'.*\\.obj"):
        load_object(str(tmp_path / "x.fbx"))
    with pytest.raises(ScanLabError, match="neither a file nor a built-in asset.*demo"):
        load_object("teapot")


def test_corrupt_files_are_refused_without_crashing_blender(empty_scene, tmp_path):
    """Blender's PLY importer aborts the process on a count beyond int32 (std::out_of_range),
    so the header is checked first; a broken .blend raised OSError."""
    (tmp_path / "huge.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 99999999999\n"
                                        b"property float x\nend_header\n")
    with pytest.raises(ScanLabError, match="huge.ply: element vertex declares 99999999999"):
        load_object(str(tmp_path / "huge.ply"))
    (tmp_path / "broken.blend").write_bytes(b"BLENDER-v300 not really")
    with pytest.raises(ScanLabError, match="Blender cannot read .*broken.blend"):
        load_object(str(tmp_path / "broken.blend"), object_name="Cube")
    (tmp_path / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00\xff\xff\xff\xff")
    with pytest.raises(ScanLabError, match="broken.glb"):
        load_object(str(tmp_path / "broken.glb"))
    # a triangle primitive of 2 vertices without indices: Blender 5.0's importer segfaults
    import json
    (tmp_path / "two.bin").write_bytes(np.zeros(6, "<f4").tobytes())
    (tmp_path / "two.gltf").write_text(json.dumps({
        "asset": {"version": "2.0"}, "buffers": [{"uri": "two.bin", "byteLength": 24}],
        "bufferViews": [{"buffer": 0, "byteLength": 24}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 2, "type": "VEC3",
                       "min": [0, 0, 0], "max": [0, 0, 0]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}]}))
    with pytest.raises(ScanLabError, match=r"two.gltf: meshes\[0\].primitives\[0\] is a "
                                           "triangle primitive with 2 vertices"):
        load_object(str(tmp_path / "two.gltf"))


def test_several_meshes_in_one_file_are_joined(empty_scene, tmp_path):
    path = tmp_path / "two.obj"
    path.write_text("o a\n" + TRI_OBJ + "o b\nv 5 0 0\nv 6 0 0\nv 5 1 0\nf 4 5 6\n")
    obj = load_object(str(path))
    assert len([o for o in bpy.data.objects if o.type == "MESH"]) == 1
    co = np.array([obj.matrix_world @ v.co for v in obj.data.vertices])
    assert len(co) == 6 and co[:, 0].max() == pytest.approx(6.0)
