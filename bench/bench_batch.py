"""``scanlab batch`` on a LocalCluster of 2 workers against the same tasks one after another.

The plan: 3 objects (sphere, cup, suzanne) x 2 stereo rigs (parallel, toed-in) x 4 methods
(ssd, sad, census, dp): 6 captures and 24 runs. Both sides are a fresh ``scanlab batch``
process on an empty output folder: ``--workers 0`` runs every task in that one process in
order (Cycles and numba on every core), ``--workers 2`` on the embedded LocalCluster (issue 12
target: at most 0.65x the sequential wall time). Order ABBA, so that a drift of the machine's
load hits both sides alike; the load average is printed beside each time.

Run: ``NUMBA_CACHE_DIR=.cache/numba .venv/bin/python -m bench batch``.
"""

import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

OBJECTS = ("sphere", "cup", "suzanne")

PLAN = """
[[rigs]]
kind = "stereo"
resolution = [{w}, {h}]
samples = {samples}
[[rigs]]
kind = "stereo"
label = "stereo_toed"
toe_in_deg = 3.0
resolution = [{w}, {h}]
samples = {samples}
[[methods]]
name = "ssd"
[[methods]]
name = "sad"
[[methods]]
name = "census"
[[methods]]
name = "dp"
"""


def _plan(path, objects, **size):
    with open(path, "w") as f:
        f.write("".join(f'[[objects]]\nname = "{o}"\n' for o in objects) + PLAN.format(**size))
    return path


def _batch(plan, out, workers):
    """Wall time of one ``scanlab batch`` process; checks every run succeeded."""
    cmd = [sys.executable, "-m", "scanlab.cli", "batch", plan, "--out", out,
           "--workers", str(workers)]
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    with open(os.path.join(out, "summary.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 24 and all(r["status"] == "done" for r in rows), rows
    return seconds, load


def main(width=160, height=120, samples=8):
    os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(ROOT, ".cache", "numba"))
    work = tempfile.mkdtemp(prefix="scanlab-bench-batch-")
    try:
        plan = _plan(os.path.join(work, "plan.toml"), OBJECTS, w=width, h=height,
                     samples=samples)
        # warm-up (not timed): numba's cache for the four methods, the files Blender reads
        _batch(_plan(os.path.join(work, "warm.toml"), OBJECTS, w=32, h=24, samples=1),
               os.path.join(work, "warm"), 0)
        print(f"plan: 3 objects x 2 stereo rigs x 4 methods (ssd, sad, census, dp), "
              f"{width}x{height}, {samples} samples: 6 captures, 24 runs; {os.cpu_count()} cores")
        times = {0: [], 2: []}
        for i, workers in enumerate((0, 2, 2, 0)):
            out = os.path.join(work, f"out{i}")
            seconds, load = _batch(plan, out, workers)
            times[workers].append(seconds)
            side = "sequential (--workers 0)" if workers == 0 else "LocalCluster, 2 workers"
            print(f"  {side:<26} {seconds:7.1f} s   (load average {load:.1f} at start)")
            shutil.rmtree(out, ignore_errors=True)
        seq, par = sum(times[0]) / 2, sum(times[2]) / 2
        print(f"  mean: sequential {seq:.1f} s, LocalCluster {par:.1f} s: {par / seq:.2f}x "
              f"the sequential wall time (target <= 0.65x)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
