"""Active scanning on analytic scenes (a sphere on a desk, ray-cast in numpy).

Accuracy is the distance of each result point to the true sphere (exact, not to surface
samples), as a fraction of the sphere's bounding-box diagonal, 90 % quantile.
"""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.active import patterns as pat
from ..scenes import active as syn
from scanlab.core.active.geometry import column_planes, fit_plane, ray_plane
from scanlab.core.active.laser import stripe_centres
from scanlab.core.active.shadow import shadow_times
from scanlab.core.active.tof import measure_range, range_noise
from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.errors import CaptureError, InputError


def acc90(scene, cap, points):
    d = syn.sphere_distance(scene, points)
    return float(np.quantile(d, 0.9) / cap.diagonal)


def test_registered():
    names = {m.name for m in registry.methods(family="active")}
    assert names == {"gray_code", "phase_shift", "laser", "shadow_scan", "tof",
                     "spacetime_stereo"}
    for kind in ("structured_light", "laser_sheet", "shadow", "tof", "spacetime"):
        assert kind in registry.rigs()
        assert registry.methods(rig=kind)


def test_gray_code_roundtrip():
    i = np.arange(1024)
    g = pat.gray_encode(i)
    assert np.array_equal(pat.gray_decode(g), i)
    # neighbouring codes differ in exactly one bit (numpy >= 2 has bitwise_count)
    assert np.all(np.bitwise_count(g[1:] ^ g[:-1]) == 1)
    # images of the patterns decode back to the columns exactly
    W, H = 200, 3
    seq = pat.structured_light_sequence(W, H, axes=("x",), phase_shifts=0)
    imgs = {tuple(sorted(k.items())): pat.pattern_image(k, W, H) for k in seq}
    pos = np.stack([pat.pattern_image(k, W, H) for k in seq if k["pattern"] == "gray"
                    and not k["inverse"]])
    neg = np.stack([pat.pattern_image(k, W, H) for k in seq if k["pattern"] == "gray"
                    and k["inverse"]])
    code, valid, margin = pat.decode_gray(0.1 + 0.8 * pos, 0.1 + 0.8 * neg,
                                          np.full((H, W), 0.9, np.float32),
                                          np.full((H, W), 0.1, np.float32))
    assert valid.all() and np.array_equal(code[0], np.arange(W)) and len(imgs) == len(seq)
    # unlit pixels are masked
    code, valid, _ = pat.decode_gray(pos * 0, neg * 0, np.zeros((H, W)), np.zeros((H, W)))
    assert not valid.any()


def test_phase_decoding_subpixel():
    u = np.linspace(0, 63.9, 500)[None, :]
    P, N = 16.0, 4
    imgs = np.stack([0.3 + 0.2 * np.cos(2 * np.pi * u / P - 2 * np.pi * k / N) for k in range(N)])
    uw, mod = pat.decode_phase(imgs, P)
    got = pat.unwrap_with_gray(uw, np.floor(u + 0.5), P)
    assert np.abs(got - u).max() < 1e-9
    assert np.allclose(mod, 0.2 / 0.3)
    with pytest.raises(InputError):
        pat.decode_phase(imgs[:2], P)


def test_ray_plane_and_fit_plane():
    pl = np.array([0.0, 0.0, 1.0, -2.0])
    X = ray_plane(np.zeros((2, 3)), np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), pl)
    assert np.allclose(X[0], [0, 0, 2]) and np.isnan(X[1]).all()
    rng = np.random.default_rng(0)
    P = rng.normal(size=(50, 3))
    P[:, 2] = 0.5 * P[:, 0] + 1.0
    fit, rms = fit_plane(P)
    assert rms < 1e-12 and abs(abs(fit[:3] @ np.array([0.5, 0, -1]) / np.sqrt(1.25)) - 1) < 1e-9
    R, t = look_at((0, -1, 0), (0, 0, 0))
    proj = Camera("p", 64, 48, intrinsics(64, 48, 80.0), R, t)
    cp = column_planes(proj, [10.3])[0]
    o, d = proj.pixel_rays(np.array([[10.3, 5.0], [10.3, 40.0]]))
    assert np.abs((o + 0.7 * d) @ cp[:3] + cp[3]).max() < 1e-12


@pytest.fixture(scope="module")
def sl_capture():
    return syn.structured_light_capture()


def test_gray_code_and_phase_shift(sl_capture):
    scene = syn.sphere_on_desk()
    g = registry.get("gray_code")
    pc = g.run(sl_capture, g.resolve())
    assert len(pc) > 0.9 * sl_capture.gt("camera", "mask").sum()
    assert acc90(scene, sl_capture, pc.points) < 0.005  # integer columns: ~0.33 %
    ph = registry.get("phase_shift")
    pc = ph.run(sl_capture, ph.resolve())
    assert len(pc) > 0.9 * sl_capture.gt("camera", "mask").sum()
    assert acc90(scene, sl_capture, pc.points) < 0.001  # target: under 0.1 % (measured ~0.03 %)
    # normals point out of the sphere
    n = pc.normals
    radial = pc.points - scene.spheres[0][0]
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    ok = np.linalg.norm(n, axis=1) > 0.5
    assert np.median(np.sum(n[ok] * radial[ok], axis=1)) > 0.99
    assert pc.colors.shape == pc.points.shape


def test_gray_code_rows_midpoint():
    cap = syn.structured_light_capture(axes=("x", "y"), phase_shifts=0)
    g = registry.get("gray_code")
    pc = g.run(cap, g.resolve({"use_rows": True}))
    assert acc90(syn.sphere_on_desk(), cap, pc.points) < 0.006


def test_structured_light_errors(sl_capture):
    from scanlab.core.capture import Capture
    bad = Capture("structured_light", sl_capture.cameras, sl_capture.frames, projector=None,
                  arrays=sl_capture._arrays)
    with pytest.raises(CaptureError, match="projector"):
        registry.get("gray_code").run(bad, registry.get("gray_code").resolve())
    nophase = Capture("structured_light", sl_capture.cameras,
                      [f for f in sl_capture.frames if f["pattern"] != "phase"],
                      projector=sl_capture.projector, arrays=sl_capture._arrays)
    with pytest.raises(CaptureError, match="phase"):
        registry.get("phase_shift").run(nophase, registry.get("phase_shift").resolve())


def test_stripe_centres_subpixel():
    x = np.arange(64)
    rows = []
    truth = 20.0 + 0.37 * np.arange(10)
    for c in truth:
        rows.append(np.exp(-0.5 * ((x - c) / 0.9) ** 2))
    img = np.array(rows, np.float32)
    for est in ("centroid", "gaussian"):
        uv, _ = stripe_centres(img, 0.1, estimator=est)
        assert np.abs(uv[:, 0] - truth).max() < 0.02
        assert np.array_equal(uv[:, 1], np.arange(10))
    uv, _ = stripe_centres(img.T, 0.1, along="columns")
    assert np.abs(uv[:, 1] - truth).max() < 0.02


def test_stripe_centres_albedo():
    """A point-sampled Gaussian stripe (sigma 0.6 px, as the laser_sheet rig renders it) on a
    texture whose albedo changes by up to 4x from pixel to pixel: located on the residual
    divided by the albedo, the Gaussian fit is exact; on the residual it is pulled by tenths
    of a pixel. A stripe cut on one side gives no Gaussian centre."""
    rng = np.random.default_rng(3)
    H, W = 200, 48
    truth = 20.0 + rng.random(H) * 4.0
    x = np.arange(W)[None, :]
    albedo = (0.2 + 0.8 * rng.random((H, W))).astype(np.float32)
    img = (albedo * np.exp(-0.5 * ((x - truth[:, None]) / 0.6) ** 2)).astype(np.float32)
    uv, _ = stripe_centres(img, 0.05, 0.0, estimator="gaussian", albedo=albedo)
    assert len(uv) == H and np.abs(uv[:, 0] - truth).max() < 1e-3
    plain, _ = stripe_centres(img, 0.05, 0.0, estimator="gaussian")
    assert np.quantile(np.abs(plain[:, 0] - truth[plain[:, 1].astype(int)]), 0.9) > 0.1
    cut = img.copy()
    cut[:, 22:] = 0.0  # e.g. the silhouette: nothing lit right of column 21
    uv, _ = stripe_centres(cut, 0.05, 0.0, estimator="gaussian", albedo=albedo)
    whole = np.rint(truth) <= 20  # the peak and both its neighbours are left
    assert np.array_equal(uv[:, 1], np.nonzero(whole)[0])
    assert np.abs(uv[:, 0] - truth[whole]).max() < 1e-3
    with pytest.raises(InputError, match="albedo"):
        stripe_centres(img, albedo=albedo[:, :10])


@pytest.fixture(scope="module")
def laser_capture():
    return syn.laser_capture()


@pytest.mark.parametrize("estimator", ["centroid", "gaussian"])
def test_laser_rig_planes(laser_capture, estimator):
    m = registry.get("laser")
    pc = m.run(laser_capture, m.resolve({"estimator": estimator}))
    assert len(pc) > 1000
    assert acc90(syn.sphere_on_desk(back_wall=0.15), laser_capture, pc.points) < 0.001


def test_laser_calibrated_planes(laser_capture):
    m = registry.get("laser")
    pc = m.run(laser_capture, m.resolve({"plane_source": "calibrate"}))
    assert pc.extras["frames_skipped"] <= 6 and len(pc) > 800
    ang = [np.degrees(np.arccos(min(1.0, abs(plane[:3] @ np.asarray(
        laser_capture.frames[i]["plane"])[:3])))) for i, plane in pc.extras["calibrated_planes"]]
    assert np.median(ang) < 0.1 and max(ang) < 1.5
    assert acc90(syn.sphere_on_desk(back_wall=0.15), laser_capture, pc.points) < 0.001


def test_shadow_times_interpolate():
    T = 20
    true = np.array([[3.25, 7.5, 12.9]])
    t = np.arange(T)[:, None, None]
    # linear ramp into the shadow over 2 frames, back out after 4
    I = np.clip((true[None] + 1.0 - t) / 2.0, 0, 1) + np.clip((t - true[None] - 4.0) / 2, 0, 1)
    I = 0.2 + 0.6 * np.clip(I, 0, 1)
    ts, lo, hi = shadow_times(I.astype(np.float32), 0.1)
    assert np.allclose(ts, true, atol=1e-5)


@pytest.fixture(scope="module")
def shadow_capture():
    return syn.shadow_capture(texture=0.6)


def test_shadow_scan(shadow_capture):
    scene = syn.sphere_on_desk(back_wall=0.2)
    m = registry.get("shadow_scan")
    two = m.run(shadow_capture, m.resolve({"planes": "two_planes"}))
    assert len(two) > 1000
    assert acc90(scene, shadow_capture, two.points) < 0.003  # target 0.3 % (measured ~0.15 %)
    lamp = m.run(shadow_capture, m.resolve({"planes": "lamp"}))
    assert len(lamp) > 1500
    assert acc90(scene, shadow_capture, lamp.points) < 0.003  # measured ~0.14 %


def test_shadow_scan_lamp_at_camera_centre(shadow_capture):
    """Every shadow plane through a lamp at the camera centre contains the camera's rays: the
    method says so and names the fix (planes=two_planes) instead of returning no points."""
    import copy
    cap = copy.copy(shadow_capture)
    centre = cap.camera().center
    # within 1e-6 of the diagonal of the centre counts as at it
    cap.lights = [dict(shadow_capture.lights[0],
                       position=(centre + 0.5e-6 * cap.diagonal).tolist())]
    m = registry.get("shadow_scan")
    with pytest.raises(InputError, match="lamp .* camera .* centre.*planes=two_planes"):
        m.run(cap, m.resolve({"planes": "lamp"}))


# --- time of flight: a sensor simulation on the true depth (core/active/tof.py) -------------
# The method does not reconstruct from a rendered signal: it turns the capture's true depth
# into ranges and adds a sensor's timing noise. These tests check that simulation against
# models of their own: the range along each pixel's ray to the analytic sphere, the speed of
# light written here, a Gaussian of the jitter's width (Kolmogorov-Smirnov), the bins of a
# time-to-digital converter, and the wrap of a continuous-wave phase.

C_LIGHT = 299_792_458.0  # m/s


@pytest.fixture(scope="module")
def tof_scene():
    return syn.sphere_on_desk(), syn.tof_capture()


def _tof(cap, **params):
    m = registry.get("tof")
    return m.run(cap, m.resolve(params))


def _sphere_range(scene, cam, offset=(0.0, 0.0)):
    """(H, W) range (m) along the ray through each pixel's centre + ``offset`` (pixels) to the
    first sphere, NaN where it misses."""
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    o, d = cam.pixel_rays(np.stack([uu.ravel() + offset[0], vv.ravel() + offset[1]], axis=1))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    c, r = scene.spheres[0]
    b = np.sum(d * (o - c), axis=1)
    disc = b ** 2 - (np.sum((o - c) ** 2, axis=1) - r ** 2)
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    return np.where(disc > 0, t, np.nan).reshape(cam.height, cam.width)


def _interior(mask):
    """The mask less its one-pixel rim (the true depth there is one sub-pixel sample's)."""
    from scipy import ndimage
    return ndimage.binary_erosion(mask, np.ones((3, 3), bool))


def test_tof_noise_free_ranges_are_the_rays_to_the_sphere(tof_scene):
    scene, cap = tof_scene
    r = _tof(cap, jitter_ps=0.0)
    cam = cap.camera()
    inner = _interior(r.valid())
    assert inner.sum() > 0.8 * cap.gt("camera", "mask").sum()
    # the synthetic capture's true depth of a pixel is its sub-pixel sample at (-1/4, +1/4)
    # of a pixel (2 x 2 samples, tests/scenes/active.py): the model casts the same ray
    truth = _sphere_range(scene, cam, (-0.25, 0.25))
    err = np.abs(r.extras["range"] - truth)[inner]
    # measured: 90 % within 0.11 mm, max 0.15 mm (the ray's length per unit depth is taken
    # at the pixel centre, not at the sample)
    assert np.quantile(err, 0.9) < 2e-4 and err.max() < 1e-3
    # the baseline, the depth read as the range (the ray's length per unit depth left out),
    # is off by 7.0 mm for 90 % of the pixels
    depth = cap.gt("camera", "depth")
    assert np.quantile(np.abs(depth - truth)[inner], 0.9) > 5 * np.quantile(err, 0.9)


def test_tof_jitter_is_gaussian_of_the_stated_width(tof_scene):
    from scipy import stats
    _, cap = tof_scene
    exact = _tof(cap, jitter_ps=0.0).extras["range"]
    for jitter in (20.0, 5.0):
        r = _tof(cap, jitter_ps=jitter)
        ok = r.valid()
        e = (r.extras["range"] - exact)[ok]
        sigma = C_LIGHT * jitter * 1e-12 / 2.0  # one way: half the round trip; 20 ps: 3.0 mm
        p = stats.kstest(e / sigma, "norm").pvalue
        # measured (seed 0): p = 0.083, standard deviation 0.994 sigma, for both widths
        assert p > 1e-3 and abs(e.std() / sigma - 1.0) < 0.03, (jitter, p, e.std() / sigma)
        # independent from pixel to pixel: neighbours along a row are uncorrelated
        img = np.where(ok, r.extras["range"] - exact, np.nan)
        a, b = img[:, :-1].ravel(), img[:, 1:].ravel()
        both = np.isfinite(a) & np.isfinite(b)
        assert abs(np.corrcoef(a[both], b[both])[0, 1]) < 0.05  # measured 0.004
    assert abs(range_noise(20.0) - C_LIGHT * 20e-12 / 2) < 1e-9


def test_tof_bins_put_the_round_trip_on_bin_centres(tof_scene):
    _, cap = tof_scene
    exact = _tof(cap, jitter_ps=0.0).extras["range"]
    r = _tof(cap, jitter_ps=0.0, bin_ps=50.0)
    ok = r.valid()
    bins = 2.0 * r.extras["range"][ok].astype(np.float64) / C_LIGHT / 50e-12
    assert np.abs(bins - np.floor(bins) - 0.5).max() < 1e-3  # measured 4e-6 (float32 ranges)
    err = (r.extras["range"] - exact)[ok]
    half = C_LIGHT * 50e-12 / 4.0  # half a bin of round-trip time, in range: 3.7 mm
    assert np.abs(err).max() <= half * 1.001
    # the true ranges spread over many bins: the error is uniform over the bin (std b / sqrt 12)
    assert abs(err.std() / (2 * half / np.sqrt(12.0)) - 1.0) < 0.05  # measured 0.982


def test_tof_continuous_wave_wraps_at_half_the_modulation_wavelength(tof_scene):
    _, cap = tof_scene
    exact = _tof(cap, jitter_ps=0.0).extras["range"].astype(np.float64)
    f = 300.0e6  # 300 MHz: the range wraps at 0.5 m, inside the 0.5-0.7 m of the scene
    r = _tof(cap, jitter_ps=0.0, modulation_mhz=f / 1e6)
    wrap = C_LIGHT / (2.0 * f)
    assert r.extras["unambiguous_range"] == pytest.approx(wrap, rel=1e-12)
    ok = r.valid()
    assert np.any(exact[ok] > wrap)  # some pixels are beyond one wrap
    np.testing.assert_allclose(r.extras["range"][ok], np.mod(exact[ok], wrap), atol=1e-5)
    rr = measure_range(np.array([1.0, 4.0]), 0.0, 0.0, 50.0)
    np.testing.assert_allclose(rr, [1.0, 4.0 - C_LIGHT / (2 * 50e6)], atol=1e-9)


def test_tof_confidence_follows_the_amplitude(tof_scene):
    _, cap = tof_scene
    r = _tof(cap)
    ok = r.valid()
    amp = cap.image(cap.frames_of("camera")[0], gray=True)[ok]
    conf = r.extras["confidence"][ok]
    order = np.argsort(amp)
    assert np.all(np.diff(conf[order]) >= -1e-6)  # brighter returns: more confident
    assert 0.0 < conf.min() <= conf.max() < 1.0
    r = _tof(cap, min_confidence=0.9)
    assert 0 < r.valid().sum() < cap.gt("camera", "mask").sum()
    assert np.nanmin(r.extras["confidence"][r.valid()]) >= 0.9


def test_spacetime_beats_ssd_on_grey():
    from scanlab.core.results import DepthMap
    from scanlab.core.stereo.pipeline import disparity_range
    from scanlab.core.stereo.rectify import rectify_pair, to_original_left
    scene = syn.sphere_on_desk()
    cap = syn.spacetime_capture(patterns=16, block=3)
    m = registry.get("spacetime_stereo")
    r = m.run(cap, m.resolve({"window": 3}))
    assert r.valid().sum() > 0.9 * cap.gt("left", "mask").sum()
    st = acc90(scene, cap, r.to_points().points)
    assert st < 0.006  # target 0.5 %; measured ~0.50 % here
    # plain SSD on the same grey sphere under uniform light fails
    flat = syn.structured_light_capture(scene=scene, camera=cap.camera("left"),
                                        projector=None, phase_shifts=0, axes=("x",))
    flat_r = syn.structured_light_capture(scene=scene, camera=cap.camera("right"),
                                          projector=None, phase_shifts=0, axes=("x",))
    L = flat.image(flat.frames_of(cap.camera("left").name, pattern="white")[0], gray=True)
    R = flat_r.image(flat_r.frames_of(cap.camera("right").name, pattern="white")[0], gray=True)
    rp = rectify_pair(cap.camera("left"), cap.camera("right"), L, R)
    lo, hi = disparity_range(rp, cap.bounds)
    ssd = registry.get("ssd")
    disp = ssd.pair(rp.left, rp.right, lo, hi, ssd.resolve({"check_rectified": False}))
    depth, _ = to_original_left(rp, disp)
    dm = DepthMap(depth, cap.camera("left"), mask=cap.gt("left", "mask"))
    assert acc90(scene, cap, dm.to_points().points) > 2 * st


# --- merging sweeps ---------------------------------------------------------------------------
def _partial_scans(n=20000, views=4, noise=0.0005, seed=0):
    from ..scenes.surface import bumpy_object, scan_of
    pts, nrm = bumpy_object(n, scale=0.5)
    rng = np.random.default_rng(seed)
    scans, eyes = [], []
    for k in range(views):
        a = 2 * np.pi * k / views
        v = np.array([np.cos(a) * np.cos(0.35), np.sin(a) * np.cos(0.35), np.sin(0.35)])
        sel = scan_of(pts, nrm, v, min_cos=0.2)
        sel = sel[rng.random(len(sel)) < 0.7]  # each sweep samples the surface differently
        scans.append(pts[sel] + nrm[sel] * rng.normal(0, noise, (len(sel), 1)))
        eyes.append(3.0 * v)
    return pts, nrm, scans, eyes


def test_merge_sweeps_consistency():
    from scanlab.core.active.merge import merge_sweeps
    from scipy.spatial import cKDTree
    truth, tnrm, scans, eyes = _partial_scans()
    diag = float(np.linalg.norm(truth.max(0) - truth.min(0)))
    # a bad patch in sweep 0 (a reflection's stripes): 3 % of the diagonal off the surface where
    # sweep 1 sees the surface too
    overlap = cKDTree(scans[1]).query(scans[0])[0] < 0.003 * diag
    bad = np.flatnonzero(overlap)[:150]
    scans[0] = scans[0].copy()
    scans[0][bad] += 0.03 * diag * (scans[0][bad] / np.linalg.norm(scans[0][bad], axis=1,
                                                                    keepdims=True))
    out = merge_sweeps(scans, eyes, tolerance=0.004 * diag)
    dropped_bad = ~out["keep"][0][bad]
    assert dropped_bad.mean() > 0.9
    good = [np.setdiff1d(np.arange(len(s)), bad) if i == 0 else np.arange(len(s))
            for i, s in enumerate(scans)]
    kept_good = np.concatenate([k[g] for k, g in zip(out["keep"], good)])
    assert kept_good.mean() > 0.98
    # the merged cloud covers what the sweeps saw together; one sweep alone covers far less
    seen = np.unique(np.concatenate([cKDTree(truth).query(s)[1] for s in scans]))
    comp = np.mean(cKDTree(out["points"]).query(truth[seen])[0] <= 0.01 * diag)
    single = np.mean(cKDTree(scans[0]).query(truth[seen])[0] <= 0.01 * diag)
    assert comp > 0.97 and single < 0.5
    err = cKDTree(truth).query(out["points"])[0]
    assert np.quantile(err, 0.9) < 0.002 * diag
    # normals face out of the object (each sweep's toward its own sensor)
    idx = cKDTree(truth).query(out["points"])[1]
    assert np.median(np.sum(out["normals"] * tnrm[idx], axis=1)) > 0.98


def test_merge_sweeps_icp_refines_a_turned_sweep():
    from scanlab.core.active.merge import merge_sweeps
    from scanlab.core.surface._common import rotation_angle_deg
    from scipy.spatial import cKDTree
    truth, _, scans, eyes = _partial_scans(views=4, noise=0.0)
    diag = float(np.linalg.norm(truth.max(0) - truth.min(0)))
    a = np.radians(1.5)  # a turntable angle 1.5 degrees off, plus an axis offset
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    off = np.array([0.004, -0.002, 0.0])
    scans[2] = scans[2] @ R.T + off
    plain = merge_sweeps(scans, eyes, tolerance=0.004 * diag)
    fixed = merge_sweeps(scans, eyes, tolerance=0.004 * diag, align="icp")
    T = fixed["transforms"][2]
    assert rotation_angle_deg(T[:3, :3] @ R) < 0.1
    err_plain = cKDTree(truth).query(plain["points"])[0]
    err_fixed = cKDTree(truth).query(fixed["points"])[0]
    assert np.quantile(err_fixed, 0.9) < 0.002 * diag < np.quantile(err_plain, 0.99)
    with pytest.raises(InputError):
        merge_sweeps(scans, eyes[:2], tolerance=0.01)
