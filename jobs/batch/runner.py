"""Running a plan: the outputs already complete are skipped, the rest run in this process one
after another (``workers=0``) or as tasks on Dask (an embedded ``LocalCluster`` or a scheduler)."""

import glob
import os
import shutil

from ...core.errors import InputError
from ...core.io.atomic import folder_lock
from .plan import load_plan
from .summary import write_summary
from .tasks import (THREADS_ENV, error_text, output_state, read_metrics, run_info,
                    capture_task, method_task)


def _dashboard_text(client):
    import importlib.util
    if importlib.util.find_spec("bokeh") is None:
        return "Dask dashboard unavailable (bokeh is not installed)"
    return f"Dask dashboard: {client.dashboard_link}"


_QUIET_DASK = {"distributed.worker.profile.enabled": False,
               "distributed.admin.tick.interval": "1s",
               "distributed.admin.system-monitor.interval": "5s",
               "distributed.admin.system-monitor.disk": False,
               "distributed.worker.memory.monitor-interval": "1s"}


def _start_cluster(workers, log):
    import logging
    import importlib.util
    import dask
    from distributed import Client, LocalCluster
    cores = os.cpu_count() or 1
    n = workers or cores
    threads = str(max(1, cores // n))
    env = {"NUMBA_NUM_THREADS": threads, THREADS_ENV: threads}
    if "NUMBA_CACHE_DIR" in os.environ:
        env["NUMBA_CACHE_DIR"] = os.environ["NUMBA_CACHE_DIR"]
    has_bokeh = importlib.util.find_spec("bokeh") is not None
    # the tasks fill every core, so Dask's own sampling would take CPU from them: the statistical
    # profiler (the running task's stack every 10 ms), the event-loop health tick (20 ms), the
    # system and memory monitors (0.5 s, 0.1 s). Measured idle, 2 workers: 0.086 of a core with
    # the defaults, 0.014 with these. The nannies pass the configuration to their workers.
    with dask.config.set(_QUIET_DASK):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=":8787" if has_bokeh else None,
                               silence_logs=logging.ERROR, env=env)
        client = Client(cluster)
    log(f"LocalCluster {cluster.scheduler_address}: {n} worker processes, 1 task, "
        f"{threads} render and numba thread(s) each")
    return cluster, client


def _clean_partials(out, plan):
    """Remove temporary folders a killed worker left (no task of the plan runs any more)."""
    for parent in {os.path.join(out, c["object"], c["rig"]) for c in plan["captures"]}:
        for p in glob.glob(os.path.join(parent, ".*.partial-*")) + \
                glob.glob(os.path.join(parent, ".*.old-*")):
            shutil.rmtree(p, ignore_errors=True)


def run_plan(plan, out, scheduler=None, workers=None, force=False, progress=None, log=None,
             max_runs=None, allow_absolute=False):
    """Run every capture and method run of a plan; write ``out/summary.csv`` and ``.html``.

    Parameters
    ----------
    plan : str or dict
        A plan file or what :func:`load_plan` returned.
    out : str
        The output folder (shared by the client and every worker at the same path).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); default: an embedded
        ``LocalCluster`` on this machine.
    workers : int, optional
        Worker processes of the embedded cluster (default: one per core); 0 runs the tasks in
        this process one after another, without Dask.
    force : bool
        Replace outputs that exist from other inputs (complete matching outputs are skipped
        anyway).
    progress : callable(fraction, message), optional
        Tasks done so far.
    log : callable(str), optional
        Where the cluster and dashboard addresses go (default: print).
    max_runs : int, optional
        Most runs the plan may expand to (default :data:`.plan.DEFAULT_MAX_RUNS`).
    allow_absolute : bool
        Object paths and globs may lead outside the plan's folder.

    Returns
    -------
    list of dict
        One row per run: ``object``, ``rig``, ``method``, ``run``, ``parameters``, ``status``
        (``done``, ``cached``, ``failed``), ``error``, ``metrics``, ``seconds``, ``folder``.
    """
    log = log or print
    if not isinstance(plan, dict):
        from .plan import DEFAULT_MAX_RUNS
        plan = load_plan(plan, DEFAULT_MAX_RUNS if max_runs is None else max_runs,
                         allow_absolute)
    if scheduler is not None and workers is not None:
        raise InputError("--workers sets the size of the embedded LocalCluster; with --scheduler "
                         "the cluster's own workers run the plan")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 0):
        raise InputError(f"--workers must be 0 (no Dask, one after another) or a positive number "
                         f"of worker processes, got {workers!r}")
    if workers != 0:
        try:
            import distributed  # noqa: F401  (before any folder is made)
        except ImportError:
            raise InputError("scanlab batch runs its tasks on Dask, which is not installed here: "
                             "pip install 'scanlab[batch]' (dask and distributed), or pass "
                             "--workers 0 to run the plan in this process") from None
    out = os.path.abspath(os.fspath(out))
    os.makedirs(out, exist_ok=True)
    # two plans writing one folder would interleave their summaries and partial folders
    with folder_lock(out, f"batch output folder {out}"):
        return _run_locked(plan, out, scheduler, workers, force, progress, log)


def _run_locked(plan, out, scheduler, workers, force, progress, log):
    captures, runs = plan["captures"], plan["runs"]
    # outputs that are already complete are not even submitted
    cap_results = [None] * len(captures)
    run_results = [None] * len(runs)
    for i, c in enumerate(captures):
        folder = os.path.join(out, c["object"], c["rig"], "capture")
        if output_state(folder, c["hash"])[0] == "complete":
            cap_results[i] = capture_task(c, out)
    for i, r in enumerate(runs):
        folder = os.path.join(out, r["object"], r["rig"], r["folder"])
        if output_state(folder, r["hash"])[0] == "complete":
            run_results[i] = run_info(r, folder, status="cached", metrics=read_metrics(folder))
    todo_caps = [i for i, c in enumerate(cap_results) if c is None and
                 any(r["capture"] == i and run_results[j] is None for j, r in enumerate(runs))]
    todo_runs = [i for i, r in enumerate(run_results) if r is None]
    total = len(todo_caps) + len(todo_runs)
    done, failed = 0, 0

    def tick(result, what):
        nonlocal done, failed
        done += 1
        failed += result["status"] == "failed"
        if progress:
            progress(done / max(total, 1), f"{done}/{total} tasks ({failed} failed): {what}")

    def start():  # after the cluster's address lines, so that they do not break the bar
        if progress:
            progress(0.0 if total else 1.0,
                     f"0/{total} tasks ({len(runs) - len(todo_runs)} runs up to date)")

    try:
        if not total:
            start()
        elif workers == 0:
            start()
            for i in todo_caps:
                cap_results[i] = capture_task(captures[i], out, force)
                tick(cap_results[i], f"capture {captures[i]['object']}/{captures[i]['rig']}")
            for i in todo_runs:
                r = runs[i]
                run_results[i] = method_task(r, cap_results[r["capture"]], out, force)
                tick(run_results[i], f"{r['object']}/{r['rig']}/{r['folder']}")
        else:
            _run_on_dask(plan, out, force, scheduler, workers, cap_results, run_results,
                         todo_caps, todo_runs, start, tick, log)
    finally:  # also after Ctrl-C: the cluster is closed by then, its workers gone
        _clean_partials(out, plan)
    write_summary(out, run_results)
    return run_results


def _run_on_dask(plan, out, force, scheduler, workers, cap_results, run_results, todo_caps,
                 todo_runs, start, tick, log):
    from distributed import Client, as_completed
    captures, runs = plan["captures"], plan["runs"]
    cluster = None
    if scheduler is None:
        cluster, client = _start_cluster(workers, log)
    else:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as err:
            raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {err}; start one "
                             "with 'dask scheduler' and workers with 'dask worker ADDRESS "
                             "--nthreads 1'") from None
        log(f"Dask scheduler {scheduler}: {len(client.scheduler_info()['workers'])} workers")
    log(_dashboard_text(client))
    start()
    try:
        what = {}
        cap_futures = {}
        for i in todo_caps:
            c = captures[i]
            f = client.submit(capture_task, c, out, force, pure=False, priority=1,
                              key=f"capture-{c['object']}/{c['rig']}-{c['hash'][:12]}")
            cap_futures[i] = f
            what[f.key] = ("capture", i)
        futures = list(cap_futures.values())
        for i in todo_runs:
            r = runs[i]
            dep = cap_futures.get(r["capture"], cap_results[r["capture"]])
            f = client.submit(method_task, r, dep, out, force, pure=False,
                              key=f"run-{r['object']}/{r['rig']}/{r['folder']}-{r['hash'][:12]}")
            futures.append(f)
            what[f.key] = ("run", i)
        for f in as_completed(futures):
            kind, i = what[f.key]
            try:
                result = f.result()
            except Exception as err:  # KilledWorker (a task that kills its workers), lost data
                result = {"status": "failed", "error": error_text(err), "seconds": None,
                          "folder": "", "hash": ""}
                if kind == "run":
                    result = run_info(runs[i], "", error=error_text(err))
            if kind == "capture":
                cap_results[i] = result
                tick(result, f"capture {captures[i]['object']}/{captures[i]['rig']}")
            else:
                run_results[i] = result
                tick(result, f"{runs[i]['object']}/{runs[i]['rig']}/{runs[i]['folder']}")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
