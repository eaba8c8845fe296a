"""Volumetric methods: speed against the issue's targets, side by side with plain numpy.

Run: ``NUMBA_CACHE_DIR=.cache/numba .venv/bin/python bench/bench_voxels.py``. Prints one
line per case (best of 3 after a warm-up that compiles the kernels).
"""

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import numpy as np  # noqa: E402

from scanlab.core.multiview.coloring import color_voxels  # noqa: E402
from scanlab.core.multiview.grid import grid_from_bounds  # noqa: E402
from scanlab.core.multiview.silhouette import carve_silhouettes  # noqa: E402
from scanlab.core.multiview.synthetic import SpherePit, synthetic_capture  # noqa: E402
from scanlab.core.multiview.views import load_views  # noqa: E402


_CPU = {}


def _best(fn, repeat=3):
    """Best wall time of ``repeat`` runs after a warm-up; the CPU time of that run (all
    threads of this process) goes to ``_CPU["last"]``: on a shared machine it is the better
    estimate of the unloaded time of serial code."""
    fn()
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        c = time.process_time()
        out = fn()
        dt = time.perf_counter() - t
        if dt < best:
            best, _CPU["last"] = dt, time.process_time() - c
    return best, out


def _cpu():
    return f"[cpu {_CPU['last']:.2f} s]"


def numpy_hull(views, origin, vs, dims):
    """Reference: centre-in-every-silhouette test, vectorised per view with numpy."""
    ijk = np.indices(dims, dtype=np.float32).reshape(3, -1).T
    X = (origin + ijk * vs).astype(np.float64)
    keep = np.ones(len(X), bool)
    for c in range(views.n):
        Xc = X @ views.R[c].T + views.t[c]
        fx, s, cx, fy, cy = views.intr[c]
        u = np.floor(fx * Xc[:, 0] / Xc[:, 2] + s * Xc[:, 1] / Xc[:, 2] + cx + 0.5).astype(int)
        v = np.floor(fy * Xc[:, 1] / Xc[:, 2] + cy + 0.5).astype(int)
        w, h = views.size[c]
        ok = (u >= 0) & (v >= 0) & (u < w) & (v < h)
        m = np.zeros(len(X), bool)
        m[ok] = views.masks[c, v[ok], u[ok]] > 0
        keep &= m
    return keep.reshape(dims)


def main():
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    scene = SpherePit(pit_radius=0.5)
    cap = synthetic_capture(scene, rings=((24, 30.0),), width=320, height=240)
    views = load_views(cap)
    print(f"visual hull, 24 views of 320x240 (target: 128^3 < 1 s, 256^3 < 5 s)")
    for res in (128, 256):
        origin, vs, dims = grid_from_bounds(*cap.bounds, res, 0.05)
        for cons in (True, False):
            t, occ = _best(lambda: carve_silhouettes(views, origin, vs, dims, conservative=cons))
            print(f"  {res}^3 {'conservative' if cons else 'classic':12s} scanlab {t:7.3f} s "
                  f"{_cpu()} ({int(occ.sum())} voxels)")
        if res == 128:
            t, ref = _best(lambda: numpy_hull(views, origin, vs, dims), repeat=1)
            occ = carve_silhouettes(views, origin, vs, dims, conservative=False)
            print(f"  {res}^3 classic      numpy   {t:7.3f} s {_cpu()} (agreement "
                  f"{np.mean(ref == occ.astype(bool)):.5f})")
    print("voxel colouring, 21 views of 320x240 above the object (target: 7.6 M voxels < 10 s)")
    cap = synthetic_capture(scene, rings=((21, 45.0),), width=320, height=240)
    views = load_views(cap)
    origin, vs, dims = grid_from_bounds(*cap.bounds, 200, 0.05)
    n = int(np.prod(dims))
    for sil in (True, False):
        def run():
            cand = carve_silhouettes(views, origin, vs, dims, conservative=False) if sil else None
            return color_voxels(views, origin, vs, dims, cand, 0.07, 2, sil, True, False,
                                relative=True, trim=0.25)
        t, (occ, _, info) = _best(run, repeat=1)
        print(f"  {dims} = {n / 1e6:.2f} M voxels, silhouettes {'on ' if sil else 'off'}: "
              f"{t:7.3f} s {_cpu()}, {info['tested']} photo-tested, {int(occ.sum())} coloured")
    print("space carving, 24 views of 160x120 on two rings")
    from scanlab.core import registry
    cap = synthetic_capture(SpherePit(pit_radius=0.6, pit_center=(0.0, 0.0, 1.0)),
                            rings=((12, 40.0), (12, -25.0)))
    m = registry.get("space_carving")
    for res in (64, 96, 128):
        t, g = _best(lambda: m.run(cap, m.resolve({"resolution": res})), repeat=1)
        print(f"  {res}^3: {t:7.3f} s {_cpu()}, {g.extras['passes']} passes, carved "
              f"{g.extras['carved']}")
    bench_import()


def bench_import(target=1_000_000):
    """Blender import of a grid with about ``target`` surface voxels (issue: 1 M in < 2 s),
    split into the surface extraction (core) and building the object (bpy)."""
    try:
        from scanlab.addon import importers, scene
    except ImportError:
        print("import of 1 M voxels: bpy is not available, skipped")
        return
    from scanlab.core.results import VoxelGrid
    n = int(np.ceil(np.sqrt(target / 6.0))) + 2  # a cube's surface: 6 faces of n^2 voxels
    occ = np.zeros((n + 2,) * 3, bool)
    occ[1:-1, 1:-1, 1:-1] = True
    cols = np.random.default_rng(0).random(occ.shape + (3,), np.float32)
    grid = VoxelGrid(occ, np.zeros(3), 0.01, cols)
    scene.reset_scene()
    t, sp = _best(grid.surface_points, repeat=2)
    t_surface = t
    t, obj = _best(lambda: importers.import_result(grid, "bench voxels"), repeat=2)
    print(f"import of {len(sp.points) / 1e6:.2f} M surface voxels (grid {occ.shape}): "
          f"{t:6.3f} s {_cpu()}, of which surface extraction {t_surface:6.3f} s "
          "(target: 1 M voxels < 2 s)")


if __name__ == "__main__":
    main()
