"""Patch-based MVS: the issue's case (24 views of 320x240) against its targets, side by side
with the other multi-view methods on the same capture.

There is no installable PMVS peer (OpenCV has none; COLMAP's patch-match stereo needs CUDA),
so the figures sit beside ScanLab's own ``plane_sweep`` (when registered) and ``visual_hull``
on the same capture. Run: ``NUMBA_CACHE_DIR=.cache/numba .venv/bin/python bench/bench_pmvs.py``
(or ``make bench BENCH=pmvs``). Accuracy is the distance within which 90 % of the points lie
from 500 000 samples of the true surface (Middlebury style), as a fraction of the bounding-box
diagonal; completeness the share of those samples within 1 % of the diagonal of a point.

With the ``bpy`` module installed it then runs the Cycles cases (rendered here, not timed):
Suzanne on two rings of 12 cameras (35 and -25 degrees, so the underside is seen) at 320x240,
16 samples, and the demo object (Suzanne on a textured ground plane) on the default ring of 24
at 30 degrees, 160x120, 8 and 16 samples (the ring cannot see what rests on the plane);
their accuracy is measured as ``metrics.json`` does, to discs around the surface samples.
"""

import os
import shutil
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import numpy as np  # noqa: E402

from scanlab.core import registry  # noqa: E402
from scanlab.core.errors import ScanLabError  # noqa: E402
from scanlab.core.metrics import accuracy_completeness  # noqa: E402
from tests.scenes.multiview import SpherePit, synthetic_capture  # noqa: E402

#: The issue's case: 24 cameras (two rings of 12, at 40 and -25 degrees), 320x240.
RINGS = ((12, 40.0), (12, -25.0))


def _points(result):
    if result.kind == "voxels":
        return result.surface_points().points
    if result.kind == "depth":
        return result.to_points().points
    return result.points


def _timed(name, cap, overrides=None):
    m = registry.get(name)
    t, c = time.perf_counter(), time.process_time()
    res = m.run(cap, m.resolve(overrides or {}))
    return res, time.perf_counter() - t, time.process_time() - c


def main():
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    scene = SpherePit(texture_frequency=60.0)
    # warm-up: compile the kernels on a small capture (not timed)
    small = synthetic_capture(SpherePit(texture_frequency=30.0), rings=((12, 30.0),),
                              width=128, height=96)
    _timed("pmvs", small)
    cap = synthetic_capture(scene, rings=RINGS, width=320, height=240, surface_samples=500000)
    surf, diag = cap.surface_points(), cap.diagonal
    print(f"textured unit sphere, {len(cap.cameras)} views of 320x240 "
          "(targets: accuracy < 0.5 %, completeness > 80 % at 1 %, under 120 s on 2 cores)")
    res, wall, cpu = _timed("pmvs", cap)
    st = res.extras["stats"]
    r = accuracy_completeness(res.points, surf, diag)
    radial = np.abs(np.linalg.norm(res.points, axis=1) - 1.0)
    print(f"  pmvs          {wall:7.1f} s [cpu {cpu:.1f} s]  {st['patches']} patches, "
          f"{st['patches_per_second']:.0f} patches/s; accuracy {100 * r['accuracy_rel']:.3f} %, "
          f"completeness {100 * r['completeness']:.1f} %; radial error 90 % "
          f"{100 * np.quantile(radial, 0.9) / diag:.3f} % of the diagonal")
    print(f"                matching {st['matching_s']:.1f} s ({st['features']} features, "
          f"{st['seed_patches']} seeds); " + "; ".join(
              f"expansion {i + 1} +{it['added']} in {it['expansion_s']:.1f} s, filtering "
              f"-{it['removed']} in {it['filtering_s']:.1f} s"
              for i, it in enumerate(st["iterations"])))
    for name, over in (("plane_sweep", {}), ("visual_hull", {"resolution": 256})):
        try:
            registry.get(name)
        except ScanLabError:
            print(f"  {name:13s} not registered")
            continue
        try:
            _timed(name, small, over)
            out, wall, cpu = _timed(name, cap, over)
        except ScanLabError as err:
            print(f"  {name:13s} not run: {err}")
            continue
        r = accuracy_completeness(_points(out), surf, diag)
        print(f"  {name:13s} {wall:7.1f} s [cpu {cpu:.1f} s]  {r['points']} points; accuracy "
              f"{100 * r['accuracy_rel']:.3f} %, completeness {100 * r['completeness']:.1f} %")
    _cycles()


#: (asset, rig settings, resolution, samples) of the Cycles cases.
CYCLES_CASES = (
    ("suzanne", {"views": 12, "rings": 2, "elevation_deg": 35.0, "second_elevation_deg": -25.0},
     (320, 240), 16),
    ("demo", {"views": 24}, (160, 120), 8),
    ("demo", {"views": 24}, (160, 120), 16),
)


def _cycles():
    try:
        import bpy  # noqa: F401
    except ImportError:
        print("  (no bpy module: the Cycles cases are skipped)")
        return
    from scanlab.jobs import api
    from scanlab.core.capture import Capture
    tmp = tempfile.mkdtemp(prefix="bench_pmvs_")
    try:
        for i, (asset, settings, (w, h), samples) in enumerate(CYCLES_CASES):
            folder = os.path.join(tmp, f"capture{i}")
            api.capture(asset, rig="ring", out=folder, resolution=(w, h), samples=samples,
                        settings=settings)
            cap = Capture.load(folder)
            res, wall, cpu = _timed("pmvs", cap)
            st = res.extras["stats"]
            r = accuracy_completeness(res.points, cap.surface_points(), cap.diagonal,
                                      surface_normals=cap.surface_normals())
            rings = settings.get("rings", 1)
            print(f"Cycles {asset}, {len(cap.cameras)} views ({rings} ring{'s' * (rings > 1)}) "
                  f"of {w}x{h}, {samples} samples (load {os.getloadavg()[0]:.1f})")
            print(f"  pmvs          {wall:7.1f} s [cpu {cpu:.1f} s]  {st['patches']} patches, "
                  f"{st['patches_per_second']:.0f} patches/s; accuracy "
                  f"{100 * r['accuracy_rel']:.3f} %, completeness {100 * r['completeness']:.1f} %;"
                  f" peak {max(it['expanded'] for it in st['iterations'])} patches for "
                  f"{st['silhouette_cells']} cells in the silhouettes")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
