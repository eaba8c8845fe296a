"""Two-view stereo foundation: ssd, evaluation, rectification, the capture adapter, bad input."""


import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.errors import InputError, ScanLabError
from scanlab.core.stereo.evaluate import bad_pixel_rate, error_image, evaluate, load_middlebury
from scanlab.core.stereo.rectify import (depth_resolution, disparity_to_depth, is_rectified,
                                         rectify_pair)

from . import test_stereo_synth as stereo_synth


@pytest.fixture(scope="module")
def ssd():
    return registry.get("ssd")


@pytest.fixture(scope="module")
def cones(data_dir):
    return load_middlebury(data_dir / "middlebury-cones")


def _shifted(shift, h=60, w=120, seed=0, channels=None):
    rng = np.random.default_rng(seed)
    shape = (h, w + shift) if channels is None else (h, w + shift, channels)
    img = rng.random(shape).astype(np.float32)
    return img[:, :w], img[:, shift:shift + w]   # left(x) = right(x - shift)


@pytest.mark.parametrize("shift", [0, 5, 13])
def test_ssd_recovers_integer_shift_exactly(ssd, shift):
    left, right = _shifted(shift)
    d = ssd.pair(left, right, 0, 20, ssd.resolve({"check_rectified": False,
                                                  "subpixel": False}))
    assert d.dtype == np.float32 and d.shape == left.shape
    # every pixel whose window sees valid right pixels (x >= shift + window radius)
    np.testing.assert_array_equal(d[:, shift + 4:], np.float32(shift))
    # with sub-pixel refinement the parabola moves a noise texture's winner by < 0.25 px
    ds = ssd.pair(left, right, 0, 20, ssd.resolve({"check_rectified": False}))
    assert np.abs(ds[:, shift + 4:] - shift).max() < 0.25


def test_ssd_colour_and_window_sizes(ssd):
    left, right = _shifted(7, channels=3)
    for window in (3, 5, 15):
        d = ssd.pair(left, right, 2, 30, ssd.resolve({"window": window, "subpixel": False,
                                                      "check_rectified": False}))
        np.testing.assert_array_equal(d[:, 7 + window:], np.float32(7))


def test_ssd_on_cones_nonocc_bad1(ssd, cones):
    d = ssd.pair(cones["left"], cones["right"], 0, 63, ssd.resolve({}))
    rate = bad_pixel_rate(d, cones["gt"], cones["nonocc"], 1.0)
    # measured 13.2 % (9x9 colour SSD, sub-pixel, no post-processing); StereoBM gives 20.0 %
    assert rate < 0.145
    e = evaluate(d, cones["gt"], cones["nonocc"], 1.0)
    assert e["bad_all"] >= e["bad_nonocc"] and e["invalid"] == 0.0


def test_lr_check_and_fill(ssd, cones):
    p = ssd.resolve({"lr_check": True, "fill": "none"})
    d = ssd.pair(cones["left"], cones["right"], 0, 63, p)
    assert 0.05 < np.isnan(d).mean() < 0.4     # occlusions and mismatches are dropped
    filled = ssd.pair(cones["left"], cones["right"], 0, 63, ssd.resolve({"lr_check": True}))
    assert np.isfinite(filled).all()
    assert bad_pixel_rate(filled, cones["gt"], cones["nonocc"]) < 0.12   # measured 10.5 %


def test_evaluate_counts_invalid_as_bad():
    gt = np.full((10, 10), 5.0, np.float32)
    gt[0, 0] = np.nan                                   # unknown: left out
    d = gt.copy()
    d[1, :5] = 7.0                                       # 5 bad
    d[2, :3] = np.nan                                    # 3 invalid
    assert bad_pixel_rate(d, gt, threshold=1.0) == pytest.approx(8 / 99)
    assert bad_pixel_rate(d, gt, threshold=2.5) == pytest.approx(3 / 99)
    mask = np.zeros((10, 10), bool)
    mask[1] = True
    assert bad_pixel_rate(d, gt, mask) == pytest.approx(0.5)
    img = error_image(d, gt, 1.0)
    assert img.shape == (10, 10, 3) and img.dtype == np.float32
    assert bad_pixel_rate(d, gt, border=2) == pytest.approx(1 / 36)  # only d[2, 2] is left


def test_depth_error_model():
    z = np.array([1.0, 2.0, 4.0])
    dz = depth_resolution(z, focal=500.0, baseline=0.1, disparity_step=1.0)
    np.testing.assert_allclose(dz, z ** 2 / 50.0)
    # consistent with the exact depth change for one pixel of disparity, to first order
    d = 500 * 0.1 / z
    exact = disparity_to_depth(d - 0.01, 500, 0.1) - disparity_to_depth(d, 500, 0.1)
    np.testing.assert_allclose(exact, dz * 0.01, rtol=1e-3)


@pytest.mark.parametrize("toe_in", [0.0, 5.0])
def test_ssd_run_on_capture_recovers_depth(ssd, toe_in):
    cap = stereo_synth.capture(toe_in_deg=toe_in)
    res = ssd.run(cap, ssd.resolve({}))
    assert res.extras["rectified"] == (toe_in > 0)
    assert res.camera.name == "left" and res.depth.shape == (120, 160)
    assert res.mask is not None and res.colors is not None
    gt = cap.gt("left", "depth")
    # score the left pixels the right camera sees (5 px inside its image)
    uv, _ = cap.camera("right").project(cap.camera("left").backproject(gt).reshape(-1, 3))
    seen = ((uv[:, 0] > 5) & (uv[:, 0] < 155) & (uv[:, 1] > 5) & (uv[:, 1] < 115)).reshape(gt.shape)
    rel = (np.abs(res.depth - gt) / gt)[seen]
    valid = np.isfinite(rel)
    assert valid.mean() > 0.93
    assert np.median(rel[valid]) < 0.007            # measured 0.4 %
    assert np.mean(rel[valid] < 0.02) > 0.9
    # the depth resolution reported is Z^2 / (b f) for one pixel of disparity
    b, f = res.extras["baseline"], res.extras["focal_px"]
    ok = np.isfinite(res.depth)
    np.testing.assert_allclose(res.extras["depth_resolution"][ok],
                               (res.depth[ok] ** 2 / (b * f)), rtol=1e-4)


def test_rectification_aligns_rows():
    cap = stereo_synth.capture(toe_in_deg=8.0, yaw_right_deg=2.0)
    L, R = cap.image(0), cap.image(1)
    camL, camR = cap.camera("left"), cap.camera("right")
    assert not is_rectified(camL, camR)
    rp = rectify_pair(camL, camR, L, R)
    # a world point projects onto one row in both rectified cameras
    X = np.random.default_rng(1).uniform(-0.5, 0.5, (50, 3)) * [1, 0, 1]
    ul, _ = rp.camera_left.project(X)
    ur, _ = rp.camera_right.project(X)
    np.testing.assert_allclose(ul[:, 1], ur[:, 1], atol=1e-6)
    # and rectified cameras of a parallel pair are the cameras themselves
    par = stereo_synth.capture()
    assert is_rectified(par.camera("left"), par.camera("right"))


# ------------------------------------------------------------------ bad input
def test_bad_inputs(ssd):
    left, right = _shifted(3)
    p = ssd.resolve({"check_rectified": False})
    with pytest.raises(InputError, match="size"):
        ssd.pair(left, right[:, :-1], 0, 10, p)
    with pytest.raises(InputError, match="channel"):
        ssd.pair(np.dstack([left] * 3), right, 0, 10, p)
    with pytest.raises(InputError, match="wider than the image"):
        ssd.pair(left, right, 0, 200, p)
    with pytest.raises(InputError, match="below"):
        ssd.pair(left, right, 10, 5, p)
    with pytest.raises(InputError, match="empty"):
        ssd.pair(np.zeros((0, 5), np.float32), np.zeros((0, 5), np.float32), 0, 1, p)
    with pytest.raises(InputError, match="constant"):
        ssd.pair(np.full_like(left, 0.5), right, 0, 10, p)
    with pytest.raises(InputError, match="NaN"):
        bad = left.copy()
        bad[3, 3] = np.nan
        ssd.pair(bad, right, 0, 10, p)
    with pytest.raises(ScanLabError):
        ssd.resolve({"window": 0})


def test_unrectified_pair_is_detected(ssd, cones):
    left = cones["left"]
    right = np.roll(cones["right"], 9, axis=0)          # 9 pixels of vertical disparity
    with pytest.raises(InputError, match="rectified"):
        ssd.pair(left, right, 0, 63, ssd.resolve({}))
    # the real, rectified pair passes the same check
    ssd.pair(left, cones["right"], 0, 63, ssd.resolve({"window": 3}))


def test_triangulate_rectified_inverts_the_projection():
    """Points triangulated from a disparity image project back, through the pinhole model of
    core.camera, to their pixel in the left view and to the pixel shifted by the disparity in
    the right view (a translation of the baseline along x)."""
    from scanlab.core.camera import Camera, intrinsics
    from scanlab.core.stereo.triangulate import triangulate_rectified
    H, W, f, b = 30, 40, 50.0, 0.2
    K = intrinsics(W, H, f)
    left = Camera("left", W, H, K, np.eye(3), np.zeros(3))
    right = Camera("right", W, H, K, np.eye(3), np.array([-b, 0.0, 0.0]))
    disp = np.random.default_rng(0).uniform(2.0, 20.0, (H, W))
    pts = triangulate_rectified(disp, f, b, K[0, 2], K[1, 2]).reshape(-1, 3)
    v, u = np.mgrid[0:H, 0:W]
    uv_l, z = left.project(pts)
    uv_r, _ = right.project(pts)
    # to float32 depth precision (measured 1.1e-6 px, 6e-8 relative)
    np.testing.assert_allclose(uv_l, np.stack([u.ravel(), v.ravel()], 1), atol=1e-5)
    np.testing.assert_allclose(uv_r, np.stack([u.ravel() - disp.ravel(), v.ravel()], 1),
                               atol=1e-5)
    np.testing.assert_allclose(z, f * b / disp.ravel(), rtol=1e-6)
