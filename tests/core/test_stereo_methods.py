"""The two-view stereo family on the Middlebury copies (crops / small pairs), with tolerances
set a little above the measured rates, and the shared steps on synthetic data."""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.errors import InputError, ScanLabError
from scanlab.core.stereo.common import match_histogram
from scanlab.core.stereo.cost import COSTS, box_sum, cost_volume, min_filter_volume
from scanlab.core.stereo.dp import scanline_dp
from scanlab.core.stereo.evaluate import bad_pixel_rate, load_middlebury
from scanlab.core.stereo.postprocess import (dsi_slice, fill_occlusions, load_dsi, lr_check,
                                             median_filter, right_disparity, save_dsi,
                                             subpixel_refine, winner_take_all)
from scanlab.core.stereo.triangulate import (triangulate_midpoint, triangulate_points,
                                             triangulate_rectified)


@pytest.fixture(scope="module")
def tsukuba(data_dir):
    return load_middlebury(data_dir / "middlebury-tsukuba")


@pytest.fixture(scope="module")
def cones(data_dir):
    return load_middlebury(data_dir / "middlebury-cones")


@pytest.fixture(scope="module")
def adirondack(data_dir):
    """A 200-row crop of Adirondack with both right views (bad-2 scoring)."""
    d = load_middlebury(data_dir / "middlebury-adirondack")
    e = load_middlebury(data_dir / "middlebury-adirondack", right="right_exposure.png")
    sl = slice(150, 350)
    return {"left": d["left"][sl], "right": d["right"][sl], "right_exposure": e["right"][sl],
            "gt": d["gt"][sl], "nonocc": d["nonocc"][sl]}


def _rate(method, data, nd, params=None, right="right", t=1.0):
    m = registry.get(method)
    d = m.pair(data["left"], data[right], 0, nd - 1, m.resolve(params or {}))
    assert d.shape == data["gt"].shape and d.dtype == np.float32
    return bad_pixel_rate(d, data["gt"], data["nonocc"], t)


def _noise_pair(shift=6, h=48, w=96, seed=1):
    rng = np.random.default_rng(seed)
    img = rng.random((h, w + shift)).astype(np.float32)
    return img[:, :w], img[:, shift:shift + w]


# ------------------------------------------------------------------ registry
def test_methods_registered():
    names = {m.name for m in registry.methods(family="stereo")}
    assert {"ssd", "sad", "ncc", "census", "dp", "sgm", "coarse_to_fine", "variational"} <= names
    for n in ("ssd", "dp", "sgm", "coarse_to_fine", "variational"):
        m = registry.get(n)
        assert m.pair is not None and m.rigs == ("stereo",) and m.result == "depth"


# ------------------------------------------------------------------ costs
@pytest.mark.parametrize("cost", COSTS)
def test_cost_volume_minimum_at_true_shift(cost):
    left, right = _noise_pair()
    vol = cost_volume(left, right, 0, 15, cost, 5)
    assert vol.shape == (48, 96, 16) and vol.dtype == np.float32
    d, _ = winner_take_all(vol, 0, subpixel=False)
    assert (d[:, 10:] == 6).mean() > 0.99


def test_box_costs_match_brute_force():
    rng = np.random.default_rng(2)
    L = rng.random((20, 30, 3)).astype(np.float32)
    R = rng.random((20, 30, 3)).astype(np.float32)
    vol = cost_volume(L, R, 2, 6, "sad", 5)
    Lp = np.pad(L, ((2, 2), (2, 2), (0, 0)), mode="edge")
    for k, d in enumerate(range(2, 7)):
        xr = np.clip(np.arange(30) - d, 0, 29)
        e = np.abs(L - R[:, xr]).sum(axis=2)
        ep = np.pad(e, 2, mode="edge")
        ref = np.mean([ep[i:i + 20, j:j + 30] for i in range(5) for j in range(5)], axis=0)
        np.testing.assert_allclose(vol[:, :, k], ref, rtol=1e-4, atol=1e-5)
    del Lp
    # NCC is invariant to gain and offset of the right image
    v1 = cost_volume(L, R, 0, 4, "ncc", 5)
    v2 = cost_volume(L, 0.5 * R + 0.2, 0, 4, "ncc", 5)
    np.testing.assert_allclose(v1, v2, atol=2e-3)


def test_aggregation_options(cones):
    for agg, bound in (("gaussian", 0.12), ("shifted", 0.07)):
        rate = _rate("ssd", cones, 64, {"aggregation": agg})
        assert rate < bound, agg      # measured gaussian 11.0 %, shifted 6.1 % (box 11.8 %)


def test_shifted_windows_is_a_min_filter():
    rng = np.random.default_rng(3)
    v = rng.random((15, 17, 3)).astype(np.float32)
    out = min_filter_volume(v, 2)
    vp = np.pad(v, ((2, 2), (2, 2), (0, 0)), mode="edge")
    ref = np.min([vp[i:i + 15, j:j + 17] for i in range(5) for j in range(5)], axis=0)
    np.testing.assert_array_equal(out, ref)
    b = box_sum(v[:, :, 0].copy(), 1, 2)
    vp0 = np.pad(v[:, :, 0], ((2, 2), (1, 1)), mode="edge")
    np.testing.assert_allclose(b, sum(vp0[i:i + 15, j:j + 17] for i in range(5)
                                      for j in range(3)), rtol=1e-5)


# ------------------------------------------------------------------ shared steps
def test_lr_check_fill_median_subpixel_dsi(tmp_path):
    left, right = _noise_pair(shift=5)
    vol = cost_volume(left, right, 0, 12, "ssd", 5)
    dl, _ = winner_take_all(vol, 0, subpixel=False)
    dr = right_disparity(vol, 0)
    checked = lr_check(dl, dr, 0.5)
    assert np.isnan(checked[:, :3]).all() or np.isnan(checked[:, :3]).mean() > 0.5
    assert (checked[:, 12:] == 5).mean() > 0.99
    row = np.array([[np.nan, 3, np.nan, np.nan, 9, np.nan]], np.float32)
    np.testing.assert_array_equal(fill_occlusions(row), [[3, 3, 3, 3, 9, 9]])
    np.testing.assert_array_equal(fill_occlusions(row, "nearest"), [[3, 3, 3, 9, 9, 9]])
    full = np.array([[1, 2, 3]], np.float32)     # nothing to fill: an equal copy
    filled = fill_occlusions(full)
    np.testing.assert_array_equal(filled, full)
    assert filled is not full
    spike = np.full((5, 5), 2.0, np.float32)
    spike[2, 2] = 40
    assert median_filter(spike, 3)[2, 2] == 2.0
    sp = subpixel_refine(vol, dl, 0)
    assert np.abs(sp - dl).max() <= 0.5
    save_dsi(tmp_path / "dsi.npz", vol, 0)
    v2, d0 = load_dsi(tmp_path / "dsi.npz")
    np.testing.assert_array_equal(v2, vol)
    s = dsi_slice(vol, row=10)
    assert s.shape == (13, 96) and 0 <= s.min() and s.max() <= 1
    m = registry.get("ssd")
    d, extras = _match("ssd", left, right, {"save_dsi": True, "check_rectified": False})
    assert extras["dsi"].shape == (48, 96, 13)


def _match(name, left, right, params):
    from scanlab.core.stereo import local
    return local.match(left, right, 0, 12, name, params)


def test_histogram_equalisation_undoes_exposure():
    rng = np.random.default_rng(4)
    a = rng.random((40, 50)).astype(np.float32)
    b = (0.6 * a ** 1.3 + 0.05).astype(np.float32)   # another exposure / response
    np.testing.assert_allclose(match_histogram(b, a), a, atol=0.01)


# ------------------------------------------------------------------ methods on Middlebury
def test_local_costs_on_cones(cones):
    # measured (default window 9, histogram equalisation): ssd 11.8, sad 9.5, ncc 13.0,
    # census 5.2 % bad-1 nonocc; StereoBM 20.0 %, StereoSGBM 12.7 %
    bounds = {"ssd": 0.125, "sad": 0.10, "ncc": 0.14, "census": 0.06}
    for name, bound in bounds.items():
        assert _rate(name, cones, 64) < bound, name


def test_dp_on_tsukuba_and_cones_beats_ssd(tsukuba, cones):
    # measured: dp 2.8 % on Tsukuba (ssd 14.9 %), 4.2 % on Cones (ssd 11.8 %)
    dp_t = _rate("dp", tsukuba, 16)
    assert dp_t < 0.032
    assert dp_t < _rate("ssd", tsukuba, 16)
    dp_c = _rate("dp", cones, 64)
    assert dp_c < 0.05
    assert dp_c < _rate("ssd", cones, 64)


@pytest.mark.parametrize("name", ["dp", "sgm"])
def test_row_parallel_methods_give_the_same_result_on_one_and_two_threads(tsukuba, name):
    """dp runs its scanlines and sgm its rows and passes on all cores (prange); the result
    must not depend on the number of threads (bit for bit)."""
    import numba
    m = registry.get(name)
    p = m.resolve({"check_rectified": False})
    left, right = tsukuba["left"][100:180], tsukuba["right"][100:180]
    n = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = m.pair(left, right, 0, 15, p)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = m.pair(left, right, 0, 15, p)
    finally:
        numba.set_num_threads(n)
    np.testing.assert_array_equal(one, two)


def test_dp_adirondack_crop_with_exposure_change(adirondack):
    # bad-2 on rows 150..349; measured 4.9 % (right.png) and 5.6 % (right_exposure.png)
    assert _rate("dp", adirondack, 64, t=2.0) < 0.055
    assert _rate("dp", adirondack, 64, right="right_exposure", t=2.0) < 0.065


def test_dp_moves_and_ordering():
    # a fronto-parallel step: background 4 px, a foreground strip 10 px
    rng = np.random.default_rng(5)
    h, w = 30, 120
    right = rng.random((h, w)).astype(np.float32)
    gt = np.full((h, w), 4.0)
    gt[:, 50:80] = 10
    xs = np.arange(w)
    left = np.stack([np.interp(xs - gt[y], xs, right[y]) for y in range(h)]).astype(np.float32)
    vol = cost_volume(left, right, 0, 15, "sad", 3)
    d, dr, energy = scanline_dp(vol, 0, 0.2)
    ok = np.isfinite(d)
    assert (np.abs(d[ok] - gt[ok]) <= 0).mean() > 0.97
    # the pixels left of the foreground's left edge that the right view cannot see are
    # occluded (6 px of the background) and nothing else is, away from the image border
    occluded = ~ok[:, 20:]
    assert 4 <= occluded.sum(axis=1).mean() <= 8
    assert np.isfinite(energy).all()


def test_coarse_to_fine_on_cones(cones):
    # measured 10.2 % (2 levels, band 2, ad_census 7x7, coarse median 5); full-range WTA 4.9 %
    assert _rate("coarse_to_fine", cones, 64) < 0.115


def test_variational_refinement_improves_mean_error(data_dir):
    venus = load_middlebury(data_dir / "middlebury-venus")
    m = registry.get("dp")
    p = m.resolve({})
    d0 = m.pair(venus["left"], venus["right"], 0, 31, p)
    d1 = m.pair(venus["left"], venus["right"], 0, 31, dict(p, refine="variational"))
    region = venus["nonocc"] & np.isfinite(venus["gt"])
    e0 = np.abs(d0 - venus["gt"])[region].mean()
    e1 = np.abs(d1 - venus["gt"])[region].mean()
    assert e1 < e0 - 0.05      # measured 0.35 -> 0.25 px mean error
    assert bad_pixel_rate(d1, venus["gt"], venus["nonocc"]) < 0.033   # measured 2.9 %


# ------------------------------------------------------------------ triangulation
def test_triangulation():
    rng = np.random.default_rng(6)
    X = rng.uniform(-1, 1, (30, 3)) + [0, 0, 5]
    f, b = 400.0, 0.2
    d = np.full((4, 5), 40.0)
    P = triangulate_rectified(d, f, b, 2.0, 1.5)
    np.testing.assert_allclose(P[..., 2], f * b / 40.0)
    np.testing.assert_allclose(P[1, 2, 0], 0.0)
    o1 = np.zeros((30, 3))
    o2 = np.tile([1.0, 0.0, 0.0], (30, 1))
    pts, gap = triangulate_midpoint(o1, X - o1, o2, X - o2)
    np.testing.assert_allclose(pts, X, atol=1e-9)
    assert np.nanmax(gap) < 1e-9
    # skew rays: the midpoint of the common perpendicular
    p, g = triangulate_midpoint([-1, 0, 0], [1, 0, 0], [0, 1, 1], [0, 0, -1])
    np.testing.assert_allclose(g, [1.0])
    np.testing.assert_allclose(p, [[0, 0.5, 0]], atol=1e-12)
    # parallel rays have no midpoint
    p, g = triangulate_midpoint([0, 0, 0], [0, 0, 1], [1, 0, 0], [0, 0, 1])
    assert np.isnan(p).all() and np.isnan(g).all()


def test_triangulate_points_general_rig():
    import sys
    import pathlib
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from . import test_stereo_synth as stereo_synth
    cap = stereo_synth.capture(toe_in_deg=6.0, yaw_right_deg=3.0)
    c1, c2 = cap.camera("left"), cap.camera("right")
    X = np.random.default_rng(7).uniform(-0.4, 0.4, (25, 3))
    u1, _ = c1.project(X)
    u2, _ = c2.project(X)
    P, gap = triangulate_points(c1, c2, u1, u2)
    np.testing.assert_allclose(P, X, atol=1e-8)


# ------------------------------------------------------------------ bad input, every method
@pytest.mark.parametrize("name", ["sad", "ncc", "census", "dp", "sgm", "coarse_to_fine",
                                  "variational"])
def test_bad_input_every_method(name):
    m = registry.get(name)
    p = m.resolve({"check_rectified": False})
    left, right = _noise_pair()
    with pytest.raises(InputError):
        m.pair(left, right[:, :-2], 0, 10, p)
    with pytest.raises(InputError):
        m.pair(left, right, 0, 500, p)
    with pytest.raises(InputError):
        m.pair(np.zeros_like(left), right, 0, 10, p)
    with pytest.raises(ScanLabError):
        if name == "variational":
            m.resolve({"initial": "x"})
        else:
            m.pair(left, right, 0, 10, dict(p, window=4))    # even window


# ------------------------------------------------------------------ every method on a capture
@pytest.mark.parametrize("name,params,bound", [
    ("sad", {}, 0.008), ("ncc", {}, 0.008), ("census", {"lr_check": True}, 0.008),
    ("dp", {}, 0.02),                       # integer disparities: about 1.3 % depth steps
    ("dp", {"refine": "variational"}, 0.008), ("sgm", {}, 0.008), ("coarse_to_fine", {}, 0.01),
    ("variational", {}, 0.008)])
def test_every_method_runs_on_a_toed_in_capture(name, params, bound):
    import sys
    import pathlib
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from . import test_stereo_synth as stereo_synth
    cap = stereo_synth.capture(toe_in_deg=4.0)
    m = registry.get(name)
    res = m.run(cap, m.resolve(params))
    gt = cap.gt("left", "depth")
    rel = np.abs(res.depth - gt) / gt
    assert res.extras["rectified"] and np.isfinite(res.depth).mean() > 0.9
    assert np.nanmedian(rel) < bound     # measured 0.44-0.65 % (dp without sub-pixel 1.3 %)
