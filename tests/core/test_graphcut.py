"""Alpha-expansion and alpha-beta swap: energy against gco-wrapper, monotone energy, exact binary
case, and gc_expansion against the Tsukuba ground truth.

Tolerances: our expansion reaches an energy within 1 % of gco's expansion (run to convergence)
on the same integer-scaled energy (observed: within 0.01 %); our energy function equals gco's
compute_energy exactly on integer energies; energies never increase from one move to the next;
with two labels one expansion move is the global minimum (checked by brute force);
gc_expansion with its defaults has under 3 % bad pixels (|d - d_gt| > 1, non-occluded mask, no
border left out, invalid = bad) on Tsukuba, the target of issue 3 (observed 2.36 %).
"""

import itertools

import numpy as np
import pytest

from scanlab.core.errors import InputError
from scanlab.core.stereo import graphcut as gc


def _half(a):
    import cv2
    return cv2.resize(a, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def tsukuba(data_dir):
    from scanlab.core.stereo.evaluate import load_middlebury
    return load_middlebury(data_dir / "middlebury-tsukuba")


@pytest.fixture(scope="module")
def int_energy(tsukuba):
    """Integer-scaled stereo energy on Tsukuba at half resolution (gco needs integers)."""
    from scanlab.core.stereo.cost import cost_volume
    L, R = _half(tsukuba["left"]), _half(tsukuba["right"])
    C = cost_volume(L, R, 0, 8, cost="census", window=3)
    U = np.round(np.minimum(C, 24.0) * 10).astype(np.int32)
    wr, wd = gc.contrast_weights(L, 3.0, 0.03)
    return U, np.round(wr * 30).astype(np.int32), np.round(wd * 30).astype(np.int32)


def _gco(U, wr, wd, V, algorithm="expansion"):
    import gco
    H, W, L = U.shape
    idx = np.arange(H * W).reshape(H, W)
    s1 = np.concatenate([idx[:, :-1].ravel(), idx[:-1].ravel()])
    s2 = np.concatenate([idx[:, 1:].ravel(), idx[1:].ravel()])
    w = np.concatenate([wr.ravel(), wd.ravel()])
    g = gco.GCO()
    g.create_general_graph(H * W, L, False)
    g.set_data_cost(U.reshape(-1, L))
    g.set_all_neighbors(s1, s2, w)
    g.set_smooth_cost(V.astype(np.int32))
    e = g.expansion(-1) if algorithm == "expansion" else g.swap(-1)
    labels = g.get_labels().reshape(H, W)
    g.destroy_graph()
    return float(e), labels


@pytest.mark.parametrize("smoothness", ["potts", "truncated_linear"])
def test_expansion_energy_matches_gco(int_energy, smoothness):
    U, wr, wd = int_energy
    V = gc.label_costs(U.shape[2], smoothness, 2)
    e_gco, labels_gco = _gco(U, wr, wd, V)
    # our energy function is gco's on gco's own result
    assert gc.energy(labels_gco, U, wr, wd, 1.0, smoothness, 2)[0] == e_gco
    labels, energies = gc.alpha_expansion(U.astype(np.float32), wr, wd, 1.0, smoothness, 2,
                                          cycles=10)
    assert energies[-1] == gc.energy(labels, U, wr, wd, 1.0, smoothness, 2)[0]
    assert energies[-1] <= e_gco * 1.01
    assert np.all(np.diff(energies) <= 0)
    assert energies[-1] < energies[0]


def test_swap_energy_monotone_and_close_to_gco(int_energy):
    U, wr, wd = int_energy
    V = gc.label_costs(U.shape[2], "truncated_linear", 2)
    e_gco, _ = _gco(U, wr, wd, V, "swap")
    labels, energies = gc.alpha_beta_swap(U.astype(np.float32), wr, wd, 1.0, "truncated_linear",
                                          2, cycles=10)
    assert np.all(np.diff(energies) <= 0)
    assert energies[-1] < energies[0]
    assert energies[-1] <= e_gco * 1.01
    assert energies[-1] == gc.energy(labels, U, wr, wd, 1.0, "truncated_linear", 2)[0]


def test_float_energy_monotone_both_moves():
    rng = np.random.default_rng(3)
    U = rng.random((20, 25, 6)).astype(np.float32)
    wr = rng.random((20, 24)).astype(np.float32)
    wd = rng.random((19, 25)).astype(np.float32)
    for solve in (gc.alpha_expansion, gc.alpha_beta_swap):
        for smooth in ("potts", "truncated_linear"):
            labels, energies = solve(U, wr, wd, 0.7, smooth, 3, cycles=5)
            assert np.all(np.diff(energies) <= 0)
            assert energies[-1] < energies[0]
            e = gc.energy(labels, U, wr, wd, 0.7, smooth, 3)[0]
            assert e == pytest.approx(energies[-1], rel=1e-12)


def test_two_labels_is_the_global_minimum():
    rng = np.random.default_rng(5)
    H, W = 3, 4
    for trial in range(5):
        U = rng.random((H, W, 2)).astype(np.float32)
        wr = rng.random((H, W - 1)).astype(np.float32)
        wd = rng.random((H - 1, W)).astype(np.float32)
        best = np.inf
        for bits in itertools.product((0, 1), repeat=H * W):
            f = np.array(bits, np.int32).reshape(H, W)
            best = min(best, gc.energy(f, U, wr, wd, 0.8, "potts")[0])
        for solve in (gc.alpha_expansion, gc.alpha_beta_swap):
            _, energies = solve(U, wr, wd, 0.8, "potts", cycles=3)
            assert energies[-1] == pytest.approx(best, abs=1e-5)


def test_gc_expansion_tsukuba_ground_truth(tsukuba):
    from scanlab.core.stereo.evaluate import bad_pixel_rate
    d, extras = gc.match(tsukuba["left"], tsukuba["right"], 0, 15, "expansion",
                         {"check_rectified": False})
    assert d.dtype == np.float32 and d.shape == tsukuba["gt"].shape
    assert np.all(np.diff(extras["energies"]) <= 0)
    bad = bad_pixel_rate(d, tsukuba["gt"], tsukuba["nonocc"], 1.0)
    assert bad < 0.03, f"gc_expansion Tsukuba nonocc bad-1 {bad:.2%}"


def test_registered():
    from scanlab.core import registry
    for name in ("gc_expansion", "gc_swap"):
        m = registry.get(name)
        assert m.pair is not None and m.result == "depth"
        p = m.resolve({"lam": "0.5", "smoothness": "potts"})
        assert p["lam"] == 0.5 and p["smoothness"] == "potts"


def test_bad_input():
    U = np.zeros((4, 5, 3), np.float32)
    with pytest.raises(InputError):
        gc.alpha_expansion(U, np.ones((4, 5), np.float32), np.ones((3, 5), np.float32))
    with pytest.raises(InputError):
        gc.alpha_expansion(U, smoothness="quadratic")
    with pytest.raises(InputError):
        gc.alpha_expansion(U, labels=np.full((4, 5), 3))
    bad = U.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InputError):
        gc.alpha_beta_swap(bad)
    with pytest.raises(InputError):
        gc.match(np.zeros((10, 10)), np.zeros((10, 10)), 0, 3)
