"""Results -> Blender objects: fast array paths, colours, no triangles across depth jumps."""

import numpy as np
import pytest

import bpy

from scanlab.addon import importers
from scanlab.core import results as R
from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.errors import ScanLabError
from scanlab.core.io.ply import write_ply


def _camera(w=40, h=30):
    Rm, t = look_at((0, -5, 0), (0, 0, 0))
    return Camera("left", w, h, intrinsics(w, h, 50.0), Rm, t)


def _colors(me):
    attr = me.color_attributes[importers.COLOR_ATTRIBUTE]
    c = np.empty(len(attr.data) * 4, np.float32)
    attr.data.foreach_get("color", c)
    return c.reshape(-1, 4)


def test_depth_map_mesh_without_jumps(empty_scene):
    cam = _camera()
    depth = np.full((30, 40), 5.0, np.float32)
    depth[:, 20:] = 3.0  # a step: no triangle may bridge it
    depth[0, 0] = np.nan
    colors = np.zeros((30, 40, 3), np.float32)
    colors[..., 0] = 0.25
    obj = importers.import_result(R.DepthMap(depth, cam, colors=colors), "depth")
    me = obj.data
    assert obj.users_collection[0].name == "ScanLab Results"
    assert len(me.vertices) == 30 * 40 - 1
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    tri = np.empty(len(me.polygons) * 3, np.int32)
    me.polygons.foreach_get("vertices", tri)
    ys = co[tri.reshape(-1, 3), 1]  # world y = depth - 5 from the camera at y = -5
    assert np.all(ys.max(1) - ys.min(1) < 1.0)
    # full grid minus the step column and the missing corner
    assert len(me.polygons) == 2 * (29 * 39) - 2 * 29 - 1
    np.testing.assert_allclose(_colors(me)[:, :3], np.tile([0.25, 0, 0], (len(me.vertices), 1)))
    assert me.materials[0].name == "ScanLab Result Color"


def test_depth_map_colors_from_capture_image(empty_scene):
    class FakeCapture:
        def frames_of(self, camera):
            return [0] if camera == "left" else []

        def image(self, i):
            return np.full((30, 40, 3), 0.5, np.float32)

    obj = importers.import_result(R.DepthMap(np.full((30, 40), 4.0), _camera()), "d",
                                  capture=FakeCapture())
    np.testing.assert_allclose(_colors(obj.data)[:, :3], 0.5)


def test_point_cloud(empty_scene):
    """100k coloured points (the import's speed is in bench/bench_voxels.py)."""
    rng = np.random.default_rng(0)
    pts, cols = rng.random((100_000, 3)), rng.random((100_000, 3))
    obj = importers.import_result(R.PointCloud(pts, cols), "pc", metadata={"scanlab_x": 3})
    assert len(obj.data.vertices) == 100_000 and len(obj.data.polygons) == 0
    np.testing.assert_allclose(_colors(obj.data)[:, :3], cols, atol=1e-6)
    assert obj["scanlab_x"] == 3 and obj["scanlab_result"] == "points"
    assert obj.modifiers[0].type == "NODES"
    bpy.context.view_layer.update()
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    geo = ev.evaluated_geometry() if hasattr(ev, "evaluated_geometry") else None
    if geo is not None and geo.pointcloud is not None:
        assert len(geo.pointcloud.points) == 100_000


def test_mesh_and_voxels(empty_scene):
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    obj = importers.import_result(R.Mesh(verts, faces, colors=np.eye(4)[:, :3]), "tet")
    assert len(obj.data.polygons) == 4
    occ = np.zeros((6, 6, 6), bool)
    occ[1:5, 1:5, 1:5] = True
    vg = R.VoxelGrid(occ, np.zeros(3), 0.1, colors=np.ones((6, 6, 6, 3), np.float32))
    vobj = importers.import_result(vg, "vox")
    assert len(vobj.data.vertices) == 4 ** 3 - 2 ** 3  # surface voxels
    bpy.context.view_layer.update()
    ev = vobj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    try:
        assert len(me.vertices) == 8 * (4 ** 3 - 2 ** 3)  # one cube per voxel
        assert importers.COLOR_ATTRIBUTE in me.attributes
    finally:
        ev.to_mesh_clear()


def test_normal_map_and_camera_set(empty_scene):
    cam = _camera()
    n = np.zeros((30, 40, 3), np.float32)
    n[..., 2] = 1
    obj = importers.import_result(R.NormalMap(n, cam, depth=np.full((30, 40), 5.0)), "nm")
    img = bpy.data.images[obj["normal_image"]]
    px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
    img.pixels.foreach_get(px)
    np.testing.assert_allclose(px.reshape(-1, 4)[:, :3], [[0.5, 0.5, 1.0]] * (30 * 40))
    cs = R.CameraSet([cam], R.PointCloud(np.zeros((3, 3))))
    obj = importers.import_result(cs, "sfm")
    child = [c for c in obj.children
             if c.type == "CAMERA" and c.get("scanlab_result") != "animated_camera"]
    assert len(child) == 1
    from scanlab.addon.convert import camera_from_blender
    bpy.context.view_layer.update()
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = cam.width, cam.height
    back = camera_from_blender(child[0], scene)
    np.testing.assert_allclose(back.K, cam.K, atol=1e-4)
    np.testing.assert_allclose(back.center, cam.center, atol=1e-5)


def test_camera_set_of_photographs_shows_each_photo_behind_its_camera(empty_scene, tmp_path):
    from scanlab.core.io.images import write_png
    cams = [_camera(), _camera()]
    cams[1].name = "IMG_2.png"
    cams[0].name = "IMG_1.png"
    write_png(tmp_path / "IMG_1.png", np.full((30, 40), 0.5))     # IMG_2.png is missing
    cs = R.CameraSet(cams, R.PointCloud(np.zeros((3, 3))), extras={"images_dir": str(tmp_path)})
    obj = importers.import_result(cs, "photos")
    by_name = {c.data.name: c for c in obj.children
               if c.type == "CAMERA" and c.get("scanlab_result") != "animated_camera"}
    first, second = by_name["IMG_1.png"].data, by_name["IMG_2.png"].data
    assert first.show_background_images and len(first.background_images) == 1
    assert bpy.path.abspath(first.background_images[0].image.filepath) == \
        str(tmp_path / "IMG_1.png")
    assert first.background_images[0].image.size[:] == (40, 30)
    assert len(second.background_images) == 0 and not second.show_background_images


def test_import_ply(empty_scene, tmp_path):
    path = tmp_path / "m.ply"
    write_ply(path, np.eye(3), colors=np.eye(3), faces=np.array([[0, 1, 2]]))
    obj = importers.import_ply(str(path))
    assert obj.name == "m" and len(obj.data.polygons) == 1
    write_ply(tmp_path / "p.ply", np.eye(3))
    assert len(importers.import_ply(str(tmp_path / "p.ply")).data.polygons) == 0


def test_bad_inputs(empty_scene):
    with pytest.raises(ScanLabError, match="cannot import a dict"):
        importers.import_result({}, "x")
    with pytest.raises(ScanLabError, match="NaN"):
        importers.import_result(R.PointCloud(np.full((2, 3), np.nan)), "x")
