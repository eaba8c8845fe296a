"""Multi-view stereo rigs rendered by Cycles: the stereo array with multi-baseline stereo, the
ring with plane sweep and fusion. Tiny renders; accuracy against Blender's ground truth."""

import numpy as np
import pytest

from scanlab.core import registry

from .rig_capture import capture


@pytest.fixture(scope="module")
def array_capture(tmp_path_factory):
    return capture(tmp_path_factory, "stereo_array", "sphere", resolution_x=128,
                   resolution_y=96, samples=4)


@pytest.fixture
def addon():
    import scanlab
    scanlab.register()
    yield
    scanlab.unregister()


def test_add_rig_operator_builds_a_parallel_line(empty_scene, addon):
    import bpy
    from scanlab.addon import assets, rigs
    target = assets.build_asset("sphere")
    bpy.context.view_layer.objects.active = target
    target.select_set(True)
    assert bpy.ops.scanlab.add_rig(kind="stereo_array", settings="samples=1") == {"FINISHED"}
    root = rigs.find_rig(kind="stereo_array")
    cams = rigs.rig_cameras(root)
    assert [c["scanlab_name"] for c in cams] == [f"cam_{i:02d}" for i in range(5)]
    M = [np.array(c.matrix_world) for c in cams]
    # parallel (same rotation) and equally spaced along the first camera's x axis
    for m in M[1:]:
        assert np.abs(m[:3, :3] - M[0][:3, :3]).max() < 1e-6
    steps = [M[0][:3, :3].T @ (M[i + 1][:3, 3] - M[i][:3, 3]) for i in range(4)]
    for s in steps:
        assert s[0] > 0 and np.allclose(s, steps[0], atol=1e-6)
        assert abs(s[1]) < 1e-6 and abs(s[2]) < 1e-6


def test_multibaseline_on_a_cycles_stereo_array(array_capture):
    cap = array_capture
    assert [c.name for c in cap.cameras] == [f"cam_{i:02d}" for i in range(5)]
    m = registry.get("multibaseline")
    res = m.run(cap, m.resolve({}))
    ref = cap.cameras[0]
    assert res.camera.name == ref.name and cap.has_ground_truth(ref.name, "depth")
    gt = cap.gt(ref.name, "depth")
    mask = cap.gt(ref.name, "mask") & np.isfinite(gt)
    f = ref.K[0, 0]
    b = float(np.linalg.norm(cap.cameras[1].center - ref.center))
    gt_disp = f * b / gt
    threshold = 0.25  # pixels of the shortest baseline: 1 px of the longest (4 b)

    def bad(disp):
        return float(np.mean(~(np.abs(disp - gt_disp)[mask] <= threshold)))
    mb = bad(f * b / res.depth)
    ssd = registry.get("ssd")
    p = ssd.resolve({})
    p["check_rectified"] = False
    # measured at 128x96, 4 samples: multibaseline 7.7 %; ssd on b, 2b, 4b 9.9, 11.8, 17.2 %
    # (at 1 px of the shortest baseline the ssd pair b wins, 0.03 % against 0.2 %: the
    # longer baselines see the sphere's limb foreshortened differently)
    for k in (1, 2, 4):
        pair = gt_disp * k
        lo = int(np.floor(np.nanmin(pair[mask]))) - 2
        hi = int(np.ceil(np.nanmax(pair[mask]))) + 2
        two = bad(ssd.pair(cap.image(0), cap.image(k), lo, hi, p) / k)
        assert mb < two, (k, mb, two)
    assert mb < 0.12


def test_plane_sweep_fuses_a_cycles_ring(tmp_path_factory):
    from scanlab.jobs import api
    cap = capture(tmp_path_factory, "ring", "sphere", views=12, resolution_x=96,
                  resolution_y=72, samples=4)
    m = registry.get("plane_sweep")
    res = m.run(cap, m.resolve({}))
    assert res.kind == "points" and len(res) > 1000
    assert np.allclose(np.linalg.norm(res.normals, axis=1), 1.0, atol=1e-6)
    surf = api.evaluate_result(res, cap)["surface"]
    vh = registry.get("visual_hull")
    hull = vh.run(cap, vh.resolve({"colors": False}))
    base = api.evaluate_result(hull, cap)["surface"]
    # 12 views of 96x72, 4 samples; the baseline is the visual hull of the same views (the
    # default 128^3). Measured: plane sweep 0.53 % / 0.521 (accuracy in % of the diagonal /
    # completeness at 1 %), visual hull 0.86 % / 0.928. On this convex sphere the hull is
    # complete by construction, so the completeness is bounded near the measured figure only
    assert surf["accuracy_rel"] < 0.007 and surf["accuracy_rel"] < 0.8 * base["accuracy_rel"], \
        (surf, base)
    assert surf["completeness"] > 0.47, surf
