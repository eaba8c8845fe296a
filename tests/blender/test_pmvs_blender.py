"""``pmvs`` in Blender: a ring capture of the built-in sphere (Cycles), reconstructed and
imported as oriented discs (Geometry Nodes aligned to the ``scanlab_normal`` attribute).

Tiny on purpose: 16 cameras on two rings at 128x96, 4 samples. The points must lie on the
true surface (90 % within 1 % of the bounding-box diagonal, the figure the other scan tests
use) and every imported disc must face its patch's normal.
"""

import numpy as np
import pytest

from scanlab import api
from scanlab.core.metrics import surface_distances


@pytest.fixture(scope="module")
def scanned(tmp_path_factory):
    out = tmp_path_factory.mktemp("pmvs") / "scan"
    summary = api.scan("sphere", rig="ring", method="pmvs", out=str(out),
                       overrides={"views": 8, "rings": 2, "elevation_deg": 35,
                                  "second_elevation_deg": -20},
                       resolution=(128, 96), samples=4, save_blend=False)
    return summary


def test_result_lies_on_the_true_surface(scanned):
    from scanlab.core.capture import Capture
    res = scanned["result"]
    cap = Capture.load(scanned["capture"])
    assert len(res) > 300 and res.normals is not None and res.colors is not None
    d = surface_distances(res.points, cap.surface_points())
    within = np.mean(d <= 0.01 * cap.diagonal)
    assert within >= 0.9, f"only {within:.1%} within 1 % of the diagonal"
    assert scanned["metrics"]["surface"]["within_1pct"] == pytest.approx(within, abs=0.02)
    assert scanned["metrics"]["stats"]["patches_per_second"] > 0


def test_imported_as_oriented_discs(scanned):
    import bpy
    res = scanned["result"]
    obj = bpy.data.objects["pmvs scan"]
    me = obj.data
    assert "scanlab_normal" in me.attributes and "Col" in me.attributes
    stored = np.zeros(3 * len(me.vertices), np.float32)
    me.attributes["scanlab_normal"].data.foreach_get("vector", stored)
    assert np.allclose(stored.reshape(-1, 3), res.normals, atol=1e-5)
    assert obj.modifiers[0].node_group.name.startswith("ScanLab Oriented Points")
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    try:
        assert len(ev.polygons) == len(res)  # one disc per patch
        fn = np.zeros(3 * len(ev.polygons), np.float32)
        ev.polygons.foreach_get("normal", fn)
        fc = np.zeros(3 * len(ev.polygons), np.float32)
        ev.polygons.foreach_get("center", fc)
    finally:
        obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh_clear()
    fn, fc = fn.reshape(-1, 3), fc.reshape(-1, 3)
    # match discs to patches by position (instancing may reorder nothing, but do not rely on it)
    from scipy.spatial import cKDTree
    dist, idx = cKDTree(res.points).query(fc)
    assert np.max(dist) < 1e-4
    assert np.min(np.abs(np.sum(fn * res.normals[idx], axis=1))) > 0.999
