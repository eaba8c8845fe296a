"""Batch scanning on Dask (issue 12): a LocalCluster of 2 worker processes on loopback, tiny
renders (64x48, 1-2 samples), re-runs that skip what is complete, failing tasks that do not
stop the plan, and a worker killed mid-plan on an external cluster.

Every run's outputs are checked against the same method run without batch
(``api.reconstruct`` on the same capture): the arrays must be equal.
"""

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from scanlab.jobs import api
from scanlab.jobs.batch import THREADS_ENV, capture_task, load_plan, run_plan
from scanlab.core.errors import InputError, ScanLabError
from scanlab.core.io.pfm import read_pfm

PLAN = """
[[objects]]
name = "sphere"
[[objects]]
path = "broken.obj"
[[rigs]]
kind = "stereo"
resolution = [64, 48]
samples = 2
[[rigs]]
kind = "turntable"
resolution = [64, 48]
samples = 1
views = 6
[[methods]]
name = "ssd"
grid = { window = [3, 5] }
[[methods]]
name = "visual_hull"
resolution = 24
[[methods]]
name = "ncc"
min_disparity = 200
max_disparity = 260
"""


def _write_plan(folder, text):
    (folder / "broken.obj").write_text("this is not a mesh\nv 1 2\nf 1 2 3 x\n")
    (folder / "plan.toml").write_text(text)
    return folder / "plan.toml"


def _by_run(rows):
    return {f"{r['object']}/{r['rig']}/{r['run']}": r for r in rows}


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """The plan on the embedded LocalCluster with 2 worker processes."""
    root = tmp_path_factory.mktemp("batch")
    plan = _write_plan(root, PLAN)
    out = root / "out"
    seen = []
    t0 = time.perf_counter()
    rows = run_plan(str(plan), str(out), workers=2, progress=lambda f, m: seen.append(f),
                    log=lambda s: None)
    return {"plan": plan, "out": out, "rows": rows, "progress": seen,
            "seconds": time.perf_counter() - t0}


def test_plan_runs_every_fitting_method_and_reports_failures(first_run):
    rows = _by_run(first_run["rows"])
    # ssd and ncc fit the stereo rig, visual_hull the turntable: 4 runs per object
    assert sorted(rows) == sorted(f"{o}/{r}" for o in ("sphere", "broken") for r in (
        "stereo/ssd__window=3", "stereo/ssd__window=5", "stereo/ncc", "turntable/visual_hull"))
    for name in ("sphere/stereo/ssd__window=3", "sphere/stereo/ssd__window=5",
                 "sphere/turntable/visual_hull"):
        assert rows[name]["status"] == "done", rows[name]["error"]
    # a failing run and a failing capture are reported; the rest of the plan finished
    assert rows["sphere/stereo/ncc"]["status"] == "failed"
    assert "wider than the image" in rows["sphere/stereo/ncc"]["error"]
    for name, r in rows.items():
        if name.startswith("broken/"):
            assert r["status"] == "failed" and r["error"].startswith("capture failed: ")
    assert first_run["progress"][-1] == pytest.approx(1.0)
    assert not (first_run["out"] / "broken" / "stereo" / "capture").exists()


def test_outputs_equal_a_run_without_batch(first_run, tmp_path):
    """The folder of a batch run holds what scanlab reconstruct writes for the same run."""
    out = first_run["out"]
    cap = out / "sphere" / "stereo" / "capture"
    assert (cap / "capture.json").exists() and (cap / "preview.png").exists()
    run = out / "sphere" / "stereo" / "ssd__window=5"
    # as many numba threads as each of the 2 workers had: running sums in other chunks round
    # differently and flip near-ties of the winner-take-all
    import numba
    threads = numba.get_num_threads()
    numba.set_num_threads(min(threads, max(1, (os.cpu_count() or 1) // 2)))
    try:
        peer = api.reconstruct(str(cap), method="ssd", out=str(tmp_path / "peer"),
                               params={"window": 5})
    finally:
        numba.set_num_threads(threads)
    for name in peer["files"]:
        assert (run / name).exists(), name
    a, b = read_pfm(run / "depth.pfm"), read_pfm(tmp_path / "peer" / "depth.pfm")
    np.testing.assert_array_equal(a, b)
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["params"]["window"] == 5
    assert metrics["surface"] == pytest.approx(peer["metrics"]["surface"])
    assert metrics["timings"]["capture_s"] > 0
    meta = json.loads((run / "batch.json").read_text())
    assert meta["inputs"]["params"] == peer["metrics"]["params"]


def test_workers_render_on_their_share_of_the_cores(first_run):
    """Two workers on this machine: Cycles renders with cores // 2 threads in each (the count
    the scene reports after the capture; left alone it would use every core)."""
    capture = first_run["out"] / "sphere" / "stereo" / "capture"
    meta = json.loads((capture / "batch.json").read_text())
    assert meta["render_threads"] == max(1, (os.cpu_count() or 1) // 2)


def test_bad_worker_threads_setting_fails_the_capture_by_name(first_run, monkeypatch, tmp_path):
    monkeypatch.setenv(THREADS_ENV, "two")
    info = capture_task(load_plan(str(first_run["plan"]))["captures"][0], str(tmp_path))
    assert info["status"] == "failed"
    assert info["error"].startswith(f"{THREADS_ENV} must be a whole number of render threads")
    assert not list(tmp_path.iterdir())  # nothing rendered, nothing left


def test_summary_csv_and_html(first_run):
    out = first_run["out"]
    with open(out / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    assert list(rows[0])[:5] == ["object", "rig", "method", "parameters", "status"]
    assert "timings.reconstruction_s" in rows[0] and "error" in rows[0]
    for row in rows:
        run = out / row["folder"]
        if row["status"] == "done":
            metrics = json.loads((run / "metrics.json").read_text())
            assert float(row["surface.accuracy"]) == pytest.approx(
                metrics["surface"]["accuracy"], rel=1e-5)
            assert float(row["timings.reconstruction_s"]) == metrics["timings"]["reconstruction_s"]
        else:
            assert row["error"]
    by = {(r["object"], r["rig"], r["parameters"]): r for r in rows}
    assert by[("sphere", "stereo", "window=3")]["method"] == "ssd"
    page = (out / "summary.html").read_text()
    assert page.count("<tr class=") == 8 and "addEventListener('click'" in page
    assert "sphere/stereo/ssd__window=3/disparity.png" in page
    assert "sphere/turntable/capture/preview.png" in page


def test_command_line_rerun_reports_up_to_date_and_failed_runs(first_run, capsys):
    from scanlab.jobs.cli import main
    code = main(["batch", str(first_run["plan"]), "--out", str(first_run["out"]),
                 "--workers", "0"])
    out = capsys.readouterr().out
    assert code == 1  # some runs failed
    assert "8 runs: 0 done, 3 up to date, 5 failed" in out
    assert "failed sphere/stereo/ncc: the disparity range 200..260 is wider" in out
    code = main(["batch", str(first_run["plan"]), "--out", str(first_run["out"]),
                 "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"])
    assert code == 2 and "--workers sets the size" in capsys.readouterr().err


def test_rerun_skips_complete_outputs_and_replaces_only_with_force(first_run, tmp_path):
    # on a copy of the first run (times kept): the module's other tests read the original
    import shutil
    shutil.copytree(first_run["plan"].parent, tmp_path / "batch")
    out, plan = tmp_path / "batch" / "out", tmp_path / "batch" / "plan.toml"
    run = out / "sphere" / "stereo" / "ssd__window=3"
    stamp = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    cap_stamp = (out / "sphere" / "stereo" / "capture" / "capture.json").stat().st_mtime_ns
    # one more grid value: only its run executes (in this process, no Dask: workers=0)
    text = PLAN.replace("window = [3, 5]", "window = [3, 5, 7]")
    plan.write_text(text)
    rows = _by_run(run_plan(str(plan), str(out), workers=0, log=lambda s: None))
    assert rows["sphere/stereo/ssd__window=7"]["status"] == "done"
    for name in ("sphere/stereo/ssd__window=3", "sphere/stereo/ssd__window=5",
                 "sphere/turntable/visual_hull"):
        assert rows[name]["status"] == "cached"
    assert rows["sphere/stereo/ncc"]["status"] == "failed"  # no output: tried again
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == stamp
    assert (out / "sphere" / "stereo" / "capture" / "capture.json").stat().st_mtime_ns == cap_stamp
    # a changed parameter under the same folder name: refused, then replaced with force
    plan.write_text(text.replace("resolution = 24", "resolution = 20"))
    rows = _by_run(run_plan(str(plan), str(out), workers=0, log=lambda s: None))
    vh = rows["sphere/turntable/visual_hull"]
    assert vh["status"] == "failed" and "--force" in vh["error"]
    rows = _by_run(run_plan(str(plan), str(out), workers=0, force=True, log=lambda s: None))
    assert rows["sphere/turntable/visual_hull"]["status"] == "done"
    meta = json.loads((out / "sphere" / "turntable" / "visual_hull" / "batch.json").read_text())
    assert meta["inputs"]["params"]["resolution"] == 20
    assert rows["sphere/stereo/ssd__window=3"]["status"] == "cached"
    assert not [p for p in (out / "sphere" / "turntable").iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("text, message", [
    ("[[objects]]\nname='sphere'\n[[rigs]]\nkind='stereo'\n[[methods]]\nname='visual_hull'\n",
     "fits none of the plan's rigs"),
    ("[[objects]]\nname='sphere'\n[[rigs]]\nkind='stereo'\n[[methods]]\nname='nope'\n",
     "unknown method"),
    ("[[objects]]\npath='*.glb'\n[[rigs]]\nkind='stereo'\n[[methods]]\nname='ssd'\n",
     "matches no object file"),
    ("[[objects]]\nname='sphere'\n[[rigs]]\nkind='stereo'\nbaseline=-1\n[[methods]]\n"
     "name='ssd'\n", "below its minimum"),
    ("[[objects]]\nname='sphere'\n[[rigs]]\nkind='stereo'\n[[methods]]\nname='ssd'\n"
     "grid={windw=[3]}\n", "no parameter 'windw'"),
    ("[[objects]]\nname='sphere'\n[[rigs]]\nkind='stereo'\n[[methods]]\nname='ssd'\n"
     "[[methods]]\nname='ssd'\nwindow=5\n", "give one of them a label"),
    ("[[objects]]\nname='sphere'\n[[rigs]]\nkind='stereo'\n", "at least one [[methods]]"),
    ("objects = 3 = 4", "not valid TOML"),
])
def test_bad_plans_are_refused_before_anything_runs(tmp_path, text, message):
    path = tmp_path / "plan.toml"
    path.write_text(text)
    with pytest.raises(InputError, match="plan.toml") as err:
        load_plan(str(path))
    assert message in str(err.value)


def test_without_dask_the_plan_is_refused_before_any_folder(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    plan = tmp_path / "plan.toml"
    plan.write_text("[[objects]]\nname='sphere'\n[[rigs]]\nkind='stereo'\n[[methods]]\n"
                    "name='ssd'\n")
    with pytest.raises(InputError, match=r"pip install 'scanlab\[batch\]'.*--workers 0"):
        run_plan(str(plan), str(tmp_path / "out"), workers=2, log=lambda s: None)
    assert not (tmp_path / "out").exists()


def test_a_second_plan_on_the_same_folder_is_refused(first_run):
    from scanlab.core.io.atomic import folder_lock
    out = first_run["out"]
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    with folder_lock(out):  # as a plan running in another process would hold it
        with pytest.raises(ScanLabError, match=r"in use by another ScanLab run \(process \d+"):
            run_plan(str(first_run["plan"]), str(out), workers=0, log=lambda s: None)
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before


# --- a worker killed mid-plan, on an external cluster (the --scheduler path) -------------------

GATE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "batch_gate.py")

KILL_PLAN = """
[[objects]]
name = "sphere"
[[objects]]
name = "cup"
[[rigs]]
kind = "stereo"
resolution = [64, 48]
samples = 1
[[methods]]
name = "gc_expansion"
grid = { lam = [0.1, 0.3, 1.0, 3.0] }
"""


@pytest.fixture
def cluster(tmp_path):
    """A Dask scheduler and two worker processes without nannies (a killed one stays dead)."""
    sched_file = tmp_path / "scheduler.json"
    gate = tmp_path / "gate"
    gate.mkdir()
    env = dict(os.environ, NUMBA_NUM_THREADS="1", SCANLAB_TEST_GATE=str(gate))
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler",
                               "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(sched_file)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    deadline = time.time() + 60
    while not sched_file.exists() and time.time() < deadline:
        time.sleep(0.1)
    workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker",
                                 "--scheduler-file", str(sched_file), "--nthreads", "1",
                                 "--no-nanny", "--no-dashboard", "--host", "127.0.0.1",
                                 "--preload", str(GATE), "--name", f"w{i}"], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
               for i in range(2)]
    procs += workers
    address = json.loads(sched_file.read_text())["address"]
    from distributed import Client
    with Client(address, timeout="60s") as client:
        client.wait_for_workers(2, timeout=60)
    yield address, workers, gate
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=30)


def test_killed_worker_loses_no_finished_result(tmp_path, cluster):
    """The worker that wrote the first result is killed while the other seven runs are held
    (tests/blender/batch_gate.py); they then all run on the other worker."""
    address, workers, gate = cluster
    plan = tmp_path / "plan.toml"
    plan.write_text(KILL_PLAN)
    out = tmp_path / "out"
    result = {}

    def run():
        try:
            result["rows"] = run_plan(str(plan), str(out), scheduler=address,
                                      log=lambda s: None)
        except BaseException as err:  # shown by the assertions below
            result["error"] = repr(err)

    thread = threading.Thread(target=run)
    thread.start()
    try:
        # wait for the first finished run, then kill the worker that wrote it
        first, deadline = None, time.time() + 300
        while first is None and time.time() < deadline and thread.is_alive():
            found = sorted(out.glob("*/stereo/gc_expansion__*/batch.json"))
            first = found[0] if found else None
            time.sleep(0.05)
        assert first is not None, ("no run finished", result.get("error"),
                                   [(r["run"], r["error"]) for r in result.get("rows", [])])
        assert len(list(out.glob("*/stereo/gc_expansion__*/batch.json"))) == 1  # the gate held
        before = first.read_text()
        pid = json.loads(before)["pid"]
        victim = next(w for w in workers if w.pid == pid)
        survivor = next(w for w in workers if w.pid != pid)
        victim.send_signal(signal.SIGKILL)
        assert victim.wait(timeout=10) == -signal.SIGKILL
    finally:
        (gate / "release").touch()  # the held runs go on (on the survivor)
    thread.join(timeout=300)
    assert not thread.is_alive(), "the plan did not finish after the kill"
    assert "error" not in result, result["error"]
    rows = result["rows"]
    assert len(rows) == 8 and all(r["status"] in ("done", "cached") for r in rows), \
        [(r["run"], r["error"]) for r in rows if r["status"] == "failed"]
    # the finished result was not lost nor written again; the seven others were written by
    # the remaining worker after the kill
    assert first.read_text() == before
    others = [json.loads(m.read_text()) for m in out.glob("*/stereo/gc_expansion__*/batch.json")
              if m != first]
    assert len(others) == 7 and all(meta["pid"] == survivor.pid for meta in others), \
        [meta["pid"] for meta in others]
    assert not [p for p in out.glob("*/stereo/.*")], "a partial folder was left"
