"""``scan --fuse poisson --texture`` in Blender: a time-of-flight rig turned through three
positions about the sphere asset, the depth maps fused into one watertight mesh, a texture
baked from the captured images, the result imported with UVs and an image-textured material.

Tiny renders (96 x 72, 2 samples) keep it quick; tolerances are stated per assertion.
"""

import json

import bpy
import numpy as np
import pytest

from scanlab.core.capture import Capture
from scanlab.core.io.ply import read_ply
from scanlab.core.metrics import accuracy_completeness

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def fused(tmp_path_factory):
    from scanlab.jobs import api
    out = tmp_path_factory.mktemp("surface_scan") / "tof_fused"
    summary = api.scan("sphere", rig="tof", method="tof", out=str(out), resolution=(96, 72),
                       samples=2, fuse="poisson", texture=True, texture_size=256,
                       fuse_params={"depth": 6})
    return out, summary


def test_views_and_files(fused):
    out, summary = fused
    for name in ("capture/capture.json", "result.ply", "metrics.json", "scene.blend",
                 "mesh.ply", "mesh_texture.png", "mesh.obj", "mesh.mtl",
                 "view_01/capture/capture.json", "view_01/result.ply", "view_02/metrics.json"):
        assert (out / name).exists(), name
    caps = [Capture.load(out / "capture"), Capture.load(out / "view_01" / "capture")]
    # the second view's camera is the first one turned by 120 degrees about the vertical
    c0, c1 = caps[0].camera().center, caps[1].camera().center
    centre = 0.5 * (caps[0].bounds[0] + caps[0].bounds[1])
    a0, a1 = (np.degrees(np.arctan2(*(c - centre)[[1, 0]])) for c in (c0, c1))
    assert (a1 - a0) % 360 == pytest.approx(120.0, abs=0.5)
    assert c0[2] == pytest.approx(c1[2], abs=1e-4)


def test_fused_mesh_is_watertight_and_on_the_true_surface(fused):
    out, summary = fused
    metrics = json.loads((out / "metrics.json").read_text())["fused"]
    assert metrics["method"] == "poisson" and metrics["views"] == 3 and metrics["watertight"]
    cap = Capture.load(out / "capture")
    mesh = read_ply(out / "mesh.ply")
    ac = accuracy_completeness(mesh["points"], cap.surface_points(), cap.diagonal,
                               surface_normals=cap.surface_normals())
    # 90 % of the vertices within 1 % of the diagonal (a 64^3 grid; tof depth noise); the
    # unseen poles are closed by Poisson, so completeness at 1 % stays high
    assert ac["accuracy_rel"] < 0.01
    assert ac["completeness"] > 0.8
    # the metrics were taken on the same mesh (float32 in the PLY)
    assert metrics["surface"]["accuracy_rel"] == pytest.approx(ac["accuracy_rel"], rel=1e-3)
    assert "s" in mesh and "t" in mesh and "density" in mesh


def test_texture_re_renders_the_captures(fused):
    out, summary = fused
    tex = json.loads((out / "metrics.json").read_text())["fused"]["texture"]
    assert tex["cameras"] == 3 and tex["coverage"] > 0.8
    assert sorted(tex["psnr_db"]) == ["view_00/camera", "view_01/camera", "view_02/camera"]
    # the figure: the textured mesh seen from a capture camera against its image
    # (sRGB values); the stricter linear PSNR against the brightest pixel of these dim
    # time-of-flight images measured 23-26 dB at this size
    assert tex["psnr_db_mean"] > 25.0 and min(tex["psnr_db"].values()) > 25.0
    assert tex["psnr_linear_peak_db_mean"] > 18.0


def test_imported_object_has_uvs_and_an_image_texture(fused):
    out, summary = fused
    obj = bpy.data.objects.get("tof poisson fused")
    assert obj is not None and obj.type == "MESH"
    me = obj.data
    assert len(me.uv_layers) == 1 and len(me.polygons) == len(summary["fused"]["mesh"].faces)
    uv = np.empty(2 * len(me.loops), np.float32)
    me.uv_layers[0].data.foreach_get("uv", uv)
    assert 0.0 <= uv.min() and uv.max() <= 1.0 and np.ptp(uv) > 0.5
    assert "density" in me.attributes and me.polygons[0].use_smooth
    nodes = obj.active_material.node_tree.nodes
    images = [n.image for n in nodes if n.type == "TEX_IMAGE"]
    assert len(images) == 1 and tuple(images[0].size) == (256, 256)
    assert images[0].packed_file is not None  # kept inside scene.blend
    px = np.empty(256 * 256 * 4, np.float32)
    images[0].pixels.foreach_get(px)
    t = summary["fused"]["texture"]
    assert np.allclose(px.reshape(256, 256, 4)[::-1, :, :3], np.clip(t, 0, None), atol=1e-4)


def test_import_ply_brings_the_texture_along(fused):
    from scanlab.addon.importers import import_ply
    out, _ = fused
    obj = import_ply(str(out / "mesh.ply"), name="reimported fused mesh")
    assert len(obj.data.uv_layers) == 1
    assert any(n.type == "TEX_IMAGE" and n.image is not None
               for n in obj.active_material.node_tree.nodes)
