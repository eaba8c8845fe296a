"""Blender camera <-> core Camera: markers placed with the core model are found in the render.

Emissive markers are placed at known pixels using the core Camera read from Blender; the render
is then searched for them (intensity-weighted blob centroids). Single-layer EXR works at any
pixel aspect (multilayer does not), so the image route is used for every setup.
"""

import math

import numpy as np
import pytest

import bpy
from mathutils import Euler

from scanlab.addon.capture import read_exr_rgb
from scanlab.addon.convert import camera_from_blender, camera_to_blender, light_to_dict
from scanlab.core.camera import Camera, look_at

SETUPS = [
    dict(id="auto-h", res=(120, 90), pct=100, fit="AUTO", lens=35.0),
    dict(id="auto-portrait", res=(72, 112), pct=100, fit="AUTO", lens=30.0),
    dict(id="horizontal-shift", res=(120, 80), pct=100, fit="HORIZONTAL", lens=40.0,
         shift=(0.12, -0.07)),
    dict(id="vertical-pct", res=(200, 140), pct=60, fit="VERTICAL", lens=28.0, sensor_h=20.0,
         shift=(-0.05, 0.1)),
    dict(id="pixel-aspect", res=(120, 90), pct=100, fit="AUTO", lens=35.0, aspect=(1.0, 1.6),
         shift=(0.03, 0.05)),
    dict(id="pixel-aspect-x", res=(100, 100), pct=100, fit="VERTICAL", lens=35.0,
         aspect=(1.4, 1.0)),
    dict(id="ortho", res=(120, 90), pct=100, fit="AUTO", ortho=3.0, shift=(0.05, 0.0)),
]


def _setup_camera(scene, cfg):
    data = bpy.data.cameras.new("cam")
    cam = bpy.data.objects.new("cam", data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    r = scene.render
    r.resolution_x, r.resolution_y = cfg["res"]
    r.resolution_percentage = cfg["pct"]
    r.pixel_aspect_x, r.pixel_aspect_y = cfg.get("aspect", (1.0, 1.0))
    data.sensor_fit = cfg["fit"]
    data.sensor_width = 36.0
    data.sensor_height = cfg.get("sensor_h", 24.0)
    if "ortho" in cfg:
        data.type = "ORTHO"
        data.ortho_scale = cfg["ortho"]
    else:
        data.lens = cfg["lens"]
    data.shift_x, data.shift_y = cfg.get("shift", (0.0, 0.0))
    cam.location = (0.7, -6.0, 1.3)
    cam.rotation_euler = Euler((math.radians(80), math.radians(3), math.radians(8)))
    bpy.context.view_layer.update()
    return cam


def _emission(name):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender < 5 starts without nodes
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Strength"].default_value = 1.0
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(em.outputs[0], out.inputs["Surface"])
    return mat


def _markers(scene, camera, targets_uv, depths):
    """Small emissive spheres whose centres project to ``targets_uv``; returns their centres."""
    origins, dirs = camera.pixel_rays(targets_uv)
    centres = origins + dirs * np.asarray(depths)[:, None]
    mat = _emission("marker")
    fmin = min(camera.K[0, 0], camera.K[1, 1])
    for i, (c, z) in enumerate(zip(centres, depths)):
        # about 2.5 px across whatever the camera model
        radius = 1.25 / fmin * (1.0 if camera.model == "orthographic" else z)
        bpy.ops.mesh.primitive_uv_sphere_add(radius=radius, location=c.tolist(),
                                             segments=16, ring_count=8)
        bpy.context.active_object.data.materials.append(mat)
    return centres


def _blobs(img, expected):
    from scipy import ndimage
    lum = img.mean(axis=2)
    labels, n = ndimage.label(lum > 0.02)
    idx = np.arange(1, n + 1)
    vv, uu = np.mgrid[0:lum.shape[0], 0:lum.shape[1]]
    w = ndimage.sum(lum, labels, idx)
    # a marker is ~12 px of ~0.94; one stray sample of the pixel filter is a lone px of 1/16
    idx = idx[w > 0.5]
    n = len(idx)
    w = w[w > 0.5]
    cu = ndimage.sum(lum * uu, labels, idx) / w
    cv = ndimage.sum(lum * vv, labels, idx) / w
    found = np.stack([cu, cv], axis=1)
    # nearest blob for each expected marker
    d = np.linalg.norm(found[None, :, :] - expected[:, None, :], axis=2)
    return found[d.argmin(axis=1)], n


@pytest.mark.parametrize("cfg", SETUPS, ids=[c["id"] for c in SETUPS])
def test_markers_found_where_projected(empty_scene, fast_render, tmp_path, cfg):
    scene = empty_scene
    scene.world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    fast_render(scene, samples=16)
    cam_obj = _setup_camera(scene, cfg)
    camera = camera_from_blender(cam_obj, scene)
    w, h = camera.width, camera.height
    assert (w, h) == (cfg["res"][0] * cfg["pct"] // 100, cfg["res"][1] * cfg["pct"] // 100)
    fu, fv = np.meshgrid([0.15, 0.5, 0.85], [0.15, 0.5, 0.85])
    targets = np.stack([fu.ravel() * (w - 1), fv.ravel() * (h - 1)], axis=1)
    targets += np.array([0.3, -0.2])  # off the pixel centres
    depths = np.linspace(5.0, 8.0, len(targets))
    centres = _markers(scene, camera, targets, depths)
    uv, _ = camera.project(centres)
    np.testing.assert_allclose(uv, targets, atol=1e-4)
    path = str(tmp_path / "markers.exr")
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = read_exr_rgb(path)
    assert img.shape[:2] == (h, w)
    found, n = _blobs(img, targets)
    assert n == len(targets), f"found {n} blobs, expected {len(targets)}"
    err = np.linalg.norm(found - targets, axis=1)
    print(f"{cfg['id']}: marker error max {err.max():.3f} px, mean {err.mean():.3f} px")
    assert err.max() < 0.5, f"marker errors {np.round(err, 3)} px"


@pytest.mark.parametrize("cfg", SETUPS, ids=[c["id"] for c in SETUPS])
def test_round_trip(empty_scene, cfg):
    scene = empty_scene
    cam_obj = _setup_camera(scene, cfg)
    cam = camera_from_blender(cam_obj, scene, name="c")
    other = bpy.data.objects.new("other", bpy.data.cameras.new("other"))
    scene.collection.objects.link(other)
    scene.render.resolution_percentage = 100
    camera_to_blender(cam, other, scene)
    bpy.context.view_layer.update()
    back = camera_from_blender(other, scene, name="c")
    assert (back.width, back.height, back.model) == (cam.width, cam.height, cam.model)
    np.testing.assert_allclose(back.K, cam.K, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(back.R, cam.R, atol=1e-6)
    np.testing.assert_allclose(back.t, cam.t, atol=1e-5)


def test_to_blender_from_opencv_camera(empty_scene):
    scene = empty_scene
    R, t = look_at((1.0, -4.0, 2.0), (0.0, 0.0, 0.5))
    K = np.array([[300.0, 0, 70.3], [0, 280.0, 52.1], [0, 0, 1]])
    cam = Camera("c", 140, 100, K, R, t)
    obj = bpy.data.objects.new("c", bpy.data.cameras.new("c"))
    scene.collection.objects.link(obj)
    camera_to_blender(cam, obj, scene)
    bpy.context.view_layer.update()
    back = camera_from_blender(obj, scene)
    np.testing.assert_allclose(back.K, K, atol=1e-4)
    np.testing.assert_allclose(back.R, R, atol=1e-6)
    np.testing.assert_allclose(back.t, t, atol=1e-5)


def test_skew_is_rejected(empty_scene):
    from scanlab.core.errors import ScanLabError
    R, t = look_at((0, -4, 0), (0, 0, 0))
    cam = Camera("c", 64, 48, [[100, 3, 32], [0, 100, 24], [0, 0, 1]], R, t)
    obj = bpy.data.objects.new("c", bpy.data.cameras.new("c"))
    empty_scene.collection.objects.link(obj)
    with pytest.raises(ScanLabError, match="skew"):
        camera_to_blender(cam, obj, empty_scene)


def test_light_to_dict(empty_scene):
    for kind in ("POINT", "SUN", "SPOT", "AREA"):
        light = bpy.data.objects.new(kind, bpy.data.lights.new(kind, kind))
        empty_scene.collection.objects.link(light)
        light.location = (1.0, 2.0, 3.0)
        light.rotation_euler = (math.radians(90), 0, 0)  # -Z turned to +Y
        bpy.context.view_layer.update()
        d = light_to_dict(light)
        assert d["type"] == kind.lower()
        np.testing.assert_allclose(d["position"], [1, 2, 3], atol=1e-6)
        np.testing.assert_allclose(d["direction"], [0, 1, 0], atol=1e-6)
        assert ("radius" in d) == (kind in ("POINT", "SPOT"))
        assert ("angle" in d) == (kind == "SUN")
