"""Align and Merge in Blender (headless, EXEC_DEFAULT): five partial scans of a bumpy blob as
mesh objects dragged roughly into place (each 8 deg and 3 % of the diagonal off its true
placement), the refined transforms written back and checked against the truth, the merged
mesh added as a new result on the true surface."""

import numpy as np
import pytest

import bpy
from mathutils import Matrix

import scanlab
from scanlab.addon import importers
from scanlab.addon.scene import reset_scene
from scanlab.core.metrics import accuracy_completeness
from scanlab.core.surface._common import diagonal, rigid, rodrigues, rotation_angle_deg, transform_points
from ..scenes.surface import bumpy_object, partial_scans

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def merged():
    scanlab.register()
    try:
        reset_scene()
        pts, nrm = bumpy_object(24000)
        diag = diagonal(pts)
        dirs = [[np.cos(a), np.sin(a), 0.3] for a in np.radians([0, 70, 140, 210, 280])]
        scans = partial_scans(pts, nrm, dirs, diag / 120, noise=3e-4 * diag, seed=3)
        rng = np.random.default_rng(1)
        objs, truth = [], []
        for k, (p, n) in enumerate(scans):
            # the scan's own frame: some local placement; its true world matrix undoes it
            local = rigid(rodrigues(rng.normal(size=3) * 0.4), rng.normal(size=3) * 0.3)
            W = np.linalg.inv(local)
            me = importers.mesh_from_arrays(f"scan{k}", transform_points(local, p),
                                            normals=n @ local[:3, :3].T)
            obj = bpy.data.objects.new(f"scan{k}", me)
            bpy.context.scene.collection.objects.link(obj)
            axis = rng.normal(size=3)
            shift = rng.normal(size=3)
            off = rigid(rodrigues(np.radians(8.0) * axis / np.linalg.norm(axis)),
                        0.03 * diag * shift / np.linalg.norm(shift))
            obj.matrix_world = Matrix((W if k == 0 else off @ W).tolist())
            objs.append(obj)
            truth.append(W)
        for o in objs:
            o.select_set(True)
        bpy.context.view_layer.objects.active = objs[0]
        before = set(bpy.data.objects.keys())
        result = bpy.ops.scanlab.align_merge("EXEC_DEFAULT")
        new = [bpy.data.objects[n] for n in set(bpy.data.objects.keys()) - before]
        yield result, objs, truth, new, pts, diag
    finally:
        scanlab.unregister()


def test_refined_transforms_are_written_back(merged):
    result, objs, truth, _, _, diag = merged
    assert result == {"FINISHED"}
    for o, W in zip(objs, truth):
        E = np.linalg.inv(W) @ np.array(o.matrix_world)
        # measured: 0.09-0.12 deg and 1.5e-4 ... 4.1e-4 of the diagonal (the first scan
        # stays put)
        assert rotation_angle_deg(E[:3, :3]) < 0.25
        assert np.linalg.norm(E[:3, 3]) < 1e-3 * diag


def test_the_merged_mesh_is_a_new_result_on_the_true_surface(merged):
    _, objs, _, new, pts, diag = merged
    assert len(new) == 1 and len(new[0].data.polygons) > 1000
    s = bpy.context.scene.scanlab
    assert s.results[s.results_index].object_name == new[0].name
    me = new[0].data
    v = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", v)
    world = transform_points(np.array(new[0].matrix_world), v.reshape(-1, 3))
    ac = accuracy_completeness(world, pts, diag)
    # measured 0.36 % / 96.9 % (five scans around the side, a 192-voxel TSDF of the points)
    assert ac["accuracy_rel"] < 0.005
    assert ac["completeness"] > 0.9


def test_fewer_than_two_selected_scans_is_refused(merged):
    _, objs, _, _, _, _ = merged
    for o in bpy.context.selected_objects:
        o.select_set(False)
    objs[0].select_set(True)
    assert not bpy.ops.scanlab.align_merge.poll()
