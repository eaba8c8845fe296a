"""``scanlab batch`` on a LocalCluster of 2 workers against the same scans one after another.

The plan: 3 objects (sphere, cup, suzanne) x 2 stereo rigs (parallel, toed-in) x 4 methods
(ssd, sad, census, dp): 24 scans. Three ways, each a fresh process on an empty folder:

- ``scans``: the 24 scans one after another in one process, as a script without batch does
  them (``api.scan`` per object, rig and method: a capture each; no scene.blend);
- ``tasks``: ``scanlab batch --workers 0``: the plan's 6 captures and 24 runs in one process,
  one after another (each capture shared by its 4 methods; Cycles and numba on every core);
- ``dask``: ``scanlab batch --workers 2``: the same tasks on the embedded LocalCluster (each
  worker renders and runs numba on one thread).

Every arm starts from a fresh interpreter, so each pays its own start-up (the dask arm: the
cluster, and Blender and the numba cache loaded in each worker); numba's cache is warm for all
(an untimed run first). Order dask, tasks, scans, tasks, dask, so that a drift of the load hits
each side alike.

Issue 12's target: ``dask`` at most 0.65x the sequential wall time. Each time is printed with
the load average and the CPU seconds of the process tree (``os.wait4`` of the child). Wall
times show the parallel gain only when the machine grants the run both cores: the kernel shares
the CPUs between sessions (autogroups) first, so on a machine where other sessions keep the
cores busy every arm gets the same slice whatever its number of threads and the wall ratio
becomes the CPU ratio. Hence the printed ``cores`` (CPU / wall) of each arm, and a bound that
holds whatever the load: on an idle 2-core machine the sequential run takes at most its CPU
seconds and the dask run at least half of its own, so ``dask / tasks >= CPU_dask / (2 CPU_tasks)``.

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

# the scans of a plan one after another with api.scan (what a user does without batch)
SCANS = """
import os, sys
from scanlab.jobs import api
from scanlab.jobs.batch import load_plan
plan, out = load_plan(sys.argv[1]), sys.argv[2]
for r in plan["runs"]:
    c = plan["captures"][r["capture"]]
    api.scan(c["spec"], rig=c["kind"], method=r["method"], save_blend=False,
             overrides={**c["settings"], **r["parameters"]},
             out=os.path.join(out, r["object"], r["rig"], r["folder"]))
"""


def _plan(path, objects, **size):
    with open(path, "w") as f:
        f.write("".join(f'[[objects]]\nname = "{o}"\n' for o in objects) + PLAN.format(**size))
    return path


def _timed(cmd):
    """Wall and CPU seconds (user + system, the child and its reaped children) of ``cmd``, and
    the 1-minute load average at its start."""
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=ROOT,
                            text=True)
    output = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{output[-3000:]}")
    return seconds, usage.ru_utime + usage.ru_stime, load


def _batch(plan, out, workers):
    times = _timed([sys.executable, "-m", "scanlab.jobs.cli", "batch", plan, "--out", out,
                    "--workers", str(workers)])
    with open(os.path.join(out, "summary.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 24 and all(r["status"] == "done" for r in rows), rows
    return times


def _scans(plan, out):
    times = _timed([sys.executable, "-c", SCANS, plan, out])
    assert len([d for d, _, files in os.walk(out) if "metrics.json" in files]) == 24
    return times


def main(width=320, height=240, samples=16):
    os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(ROOT, ".cache", "numba"))
    work = tempfile.mkdtemp(prefix="scanlab-bench-batch-")
    try:
        plan = _plan(os.path.join(work, "plan.toml"), OBJECTS, w=width, h=height,
                     samples=samples)
        # warm-up (not timed): numba's cache for the four methods, the files Blender reads
        _batch(_plan(os.path.join(work, "warm.toml"), OBJECTS, w=32, h=24, samples=1),
               os.path.join(work, "warm"), 0)
        print(f"plan: 3 objects x 2 stereo rigs x 4 methods (ssd, sad, census, dp), "
              f"{width}x{height}, {samples} samples: 24 scans (6 captures + 24 runs in batch); "
              f"{os.cpu_count()} cores")
        label = {"dask": "batch, LocalCluster of 2 workers", "tasks": "batch --workers 0",
                 "scans": "24 x api.scan, one after another"}
        times = {k: [] for k in label}
        cpus = {k: [] for k in label}
        for i, side in enumerate(("dask", "tasks", "scans", "tasks", "dask")):
            out = os.path.join(work, f"out{i}")
            if side == "scans":
                wall, cpu, load = _scans(plan, out)
            else:
                wall, cpu, load = _batch(plan, out, 2 if side == "dask" else 0)
            times[side].append(wall)
            cpus[side].append(cpu)
            print(f"  {label[side]:<34} {wall:7.1f} s wall, {cpu:6.1f} s CPU, {cpu / wall:4.2f} "
                  f"cores   (load average {load:.1f} at start)", flush=True)
            shutil.rmtree(out, ignore_errors=True)
        mean = {k: sum(v) / len(v) for k, v in times.items()}
        cpu = {k: sum(v) / len(v) for k, v in cpus.items()}
        print(f"  wall: dask / scans one after another {mean['dask'] / mean['scans']:.2f}x; "
              f"dask / the same tasks one after another {mean['dask'] / mean['tasks']:.2f}x "
              f"(target <= 0.65x)")
        print(f"  CPU seconds: dask / tasks {cpu['dask'] / cpu['tasks']:.2f}x, dask / scans "
              f"{cpu['dask'] / cpu['scans']:.2f}x; so on an idle {os.cpu_count()}-core machine "
              f"dask / tasks >= {cpu['dask'] / (os.cpu_count() * cpu['tasks']):.2f}x and "
              f"dask / scans >= {cpu['dask'] / (os.cpu_count() * cpu['scans']):.2f}x")
        granted = min(c / w for k in times for c, w in zip(cpus[k], times[k]))
        if granted < 1.5:
            print(f"  note: some arm ran on {granted:.2f} cores on average: other sessions held "
                  "the CPUs, so these wall times measure CPU cost more than the parallel gain")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
