"""Semi-global matching (``sgm``): the aggregation and the winner selection against brute force
on small random volumes, and the method against the Middlebury ground truth beside OpenCV's
StereoSGBM on the same pairs in the same test.

Scoring: bad pixels (|d - d_gt| > t, t = 1 px, Adirondack 2 px) over the non-occluded mask,
a pixel without an estimate counts as bad. StereoSGBM with the settings of tests/data/README.md
(5x5, P1 600, P2 2400, uniqueness 5, speckle 100/2, LR check 1), scored raw and after
ScanLab's background fill of its holes (fill_occlusions). Each bound sits between the measured
rate and the trivial baseline (every pixel at the median true disparity: 35-95 % bad).
"""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.errors import InputError
from scanlab.core.stereo import sgm
from scanlab.core.stereo.evaluate import bad_pixel_rate, load_middlebury
from scanlab.core.stereo.postprocess import fill_occlusions, lr_check

# name, right image, threshold, disparities, bound on sgm's rate (measured sgm rate,
# SGBM raw / filled at the time of writing, in %)
PAIRS = (
    ("tsukuba", "right.png", 1.0, 16, 0.045),        # sgm 4.1; SGBM 5.1 / 4.5
    ("venus", "right.png", 1.0, 32, 0.015),          # sgm 0.9; SGBM 7.3 / 2.3
    ("teddy", "right.png", 1.0, 64, 0.08),           # sgm 6.8; SGBM 20.0 / 15.2
    ("cones", "right.png", 1.0, 64, 0.04),           # sgm 3.1; SGBM 12.7 / 6.4
    ("adirondack", "right.png", 2.0, 64, 0.025),     # sgm 1.7; SGBM 14.8 / 9.3
    ("adirondack", "right_exposure.png", 2.0, 64, 0.035),   # sgm 2.5; SGBM 35.2 / 24.8
)


def _u8(img):
    return np.clip(np.round(np.asarray(img) * 255.0), 0, 255).astype(np.uint8)


def _opencv_sgbm(left, right, nd):
    cv2 = pytest.importorskip("cv2")
    sg = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=5, P1=600, P2=2400,
                               uniquenessRatio=5, speckleWindowSize=100, speckleRange=2,
                               disp12MaxDiff=1)
    d = sg.compute(np.ascontiguousarray(_u8(left)[:, :, ::-1]),
                   np.ascontiguousarray(_u8(right)[:, :, ::-1])).astype(np.float32) / 16.0
    d[d < 0] = np.nan
    return d


@pytest.mark.parametrize("name,right,t,nd,bound", PAIRS,
                         ids=[f"{p[0]}-{p[1][:-4]}" for p in PAIRS])
def test_sgm_beats_stereo_sgbm_on_middlebury(data_dir, name, right, t, nd, bound):
    data = load_middlebury(data_dir / f"middlebury-{name}", right=right)
    m = registry.get("sgm")
    d = m.pair(data["left"], data["right"], 0, nd - 1, m.resolve({}))
    assert d.shape == data["gt"].shape and d.dtype == np.float32
    assert np.isfinite(d).all()                      # holes filled by default

    def rate(x):
        return bad_pixel_rate(x, data["gt"], data["nonocc"], t)

    ours = rate(d)
    sgbm = _opencv_sgbm(data["left"], data["right"], nd)
    sgbm_raw, sgbm_filled = rate(sgbm), rate(fill_occlusions(sgbm, "background"))
    trivial = rate(np.full_like(data["gt"], np.nanmedian(data["gt"][data["nonocc"]])))
    assert bound < trivial / 5                       # the bound is far from a trivial answer
    assert ours < bound, (ours, sgbm_raw, sgbm_filled)
    assert ours < sgbm_raw and ours < sgbm_filled, (ours, sgbm_raw, sgbm_filled)


# ------------------------------------------------------------------ brute-force references
_DIRS = ((0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1))


def _reference_sum(C, g, P1, P2, edge, dirs):
    """Sum over ``dirs`` (dy, dx: the step from a pixel's predecessor) of the SGM path costs,
    straight from the recurrence, in Python integers."""
    H, W, D = C.shape
    C = C.astype(np.int64)
    inv = np.float32(1.0 / edge) if edge > 0 else np.float32(0.0)
    total = np.zeros((H, W, D), np.int64)
    for dy, dx in dirs:
        L = np.zeros((H, W, D), np.int64)
        ys = range(H) if dy >= 0 else range(H - 1, -1, -1)
        xs = list(range(W)) if dx >= 0 else list(range(W - 1, -1, -1))
        for y in ys:
            for x in xs:
                py, px = y - dy, x - dx
                if not (0 <= py < H and 0 <= px < W):
                    L[y, x] = C[y, x]
                    continue
                prev = L[py, px]
                m = prev.min()
                p2 = max(P1, int(np.float32(P2) / (np.float32(1.0) +
                                                   abs(g[y, x] - g[py, px]) * inv)))
                for d in range(D):
                    best = min(prev[d], m + p2)
                    if d > 0:
                        best = min(best, prev[d - 1] + P1)
                    if d < D - 1:
                        best = min(best, prev[d + 1] + P1)
                    L[y, x, d] = C[y, x, d] + best - m
        total += L
    return total


@pytest.mark.parametrize("paths", [4, 8])
def test_aggregation_matches_the_recurrence(paths):
    rng = np.random.default_rng(3)
    H, W, D = 7, 9, 6
    C = rng.integers(0, 25, (H, W, D)).astype(np.uint8)
    g = rng.random((H, W)).astype(np.float32)
    Sd = np.empty((H, W, D), np.uint16)
    Su = np.empty((H, W, D), np.uint16)
    sgm._aggregate(C, g, 8, 32, 0.1, paths == 8, Sd, Su)
    dirs = _DIRS if paths == 8 else _DIRS[0::2]
    ref = _reference_sum(C, g, 8, 32, 0.1, dirs)
    np.testing.assert_array_equal(Sd.astype(np.int64) + Su, ref)


@pytest.mark.parametrize("dmin,dmax", [(0, 9), (-3, 4)])
def test_census_cost_matches_brute_force(dmin, dmax):
    rng = np.random.default_rng(5)
    H, W, r = 9, 23, 2
    gl, gr = (rng.random((H, W)).astype(np.float32) for _ in range(2))

    def codes(g):
        gp = np.pad(g, r, mode="edge")
        c = np.zeros((H, W), np.int64)
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                if dy or dx:
                    c = (c << 1) | (gp[r + dy:r + dy + H, r + dx:r + dx + W] < g)
        return c

    cl, cr = codes(gl), codes(gr)
    C = sgm.census_cost(gl, gr, dmin, dmax, 2 * r + 1)
    assert C.shape == (H, W, dmax - dmin + 1) and C.dtype == np.uint8
    for k, d in enumerate(range(dmin, dmax + 1)):
        xr = np.clip(np.arange(W) - d, 0, W - 1)
        want = np.vectorize(lambda v: bin(v).count("1"))(cl ^ cr[:, xr])
        np.testing.assert_array_equal(C[:, :, k], want)


def test_selection_matches_argmin():
    rng = np.random.default_rng(4)
    H, W, D, dmin = 5, 20, 7, 2
    Sa = rng.integers(0, 300, (H, W, D)).astype(np.uint16)
    Sb = rng.integers(0, 300, (H, W, D)).astype(np.uint16)
    disp = np.empty((H, W), np.float32)
    disp_r = np.empty((H, W), np.float32)
    sgm._select(Sa, Sb, dmin, 0.0, False, -1.0, -1, disp, disp_r, disp.copy())
    S = Sa.astype(np.int64) + Sb
    np.testing.assert_array_equal(disp, dmin + S.argmin(axis=2))
    for y in range(H):
        for xr in range(W):
            ks = [k for k in range(D) if xr + dmin + k < W]
            want = dmin + ks[int(np.argmin([S[y, xr + dmin + k, k] for k in ks]))] if ks \
                else np.nan
            np.testing.assert_equal(disp_r[y, xr], want)
    # the left-right check fused into the selection is lr_check's
    disp_lr = np.empty((H, W), np.float32)
    sgm._select(Sa, Sb, dmin, 0.0, True, 1.0, -1, disp, disp_r, disp_lr)
    np.testing.assert_array_equal(disp_lr, lr_check(disp, disp_r, 1.0))
    assert np.isnan(disp_lr).any() and np.isfinite(disp_lr).any()
    # and so is the filling after it
    for mode, name in ((0, "background"), (1, "nearest")):
        sgm._select(Sa, Sb, dmin, 0.0, True, 1.0, mode, disp, disp_r, disp_lr)
        np.testing.assert_array_equal(disp_lr, fill_occlusions(lr_check(disp, disp_r, 1.0),
                                                               name))
    # uniqueness: a pixel whose runner-up (outside +-1) is within 50 % is dropped
    sgm._select(Sa, Sb, dmin, 50.0, False, -1.0, -1, disp, disp_r, disp.copy())
    srt = np.sort(S, axis=2)
    for y in range(H):
        for x in range(W):
            k = S[y, x].argmin()
            others = [S[y, x, j] for j in range(D) if abs(j - k) > 1]
            assert np.isnan(disp[y, x]) == (min(others) * 50 < srt[y, x, 0] * 100)


def test_sgm_recovers_a_shift_and_rejects_bad_parameters():
    rng = np.random.default_rng(1)
    img = rng.random((40, 90)).astype(np.float32)
    left, right = img[:, :80], img[:, 5:85]
    m = registry.get("sgm")
    d = m.pair(left, right, 0, 15, m.resolve({"check_rectified": False}))
    assert np.mean(np.abs(d[:, 16:] - 5) < 0.25) > 0.98      # measured 1.0
    p = m.resolve({"check_rectified": False})
    for bad in ({"paths": 6}, {"census_window": 4}, {"window": 2}):
        with pytest.raises(InputError):
            m.pair(left, right, 0, 15, dict(p, **bad))


def test_first_call_says_it_compiles(tmp_path, monkeypatch):
    """A kernel with no cached code is reported before its first call, and not after."""
    import importlib
    from scanlab.core.stereo.common import cold_kernels, compile_notice
    (tmp_path / "fresh_kernel.py").write_text(
        "from numba import njit\n\n@njit(cache=True)\ndef twice(x):\n    return 2 * x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("fresh_kernel")
    said = []
    compile_notice(lambda f, msg: said.append(msg), "demo", [mod.twice])
    assert len(said) == 1 and "first run, compiling 1 numba kernels" in said[0]
    assert mod.twice(3) == 6
    assert cold_kernels([mod.twice]) == []
    # the methods' own kernel lists name real cached kernels
    for name in ("sgm", "ssd", "dp"):
        m = registry.get(name)
        m.pair(*_shift_pair(), 0, 7, m.resolve({"check_rectified": False}))
        said.clear()
        m.pair(*_shift_pair(), 0, 7, m.resolve({"check_rectified": False}),
               progress=lambda f, msg: said.append(msg))
        assert not any("compiling" in s for s in said), (name, said)


def _shift_pair():
    img = np.random.default_rng(2).random((24, 50)).astype(np.float32)
    return img[:, :44], img[:, 3:47]
