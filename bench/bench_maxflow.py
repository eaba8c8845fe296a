"""Max-flow on 1000 x 1000 grid graphs: ours (core.stereo.maxflow) against PyMaxflow, same run.

Three graphs of 1 M nodes: random capacities, a binary denoising problem (smooth regions plus
noise, constant smoothness), and a stereo-like expansion move (the first alpha-expansion move
of a synthetic disparity problem). Prints the flow values (they must agree) and the solve
times side by side; building the graph is timed separately.
"""

import time

import numpy as np

from scanlab.core.stereo.maxflow import grid_graph, maxflow

SIZE = 1000
REPEAT = 3


def _problems(rng):
    H = W = SIZE
    yield ("random (int)", rng.integers(0, 100, (H, W)), rng.integers(0, 100, (H, W)),
           rng.integers(0, 50, (H, W - 1)), rng.integers(0, 50, (H - 1, W)), np.int32)
    yy, xx = np.mgrid[0:H, 0:W]
    clean = (np.sin(xx / 60.0) + np.cos(yy / 45.0)) > 0
    noisy = np.clip(clean * 0.6 + 0.2 + rng.normal(0, 0.25, (H, W)), 0, 1)
    src = np.round(100 * noisy)
    yield ("denoising (int)", src, 100 - src, np.full((H, W - 1), 30), np.full((H - 1, W), 30),
           np.int32)
    # stereo-like: a binary move "keep the current disparity or switch to alpha" with a
    # truncated data cost, contrast-weighted smoothness (float capacities)
    img = np.clip(clean * 0.5 + 0.25 + rng.normal(0, 0.05, (H, W)), 0, 1)
    cur = rng.random((H, W)) * 0.8
    alt = np.where(clean, rng.random((H, W)) * 0.3, 0.5 + rng.random((H, W)) * 0.5)
    dr = np.abs(np.diff(img, axis=1))
    dd = np.abs(np.diff(img, axis=0))
    wr = 0.4 * (1 + 2 * np.exp(-dr ** 2 / (2 * 0.03 ** 2))) / 3
    wd = 0.4 * (1 + 2 * np.exp(-dd ** 2 / (2 * 0.03 ** 2))) / 3
    yield ("stereo move (float32)", alt, cur, wr, wd, np.float32)


def _peer(src, snk, r, d, dtype):
    import maxflow as pmf
    H, W = src.shape
    kind = pmf.Graph[int] if dtype == np.int32 else pmf.Graph[float]
    g = kind(H * W, 2 * H * W)
    ids = g.add_grid_nodes((H, W))
    wr = np.zeros((H, W))
    wr[:, :-1] = r
    g.add_grid_edges(ids, weights=wr, structure=np.array([[0, 0, 0], [0, 0, 1], [0, 0, 0]]),
                     symmetric=True)
    wd = np.zeros((H, W))
    wd[:-1] = d
    g.add_grid_edges(ids, weights=wd, structure=np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0]]),
                     symmetric=True)
    g.add_grid_tedges(ids, src, snk)
    return g


def main():
    try:
        import maxflow as pmf  # noqa: F401
    except ImportError:
        print("PyMaxflow is not installed (pip install PyMaxflow); nothing to compare")
        return
    rng = np.random.default_rng(0)
    # compile once on a small graph so that times exclude numba compilation
    for dt in (np.int32, np.float32):
        z = np.ones((4, 4), dt)
        maxflow(grid_graph(z, z, np.ones((4, 3), dt), np.ones((3, 4), dt)))
    print(f"grid {SIZE}x{SIZE} (4-connected), best of {REPEAT} solves")
    print(f"{'graph':24s} {'ours build':>10s} {'ours solve':>10s} {'peer build':>10s} "
          f"{'peer solve':>10s} {'ratio':>6s}  flow (ours / PyMaxflow)")
    for name, src, snk, r, d, dt in _problems(rng):
        src, snk, r, d = (np.ascontiguousarray(a, dt) for a in (src, snk, r, d))
        t0 = time.perf_counter()
        graph = grid_graph(src, snk, r, d)
        tb = time.perf_counter() - t0
        ts = np.inf
        for _ in range(REPEAT):
            t0 = time.perf_counter()
            flow, _seg = maxflow(graph)
            ts = min(ts, time.perf_counter() - t0)
        t0 = time.perf_counter()
        _peer(src, snk, r, d, dt)
        pb = time.perf_counter() - t0
        ps = np.inf
        for _ in range(REPEAT):
            g = _peer(src, snk, r, d, dt)
            t0 = time.perf_counter()
            peer = g.maxflow()
            ps = min(ps, time.perf_counter() - t0)
        same = flow == peer if dt == np.int32 else abs(flow - peer) <= 1e-5 * abs(peer)
        print(f"{name:24s} {tb:10.3f} {ts:10.3f} {pb:10.3f} {ps:10.3f} {ts / ps:6.2f}  "
              f"{flow:.6g} / {peer:.6g} {'same' if same else 'DIFFERENT'}", flush=True)


if __name__ == "__main__":
    main()
