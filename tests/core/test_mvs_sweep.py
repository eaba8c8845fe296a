"""Multi-baseline stereo, plane sweep and depth-map fusion on synthetic ray-cast captures.

Scenes: a ball in front of a wall painted with stripes of a 5.8 px period plus a weak aperiodic
texture, seen by a 5-camera stereo array (160x120, baseline 0.12 m at 3 m, image noise 0.03);
the textured sphere with a pit (tests/scenes/multiview.py) seen by a ring of 12 cameras at
128x96. Tolerances are stated with each check, above the figures measured when written.
"""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.errors import CancelledError, InputError, MemoryLimitError
from scanlab.core.metrics import accuracy_completeness
from ..scenes.stereo_array import array_capture
from scanlab.core.multiview.fusion import depth_normals, fuse_depth_maps
from scanlab.core.multiview.multibaseline import baseline_curves, check_parallel
from ..scenes.multiview import SpherePit, synthetic_capture
from scanlab.core.results import DepthMap


def _run(name, capture, progress=None, cancelled=None, **overrides):
    m = registry.get(name)
    return m.run(capture, m.resolve(overrides), progress=progress, cancelled=cancelled)


@pytest.fixture(scope="module")
def array():
    return array_capture(baseline=0.12, noise=0.03)


@pytest.fixture(scope="module")
def ring():
    return synthetic_capture(SpherePit(pit_radius=0.5), rings=((12, 30.0),), width=128,
                             height=96)


@pytest.fixture(scope="module")
def multibaseline(array):
    return _run("multibaseline", array)


def test_registered():
    mb, ps = registry.get("multibaseline"), registry.get("plane_sweep")
    assert mb.rigs == ("stereo_array",) and mb.result == "depth"
    assert set(ps.rigs) == {"ring", "turntable", "stereo_array"} and ps.result == "points"
    params = {p.name: p for p in registry.rig("stereo_array")["params"]}
    assert params["cameras"].default == 5 and "baseline" in params


def _bad_rate(disparity, gt_disparity, mask, threshold):
    err = np.abs(disparity - gt_disparity)[mask]
    return float(np.mean(~(err <= threshold)))  # no estimate counts as bad


def test_multibaseline_beats_two_view_ssd_on_the_same_reference(array, multibaseline):
    ref = array.cameras[0]
    gt = array.gt(ref.name, "depth")
    mask = array.gt(ref.name, "mask")
    f, b = ref.K[0, 0], 0.12
    gt_disp = f * b / gt  # disparity of the shortest baseline
    mb_disp = f * b / multibaseline.depth
    assert np.allclose(multibaseline.disparity[mask], mb_disp[mask], rtol=1e-5)
    ssd = registry.get("ssd")
    p = ssd.resolve({})
    p["check_rectified"] = False
    rates = {}
    for k in (1, 2, 4):
        pair_disp = gt_disp * k
        lo = int(np.floor(np.nanmin(pair_disp[mask]))) - 2
        hi = int(np.ceil(np.nanmax(pair_disp[mask]))) + 2
        two_view = ssd.pair(array.image(0), array.image(k), lo, hi, p) / k
        rates[k] = [_bad_rate(two_view, gt_disp, mask, t) for t in (0.1, 1.0)]
    mb = [_bad_rate(mb_disp, gt_disp, mask, t) for t in (0.1, 1.0)]
    # measured (thresholds 0.1 and 1 px of the shortest baseline b): multibaseline 5.1 % and
    # 1.7 %; ssd on b 18 / 4.5 %, on 2b 10 / 1.9 %, on 4b 42 / 37 %. The precision of the
    # longest baseline without its ambiguity; at 1 px the pair 2b comes close (the errors
    # left are where the ball's limb is hidden from the farther cameras)
    for k, (fine, gross) in rates.items():
        assert mb[0] < 0.7 * fine, (k, mb, rates)
        assert mb[1] < gross + 0.003, (k, mb, rates)
    assert mb[1] < 0.5 * min(rates[1][1], rates[4][1])
    assert mb[0] < 0.07


def _deep_minima(curve, depth=0.3):
    """Local minima within ``depth`` of the way from the global minimum to the median."""
    lo, med = curve.min(), np.median(curve)
    return [j for j in range(1, len(curve) - 1) if curve[j] <= curve[j - 1]
            and curve[j] <= curve[j + 1] and curve[j] < lo + depth * (med - lo)]


def test_sssd_removes_the_ambiguity_of_a_repetitive_texture(array):
    ref = array.cameras[0]
    gt = array.gt(ref.name, "depth")
    ys, xs = np.nonzero(array.gt(ref.name, "mask"))
    x, y = int(xs.mean()), int(ys.mean())
    zetas, ssd, sssd, baselines = baseline_curves(array, (x, y), step=0.25, min_depth=2.0,
                                                  max_depth=5.0)
    assert ssd.shape == (4, len(zetas)) and np.all(np.diff(baselines) > 0)
    assert np.allclose(sssd, ssd.sum(axis=0))
    step = zetas[1] - zetas[0]
    # the longer baselines match the stripes at several inverse depths (measured 3 deep
    # minima each for 3b and 4b); the sum keeps one, at the true inverse depth
    assert len(_deep_minima(ssd[-1])) >= 2 and len(_deep_minima(ssd[-2])) >= 2
    minima = _deep_minima(sssd)
    assert len(minima) == 1
    assert abs(zetas[minima[0]] - 1.0 / gt[y, x]) < 2 * step


def test_multibaseline_refuses_cameras_that_are_not_a_parallel_line(ring, array):
    with pytest.raises(InputError, match="turned .* use plane_sweep"):
        _run("multibaseline", ring)
    cams = list(array.cameras)
    moved = type(cams[2])(cams[2].name, cams[2].width, cams[2].height, cams[2].K, cams[2].R,
                          cams[2].t + np.array([0.0, 0.05, 0.0]))
    with pytest.raises(InputError, match="not along its x axis"):
        check_parallel(cams[0], [cams[1], moved])


def test_plane_sweep_depth_map_of_one_reference(ring):
    messages = []
    res = _run("plane_sweep", ring, progress=lambda f, m: messages.append((f, m)),
               references="cam000")
    assert isinstance(res, DepthMap) and res.camera.name == "cam000"
    gt = ring.gt("cam000", "depth")
    known = ring.gt("cam000", "mask")
    have = known & np.isfinite(res.depth)
    err = np.abs(res.depth - gt)[have]
    # measured: 99.9 % of the object with depth, median error 0.35 % of the diagonal
    assert have.sum() > 0.85 * known.sum()
    assert np.median(err) < 0.006 * ring.diagonal
    fractions = [f for f, _ in messages]
    assert fractions == sorted(fractions) and any("plane" in m for _, m in messages)


def test_plane_sweep_regularized_by_graph_cuts():
    # noisy images and a 3x3 window: winner-take-all is noisy, the smoothness term helps
    cap = array_capture(baseline=0.12, noise=0.1)
    gt = cap.gt("cam_00", "depth")
    known = cap.gt("cam_00", "mask")

    def median_error(**overrides):
        res = _run("plane_sweep", cap, references="cam_00", window=3, **overrides)
        return float(np.nanmedian(np.abs(res.depth - gt)[known]))
    # measured: median depth error 4.2 cm -> 2.6 cm (lam 0.3). On the clean, strongly slanted
    # sphere of the ring the same term flattens the surface and does worse: it is an option.
    assert median_error(regularize=True) < 0.8 * median_error()


def test_plane_sweep_fused_point_cloud(ring):
    res = _run("plane_sweep", ring)
    assert res.kind == "points" and len(res) > 5000
    assert np.allclose(np.linalg.norm(res.normals, axis=1), 1.0, atol=1e-6)
    assert res.colors.shape == res.points.shape and res.attributes["consistent"].min() >= 2
    r = accuracy_completeness(res.points, ring.surface_points(), ring.diagonal)
    # 12 views of 128x96: measured accuracy 0.79 % of the diagonal, completeness 62 %
    # (the figure, 24 views of 320x240: bench/bench_mvs_sweep.py)
    assert r["accuracy_rel"] < 0.01, r
    assert r["completeness"] > 0.5, r
    # normals point outwards (the sphere's centre is the origin, the pit's at (0, 0, 1.1))
    outward = np.einsum("ij,ij->i", res.normals, res.points)
    assert np.mean(outward > 0) > 0.9


def _truth_maps(capture, noisy=None):
    maps = []
    for cam in capture.cameras:
        d = capture.gt(cam.name, "depth").copy()
        if cam.name == noisy:
            d *= 1.05  # a map 5 % off: consistent with no other
        maps.append(DepthMap(d, cam, colors=capture.image(capture.frames_of(cam.name)[0])))
    return maps


def test_fusion_of_true_depth_maps(ring):
    maps = _truth_maps(ring, noisy="cam005")
    cloud = fuse_depth_maps(maps, min_consistent=2)
    scene = SpherePit(pit_radius=0.5)
    # points on the true surface: a pixel's footprint is about 3 cm; measured 99 % within
    # 1.6 mm, all within 5 mm (averages across the pit's rim)
    sd = np.abs(scene.sdf(cloud.points))
    assert np.quantile(sd, 0.99) < 3e-3 and sd.max() < 0.01
    # normals from the depth gradients agree with the analytic ones (sphere part)
    on_sphere = np.linalg.norm(cloud.points - np.array([0.0, 0.0, 1.1]), axis=1) > 0.55
    true_n = cloud.points[on_sphere] / np.linalg.norm(cloud.points[on_sphere], axis=1,
                                                      keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.sum(cloud.normals[on_sphere] * true_n, axis=1),
                                       -1, 1)))
    assert np.median(ang) < 2.0 and np.quantile(ang, 0.9) < 6.0
    # each surface pixel once: fewer points than valid pixels, none from the corrupted map
    valid = sum(int(m.valid().sum()) for m in maps)
    assert len(cloud) < 0.5 * valid
    # the corrupted map comes first, but almost none of it agrees with its neighbours: a
    # few grazing rays into the pit whose 5 % longer ray still meets the surface (measured
    # 134 of 5330 pixels); every fused point lies within 2 cm (a pixel is 3 cm) of the surface
    with_bad = fuse_depth_maps([maps[5], maps[4], maps[6]], min_consistent=1)
    without = fuse_depth_maps([maps[4], maps[6]], min_consistent=1)
    assert len(without) > 1000 and len(with_bad) - len(without) < 0.05 * maps[5].valid().sum()
    assert np.abs(scene.sdf(with_bad.points)).max() < 0.02
    # per-map normals are unit length and face the camera
    n = depth_normals(maps[0])
    ok = np.isfinite(n[:, :, 0])
    pts = maps[0].camera.backproject(maps[0].depth)[ok]
    assert np.all(np.einsum("ij,ij->i", n[ok], maps[0].camera.center - pts) > 0)


def test_fusion_input_errors(ring):
    maps = _truth_maps(ring)[:3]
    with pytest.raises(InputError, match="at least 2 depth maps"):
        fuse_depth_maps(maps[:1])
    with pytest.raises(InputError, match="min_consistent must be between 1 and 2"):
        fuse_depth_maps(maps, min_consistent=3)
    with pytest.raises(InputError, match="not a DepthMap"):
        fuse_depth_maps([maps[0], "depth.pfm"])


def test_plane_sweep_errors_limits_and_cancellation(ring, monkeypatch):
    with pytest.raises(InputError, match="references='nope' is not 'all'"):
        _run("plane_sweep", ring, references="nope")
    with pytest.raises(InputError, match="between 1 and the 12 cameras"):
        _run("plane_sweep", ring, references="40")
    with pytest.raises(CancelledError):
        _run("plane_sweep", ring, references="1", cancelled=lambda: True)
    with pytest.raises(CancelledError):
        _run("multibaseline", array_capture(n=3, width=48, height=36), cancelled=lambda: True)
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "1")
    with pytest.raises(MemoryLimitError, match="plane-sweep cost volume"):
        _run("plane_sweep", ring, references="1")
    with pytest.raises(MemoryLimitError, match="SSSD volume"):
        _run("multibaseline", array_capture(n=3, width=160, height=120))
