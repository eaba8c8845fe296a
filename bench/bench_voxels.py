"""Volumetric methods: speed against the issue's targets, side by side with plain numpy.

Run: ``NUMBA_CACHE_DIR=.cache/numba .venv/bin/python bench/bench_voxels.py``. Prints one
line per case (best of 3 after a warm-up that compiles the kernels).
"""

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import numpy as np  # noqa: E402

from scanlab.core.multiview.grid import grid_from_bounds  # noqa: E402
from scanlab.core.multiview.silhouette import carve_silhouettes  # noqa: E402
from tests.scenes.multiview import SpherePit, synthetic_capture  # noqa: E402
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
    bench_coloring(SpherePit(pit_radius=0.5))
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
    bench_import_points()


def bench_coloring(scene, resolution=200):
    """The registered ``voxel_coloring`` as users run it (its defaults: 27 sub-points per
    voxel), beside the footprint test of Seitz and Dyer (``sub_points=0``, the former line of
    this bench), alternately in one run; silhouettes on (the default: only voxels inside every
    silhouette are photo-tested) and off (every voxel is)."""
    from scanlab.core import registry
    cap = synthetic_capture(scene, rings=((21, 45.0),), width=320, height=240)
    m = registry.get("voxel_coloring")
    cases = (("defaults (sub_points=3)", {}),
             ("footprints (sub_points=0, threshold 0.07)", {"sub_points": 0, "threshold": 0.07}))
    for sil in (True, False):
        for label, overrides in cases:
            params = m.resolve({"resolution": resolution, "use_silhouettes": sil, **overrides})
            t, g = _best(lambda: m.run(cap, params), repeat=1)
            n = int(g.occupancy.size)
            tested = g.extras["candidates"]  # every voxel with silhouettes off
            print(f"  {g.occupancy.shape} = {n / 1e6:.2f} M voxels, silhouettes "
                  f"{'on ' if sil else 'off'}, {label:41s} {t:7.3f} s {_cpu()}, {tested} "
                  f"photo-tested, {int(g.occupancy.sum())} coloured")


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


def bench_import_points(n=100_000):
    """Blender import of an ``n``-point coloured cloud (the former timed test's case, target
    under 1 s) beside Blender's own PLY importer reading the same points from a file."""
    try:
        import bpy
        from scanlab.addon import importers, scene
    except ImportError:
        print("import of 100k points: bpy is not available, skipped")
        return
    import tempfile
    from scanlab.core.io.ply import write_ply
    from scanlab.core.results import PointCloud
    rng = np.random.default_rng(0)
    cloud = PointCloud(rng.random((n, 3)), rng.random((n, 3)))
    scene.reset_scene()
    t, _ = _best(lambda: importers.import_result(cloud, "bench points"), repeat=3)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "points.ply")
        write_ply(path, cloud.points, colors=cloud.colors)
        t_ply, _ = _best(lambda: bpy.ops.wm.ply_import(filepath=path), repeat=3)
    print(f"import of {n // 1000}k coloured points: scanlab {t:6.3f} s, Blender's PLY importer "
          f"{t_ply:6.3f} s {_cpu()} (target: < 1 s)")


if __name__ == "__main__":
    main()
