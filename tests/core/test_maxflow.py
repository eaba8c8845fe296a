"""Max-flow / min-cut: flow value against PyMaxflow, and the cut is a minimum cut.

Tolerances: integer capacities give exactly PyMaxflow's flow; float64 capacities agree to a
relative 1e-6 (both solvers sum in float64-accurate arithmetic here; the observed difference
is ~1e-15); the capacity of the returned cut equals the flow to the same tolerance.
"""

import maxflow as pmf
import numpy as np
import pytest

from scanlab.core.errors import InputError
from scanlab.core.stereo.maxflow import build_graph, cut_capacity, grid_graph, maxflow

RTOL = 1e-6


def _random_grid(rng, dtype, h, w):
    if np.dtype(dtype).kind == "i":
        def draw(shape, hi):
            return rng.integers(0, hi, shape).astype(dtype)
    else:
        def draw(shape, hi):
            return (rng.random(shape) * hi).astype(dtype)
    src, snk = draw((h, w), 100), draw((h, w), 100)
    # sparse terminals as in vision problems: most nodes tied to one terminal or none
    src[rng.random((h, w)) < 0.4] = 0
    snk[rng.random((h, w)) < 0.4] = 0
    return (src, snk, draw((h, w - 1), 60), draw((h - 1, w), 60), draw((h, w - 1), 60),
            draw((h - 1, w), 60))


def _peer_grid(src, snk, r, d, rr, dr):
    h, w = src.shape
    g = pmf.Graph[int]() if src.dtype.kind == "i" else pmf.Graph[float]()
    ids = g.add_grid_nodes((h, w))
    n = h * w
    idx = np.arange(n).reshape(h, w)
    g.add_edges(idx[:, :-1].ravel(), idx[:, 1:].ravel(), r.ravel(), rr.ravel())
    g.add_edges(idx[:-1].ravel(), idx[1:].ravel(), d.ravel(), dr.ravel())
    g.add_grid_tedges(ids, src, snk)
    return g.maxflow(), g.get_grid_segments(ids).ravel()


@pytest.mark.parametrize("dtype", [np.int32, np.int64, np.float64, np.float32])
def test_grid_flow_matches_pymaxflow(dtype):
    rng = np.random.default_rng(7)
    for h, w in [(1, 1), (1, 9), (9, 1), (17, 23), (64, 48), (120, 90)]:
        src, snk, r, d, rr, dr = _random_grid(rng, dtype, h, w)
        graph = grid_graph(src, snk, r, d, rr, dr)
        flow, seg = maxflow(graph)
        peer, _ = _peer_grid(src, snk, r, d, rr, dr)
        if np.dtype(dtype).kind == "i":
            assert isinstance(flow, int) and flow == peer
        else:
            assert flow == pytest.approx(peer, rel=RTOL)
        assert cut_capacity(graph, seg, src, snk) == pytest.approx(flow, rel=RTOL)


@pytest.mark.parametrize("dtype", [np.int64, np.float64])
def test_sparse_graph_flow_matches_pymaxflow(dtype):
    rng = np.random.default_rng(11)
    for n, m in [(2, 1), (30, 80), (500, 2500), (3000, 9000)]:
        tails = rng.integers(0, n, m)
        heads = rng.integers(0, n, m)
        if np.dtype(dtype).kind == "i":
            caps, rev = rng.integers(0, 50, m), rng.integers(0, 50, m)
            src, snk = rng.integers(0, 80, n), rng.integers(0, 80, n)
        else:
            caps, rev = rng.random(m) * 50, rng.random(m) * 50
            src, snk = rng.random(n) * 80, rng.random(n) * 80
        src[rng.random(n) < 0.5] = 0
        snk[rng.random(n) < 0.5] = 0
        graph = build_graph(n, tails, heads, caps, rev, src, snk)
        flow, seg = maxflow(graph)
        g = pmf.Graph[int]() if np.dtype(dtype).kind == "i" else pmf.Graph[float]()
        g.add_nodes(n)
        keep = tails != heads
        g.add_edges(tails[keep], heads[keep], caps[keep], rev[keep])
        g.add_grid_tedges(np.arange(n), src, snk)
        peer = g.maxflow()
        if np.dtype(dtype).kind == "i":
            assert flow == peer
        else:
            assert flow == pytest.approx(peer, rel=RTOL)
        assert cut_capacity(graph, seg, src, snk) == pytest.approx(flow, rel=RTOL)
        # every arc from the source side to the sink side is saturated: the cut is a min cut
        # (checked through its capacity above); the graph itself is left unchanged
        assert maxflow(graph)[0] == flow


def test_known_small_graph():
    # s -> 0 (3), s -> 1 (2), 0 -> 1 (1), 0 -> t (2), 1 -> t (3): max flow 5
    graph = build_graph(2, [0], [1], [1], [0], [3, 2], [2, 3])
    flow, seg = maxflow(graph)
    assert flow == 5
    graph = build_graph(2, [0], [1], [1], [0], [4, 0], [0, 4])
    flow, seg = maxflow(graph)
    assert flow == 1 and list(seg) == [0, 1]


def test_bad_input():
    with pytest.raises(InputError):
        build_graph(2, [0], [1], [-1], [0], [1, 0], [0, 1])
    with pytest.raises(InputError):
        build_graph(2, [0], [2], [1], [0], [1, 0], [0, 1])
    with pytest.raises(InputError):
        grid_graph(np.ones((3, 3)), np.ones((3, 3)), np.ones((3, 3)), np.ones((2, 3)))
