"""Photo-consistency on a rendered concave object: the Blender cup on a ring rig.

The cup (addon/assets.py: outer radius 0.4 m, height 0.7 m, a cavity 0.62 deep) with its
multi-hue noise texture, 6 rings of 10 cameras from -45 to 80 degrees (-45, -20, 5, 30, 55,
80: the lowest see the bottom at 45 degrees, the two highest the floor inside through the
opening), 128x96 pixels, 16 Cycles samples, key and fill light. 99.9 % of the true surface
is seen by at least 3 cameras within 75 degrees of its normal (the former 3 rings at -30, 20
and 70 degrees: 94 %, and 85 % of the cavity). The visual hull fills the cavity; space
carving (all 60 cameras) and voxel colouring (the 30 cameras above the object) must carve
into it. Accuracy and completeness come from core/metrics against the
capture's true-surface samples; "inside" comes from the rendered ground-truth depth maps.
Grids of 80^3 (a voxel is 0.85 % of the diagonal).
"""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.capture import Capture
from scanlab.core.metrics import accuracy_completeness, surface_distances

RESOLUTION = 80


@pytest.fixture(scope="module")
def cup_capture(tmp_path_factory):
    from scanlab.addon import assets, rigs, scene
    from scanlab.addon.capture import capture_rig
    scene.reset_scene()
    target = assets.build_asset("cup")
    root = rigs.add_rig("ring", target, views=10, rings=6, elevation_deg=-45.0,
                        second_elevation_deg=80.0, resolution_x=128, resolution_y=96,
                        samples=16)
    out = tmp_path_factory.mktemp("cup_ring") / "capture"
    capture_rig(root, str(out))
    return Capture.load(out)


def _run(name, capture, **overrides):
    m = registry.get(name)
    return m.run(capture, m.resolve(dict(resolution=RESOLUTION, **overrides)))


def _upper(cap):
    """The same capture with only the cameras above the object (voxel colouring's layout)."""
    cams = [c for c in cap.cameras if c.center[2] > cap.bounds[1][2]]
    names = {c.name for c in cams}
    return Capture(cap.rig, cams, [f for f in cap.frames if f["camera"] in names],
                   ground_truth=cap.ground_truth, object=cap.object, root=cap.root)


def _inside(cap, grid):
    """(X, Y, Z) bool: voxel centres that no camera sees in front of the rendered surface."""
    shape = grid.occupancy.shape
    pts = grid.centers(np.ones(shape, bool))
    inside = np.ones(len(pts), bool)
    for cam in cap.cameras:
        depth = cap.gt(cam.name, "depth")
        x = pts @ cam.R.T + cam.t
        u = np.rint(cam.K[0, 0] * x[:, 0] / x[:, 2] + cam.K[0, 2]).astype(int)
        v = np.rint(cam.K[1, 1] * x[:, 1] / x[:, 2] + cam.K[1, 2]).astype(int)
        ok = (u >= 0) & (v >= 0) & (u < cam.width) & (v < cam.height)
        d = np.full(len(pts), np.nan)
        d[ok] = depth[v[ok], u[ok]]
        inside &= ok & np.isfinite(d) & ~(x[:, 2] < d - 0.5 * grid.voxel_size)
    return inside.reshape(shape)


@pytest.fixture(scope="module")
def hull(cup_capture):
    return _run("visual_hull", cup_capture, colors=False)


def _metrics(grid, cap):
    return accuracy_completeness(grid.surface_points().points, cap.surface_points(),
                                 cap.diagonal)


def test_space_carving_reaches_the_issue_numbers_on_the_cup(cup_capture, hull):
    cap = cup_capture
    g = _run("space_carving", cap)  # the defaults: they are set on this capture
    assert not np.any(g.occupancy & ~hull.occupancy)  # the photo hull is in the visual hull
    assert g.extras["carved"][-1] == 0  # converged: the last pass carved nothing
    r_vh, r = _metrics(hull, cap), _metrics(g, cap)
    # measured (bpy 5.2.4, numpy 2): visual hull 6.14 % / 49.2 % (accuracy as a fraction of
    # the diagonal / completeness at 1 %), space carving 1.07 % / 90.07 % in 14 passes (before
    # 1.06 % / 90.3 % in 13). The renders and the carving are deterministic (two captures:
    # identical images; the same voxels twice, and with 1 or 2 numba threads), so the former bound of 90 % was not flaky but
    # had no margin: any change of Blender or of the code moved it across. The bounds sit
    # near the measured figures and far from the hull's
    assert r["accuracy_rel"] < 0.0125 and r["accuracy_rel"] < 0.3 * r_vh["accuracy_rel"], \
        (r, r_vh)
    assert r["completeness"] > 0.88 and r["completeness"] > r_vh["completeness"] + 0.3, (r, r_vh)
    # true-surface voxels kept: of the voxels 0.5 to 2 voxels inside the rendered surface,
    # at least 99 % stay (measured 99.74 %)
    dist = surface_distances(g.centers(np.ones_like(g.occupancy)), cap.surface_points())
    dist = dist.reshape(g.occupancy.shape)
    band = _inside(cap, g) & (dist >= 0.5 * g.voxel_size) & (dist < 2 * g.voxel_size)
    kept = np.mean(g.occupancy[band])
    assert kept >= 0.99, f"only {kept:.2%} of the true-surface voxels were kept"


def test_voxel_coloring_beats_the_visual_hull_on_the_cup(cup_capture):
    cap = _upper(cup_capture)
    assert len(cap.cameras) == 30
    vh = _run("visual_hull", cap, colors=False)
    g = _run("voxel_coloring", cap)
    assert not np.any(g.occupancy & ~vh.occupancy)
    r_vh, r = _metrics(vh, cup_capture), _metrics(g, cup_capture)
    # measured: visual hull 6.88 % / 47.2 %, voxel colouring 1.27 % / 73.5 % (the bottom, 12 %
    # of the surface, is seen by none of these cameras; a single sweep cannot revisit a voxel
    # it kept, so a tighter threshold leaves holes rather than a thinner shell: 0.07 gave
    # 1.01 % / 53.7 % with min_views=3)
    assert r["accuracy_rel"] < 0.015 and r["accuracy_rel"] < 0.4 * r_vh["accuracy_rel"], (r, r_vh)
    assert r["completeness"] > r_vh["completeness"] + 0.15, (r, r_vh)


def test_voxels_and_their_mesh_import_as_two_objects(empty_scene, hull):
    import bpy
    from scanlab.addon import importers
    from scanlab.core.multiview.mesh import grid_mesh
    from scanlab.core.results import VoxelGrid
    occ = hull.occupancy[::4, ::4, ::4]  # a coarse copy keeps the import small
    grid = VoxelGrid(occ, hull.origin, 4 * hull.voxel_size,
                     np.full(occ.shape + (3,), 0.5, np.float32))
    grid.extras["mesh"] = grid_mesh(grid)
    obj = importers.import_result(grid, "cup hull")
    child = bpy.data.objects[obj["scanlab_mesh_object"]]
    assert child.parent == obj and len(child.data.polygons) == len(grid.extras["mesh"].faces)
    assert len(obj.data.vertices) == int(grid.surface_mask().sum())
    assert importers.COLOR_ATTRIBUTE in child.data.attributes


def _turntable_poses(root, target, indices):
    """World matrices (camera, lights) of the turntable's frames ``indices``, from the capture's
    own frame application; the scene is put back afterwards."""
    import bpy
    from scanlab.addon import rigs
    from scanlab.addon.capture import SceneState, _apply_frame
    frames = rigs.rig_module("turntable").frames(root)
    out = []
    for i in indices:
        state = SceneState()
        try:
            _apply_frame(bpy.context.scene, state, root, frames[i], target)
            out.append((np.array(frames[i]["camera"].matrix_world),
                        [np.array(light.matrix_world) for light in rigs.rig_lights(root)]))
        finally:
            state.restore()
            bpy.context.view_layer.update()
    return out



def test_turntable_lights_turn_with_the_object_or_stay_by_the_camera(tmp_path):
    """lights_turn_with_object: the lights keep their pose relative to the object at every table
    angle (light box); off, they keep it relative to the camera, as in the lab. The capture's
    cameras and masks are the same either way. Two captures of 4 views at 32x24, 1 sample."""
    import bpy
    from scanlab.addon import assets, rigs, scene
    from scanlab.addon.capture import capture_rig
    scene.reset_scene()
    target = assets.build_asset("sphere")
    captures = {}
    for turn in (True, False):
        root = rigs.add_rig("turntable", target, views=4, elevation_deg=25.0, resolution_x=32,
                            resolution_y=24, samples=1, lights_turn_with_object=turn)
        bpy.context.view_layer.update()
        rest = [np.array(light.matrix_world) for light in rigs.rig_lights(root)]
        assert len(rest) == 2  # key and fill
        obj = np.array(target.matrix_world)
        (cam0, lights0), (cam1, lights1) = _turntable_poses(root, target, [0, 1])  # 0, 90 deg
        in_object = [[np.linalg.inv(obj) @ m for m in ls] for ls in (lights0, lights1)]
        in_camera = [[np.linalg.inv(c) @ m for m in ls]
                     for c, ls in ((cam0, lights0), (cam1, lights1))]
        # the camera turned by -90 degrees about the vertical axis through the object's centre
        centre = np.array(root.matrix_world)[:3, 3]
        rot = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        np.testing.assert_allclose(cam1[:3, 3] - centre, rot @ (cam0[:3, 3] - centre), atol=1e-5)
        same, other = (in_object, in_camera) if turn else (in_camera, in_object)
        for a, b in zip(*same):
            np.testing.assert_allclose(a, b, atol=1e-5)
        assert all(np.abs(a[:3, 3] - b[:3, 3]).max() > 0.1 for a, b in zip(*other))
        if not turn:  # turned by the camera's own rotation
            for m0, m1 in zip(lights0, lights1):
                np.testing.assert_allclose(m1[:3, 3] - centre, rot @ (m0[:3, 3] - centre),
                                           atol=1e-5)
                np.testing.assert_allclose(m1[:3, :3], rot @ m0[:3, :3], atol=1e-6)
        for light, m in zip(rigs.rig_lights(root), rest):  # the scene is left as it was
            np.testing.assert_allclose(np.array(light.matrix_world), m, atol=1e-7)

        cap = Capture.load(capture_rig(root, str(tmp_path / f"capture_{turn}")))
        assert cap.rig_params["lights_turn_with_object"] is turn
        assert [f.get("lights_azimuth_deg") for f in cap.frames] == \
            ([None] * 4 if turn else [-0.0, -90.0, -180.0, -270.0])
        np.testing.assert_allclose([c.center for c in cap.cameras[:2]],
                                   [cam0[:3, 3], cam1[:3, 3]], atol=1e-5)
        # the capture records the lights at rest (angle 0), and the scene keeps them there
        np.testing.assert_allclose([light["position"] for light in cap.lights],
                                   [m[:3, 3] for m in rest], atol=1e-5)
        for light, m in zip(rigs.rig_lights(root), rest):
            np.testing.assert_allclose(np.array(light.matrix_world), m, atol=1e-7)
        captures[turn] = cap
    a, b = captures[True], captures[False]
    for ca, cb in zip(a.cameras, b.cameras):
        assert ca.name == cb.name
        np.testing.assert_allclose(ca.K, cb.K, atol=1e-9)
        np.testing.assert_allclose(ca.R, cb.R, atol=1e-9)
        np.testing.assert_allclose(ca.t, cb.t, atol=1e-9)
        mask = a.gt(ca.name, "mask")
        assert mask.sum() > 50 and np.array_equal(mask, b.gt(ca.name, "mask"))
    # lit from elsewhere at 90 degrees (no change at 0: the lights start at their rest pose)
    assert np.array_equal(a.image(0), b.image(0))
    assert np.abs(a.image(1) - b.image(1)).mean() > 0.01 * a.image(1).mean()
