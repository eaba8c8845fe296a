"""``pmvs`` in Blender: a ring capture of the built-in sphere (Cycles), reconstructed and
imported as oriented discs (Geometry Nodes aligned to the ``scanlab_normal`` attribute), and
the expansion's bound on the demo object (textured Suzanne on a textured ground plane).

Tiny on purpose: 16 cameras on two rings at 128x96, 4 samples. The points must lie on the
true surface (90 % within 1 % of the bounding-box diagonal, the figure the other scan tests
use) and every imported disc must face its patch's normal.
"""

import re

import numpy as np
import pytest

from scanlab.jobs import api
from scanlab.core import registry
from scanlab.core.capture import Capture
from scanlab.core.errors import CancelledError
from scanlab.core.metrics import accuracy_completeness, surface_distances


@pytest.fixture(scope="module")
def scanned(tmp_path_factory):
    out = tmp_path_factory.mktemp("pmvs") / "scan"
    summary = api.scan("sphere", rig="ring", method="pmvs", out=str(out),
                       overrides={"views": 8, "rings": 2, "elevation_deg": 35,
                                  "second_elevation_deg": -20},
                       resolution=(128, 96), samples=4, save_blend=False)
    return summary


def test_result_lies_on_the_true_surface(scanned):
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


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """The demo object on the default ring (one ring at 30 degrees) of 16 cameras at 128x96,
    4 samples: Cycles noise and a textured ground plane next to the silhouettes, where an
    expansion that fills cells already holding a (non-neighbour) patch grows without bound
    (20 745 patches after 8 waves, 11.5 a cell, against 7 602 cells in the silhouettes)."""
    folder = tmp_path_factory.mktemp("pmvs_demo") / "capture"
    api.capture("demo", rig="ring", out=str(folder), resolution=(128, 96), samples=4,
                settings={"views": 16})
    cap = Capture.load(folder)
    # image cells (2 px, the default) whose centre pixel lies in the object's silhouette
    cells = sum(int(cap.gt(c.name, "mask")[1::2, 1::2].sum()) for c in cap.cameras)
    counts = []

    def progress(fraction, message):
        found = re.search(r"wave \d+, (\d+) patches", message)
        if found:
            counts.append(int(found.group(1)))

    m = registry.get("pmvs")
    try:  # stop a runaway expansion early instead of waiting for it
        res = m.run(cap, m.resolve({}), progress=progress,
                    cancelled=lambda: bool(counts) and counts[-1] > cells)
    except CancelledError:
        res = None
    return cap, cells, counts, res


def test_expansion_stays_within_the_image_cells(demo_run):
    cap, cells, counts, res = demo_run
    assert res is not None, (f"the expansion ran away: {counts[-1]} patches after "
                             f"{len(counts)} waves, more than the {cells} cells in the "
                             "silhouettes")
    st = res.extras["stats"]
    assert st["silhouette_cells"] == cells
    peak = max(it["expanded"] for it in st["iterations"])
    # each patch takes an empty cell of its reference image and shows in the cells of at
    # least 3 images, so about a third of the cells hold a patch of their own (measured
    # peak 2 043 = 0.27 of the cells; 20 745 = 2.7 before the fix)
    assert peak <= 0.5 * cells
    assert st["iterations"][-1]["added"] <= 0.05 * peak  # converged: the last round adds little


def test_demo_object_accuracy(demo_run):
    cap, _, _, res = demo_run
    assert res is not None
    r = accuracy_completeness(res.points, cap.surface_points(), cap.diagonal,
                              surface_normals=cap.surface_normals())
    # measured 0.86 % / 46 % (before the fix, after 8 waves of its first expansion:
    # 1.1 % / 13 %); one ring at 30 degrees sees 61 % of the surface in 3 images or more
    # (the ground plane hides the bottom), and a pixel is 1 % of the diagonal here
    assert r["accuracy_rel"] < 0.0125
    assert r["completeness"] > 0.38
