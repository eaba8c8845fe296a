"""Batch scanning on Dask: ``scanlab batch PLAN.toml --out DIR``.

A plan (TOML) lists objects, rigs and methods; every (object, rig) pair is one capture task and
every method run on a capture is one task that depends on it. ScanLab has no scheduler of its
own: the tasks run on Dask distributed, by default on an embedded ``LocalCluster`` (one worker
process per core, one task at a time each: every worker process imports ``bpy`` itself, so each
one is its own Blender; Cycles and numba get ``cores // workers`` threads per worker through
``SCANLAB_WORKER_THREADS`` and ``NUMBA_NUM_THREADS``, so that the workers do not ask for more
threads than there are cores, and Dask's own profiler and monitors sample rarely), or with
``scheduler="tcp://host:8786"`` on an existing cluster (start its workers with ``--nthreads 1``;
set the two variables in their environment to the same effect).

The plan::

    [[objects]]
    path = "assets/*.obj"              # files or globs, relative to the plan's folder
    [[objects]]
    name = "suzanne"                   # or a built-in asset
    [[rigs]]
    kind = "stereo"                    # any rig kind, its settings as keys
    resolution = [320, 240]
    samples = 16
    [[methods]]
    name = "ssd"                       # runs on every rig of the plan that it fits
    grid = { window = [5, 9, 15] }     # optional: one run per combination
    median = 3                         # other keys: fixed parameters of every run

Optional keys: ``label`` (the folder name of an object, a rig or a method's runs; rigs default
to their kind, file objects to the file name without extension), ``object`` (the object inside a
``.blend`` file), ``rigs = ["label", ...]`` on a method (only those rigs).

Output layout (``DIR`` must be one folder that the client and every worker see at the same
path, e.g. a shared file system on a cluster: captures move between workers as files there,
the tasks pass only paths and small dicts)::

    DIR/<object>/<rig>/capture/           the capture folder (as ``scanlab capture`` writes it)
    DIR/<object>/<rig>/<run>/             the files of ``scanlab reconstruct`` (result.ply,
                                          depth.pfm, metrics.json ...) and preview.png
    DIR/summary.csv, DIR/summary.html     one row per run

``<run>`` is the method's name, or for grid runs ``<method>__<name>=<value>`` for each grid
parameter in the grid's order (``ssd__window=5``, ``ssd__window=5__median=3``).

Every output folder is written to a temporary folder and renamed when complete, with a
``batch.json`` inside holding the content hash of its inputs (the object file's bytes or the
asset name, the rig and its settings; for a run also the method and its parameters). A re-run
skips every output whose ``batch.json`` matches; an output that exists with another hash (the
plan changed) or without one is never replaced unless ``force``. A failed task is reported in
the summary with its error and the rest of the plan goes on; when a worker dies, Dask runs its
tasks again on the other workers, and finished outputs are files that stay where they are.
"""

import csv
import glob
import hashlib
import html
import io
import itertools
import json
import os
import re
import shutil
import socket
import sys
import threading
import time

from ..core import registry
from ..core.errors import CaptureError, InputError, ScanLabError
from ..core.io.atomic import folder_lock

__all__ = ["load_plan", "run_plan", "write_summary", "run_folder_name"]

#: Version of the hashed inputs and of ``batch.json``; a change invalidates old outputs.
FORMAT = 1
META_FILE = "batch.json"
_OBJECT_KEYS = {"path", "name", "object", "label"}
_RIG_KEYS = {"kind", "label", "resolution", "samples"}
_METHOD_KEYS = {"name", "grid", "label", "rigs"}
_MESH_EXTS = (".obj", ".ply", ".stl", ".glb", ".gltf", ".blend")
#: One capture at a time per worker process: bpy is one scene, not thread-safe.
_BPY_LOCK = threading.Lock()
#: Render threads of a worker's Cycles (set by the embedded cluster to cores // workers, as
#: NUMBA_NUM_THREADS): workers that each render on every core only take turns on them.
THREADS_ENV = "SCANLAB_WORKER_THREADS"


# --- the plan ----------------------------------------------------------------------------------

def _safe_label(text):
    """A folder name: letters, digits and ``._=+-``; anything else becomes ``_``."""
    label = re.sub(r"[^A-Za-z0-9._=+\-]", "_", str(text)).strip("._") or "_"
    return label


def _format_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def run_folder_name(method, grid_values):
    """Folder name of one run: ``method`` or ``method__name=value__...`` (grid order).

    Parameters
    ----------
    method : str
        The method's name (or the plan entry's ``label``).
    grid_values : dict
        The grid parameters of this run, in the grid's order (name -> resolved value).
    """
    parts = [method] + [f"{k}={_format_value(v)}" for k, v in grid_values.items()]
    return _safe_label("__".join(parts))


def _file_digest(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _hash(doc):
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def _where(path, table, i, entry):
    name = entry.get("label") or entry.get("name") or entry.get("kind") or entry.get("path")
    return f"{path}: [[{table}]] #{i + 1}" + (f" ({name})" if name else "")


def _check_keys(entry, allowed, where, extra_ok=False):
    if not isinstance(entry, dict):
        raise InputError(f"{where} must be a table of keys, got {entry!r}")
    if not extra_ok:
        unknown = sorted(set(entry) - allowed)
        if unknown:
            raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
                             f"{', '.join(sorted(allowed))}")


def _plan_objects(path, entries, root):
    objects = []
    for i, e in enumerate(entries):
        where = _where(path, "objects", i, e if isinstance(e, dict) else {})
        _check_keys(e, _OBJECT_KEYS, where)
        if ("path" in e) == ("name" in e):
            raise InputError(f"{where}: give exactly one of path = \"FILE or GLOB\" or "
                             "name = \"<built-in asset>\"")
        if "name" in e:
            name = e["name"]
            if not isinstance(name, str) or not name or os.path.splitext(name)[1]:
                raise InputError(f"{where}: name must be a built-in asset name (demo, sphere, "
                                 f"cup, suzanne), got {name!r}; files go in path = ...")
            objects.append({"label": _safe_label(e.get("label", name)), "spec": name,
                            "object_name": None, "digest": f"asset:{name}"})
            continue
        pattern = e["path"]
        if not isinstance(pattern, str) or not pattern:
            raise InputError(f"{where}: path must be a file name or glob string")
        full = os.path.join(root, os.path.expanduser(pattern))
        files = sorted(glob.glob(full, recursive=True)) if glob.has_magic(full) else [full]
        files = [f for f in files if os.path.splitext(f)[1].lower() in _MESH_EXTS]
        if not files:
            raise InputError(f"{where}: {pattern!r} matches no object file ({', '.join(_MESH_EXTS)}"
                             f") under {root}; paths are relative to the plan's folder")
        if "label" in e and len(files) > 1:
            raise InputError(f"{where}: label applies to one file, but {pattern!r} matches "
                             f"{len(files)}")
        for f in files:
            if not os.path.isfile(f):
                raise InputError(f"{where}: object file {f} does not exist")
            ext = os.path.splitext(f)[1].lower()
            if ext == ".blend" and not e.get("object"):
                raise InputError(f"{where}: {f} is a .blend file: name the object inside it "
                                 "with object = \"NAME\"")
            if ext != ".blend" and e.get("object"):
                raise InputError(f"{where}: object = ... only applies to .blend files")
            stem = os.path.splitext(os.path.basename(f))[0]
            label = e.get("label") or (f"{stem}-{e['object']}" if e.get("object") else stem)
            objects.append({"label": _safe_label(label), "spec": os.path.abspath(f),
                            "object_name": e.get("object"),
                            "digest": f"file:{_file_digest(f)}:{e.get('object') or ''}"})
    _unique([o["label"] for o in objects], path, "objects", [o["spec"] for o in objects])
    return objects


def _plan_rigs(path, entries):
    from .api import _rig_settings
    rigs = []
    for i, e in enumerate(entries):
        where = _where(path, "rigs", i, e if isinstance(e, dict) else {})
        _check_keys(e, _RIG_KEYS, where, extra_ok=True)
        kind = e.get("kind")
        if not isinstance(kind, str):
            raise InputError(f"{where}: give the rig's kind = \"...\" (one of "
                             f"{', '.join(registry.rigs())})")
        settings = {k: v for k, v in e.items() if k not in _RIG_KEYS}
        resolution = e.get("resolution")
        if resolution is not None and (not isinstance(resolution, list) or len(resolution) != 2):
            raise InputError(f"{where}: resolution must be [width, height], got {resolution!r}")
        try:
            values = _rig_settings(kind, resolution, e.get("samples"), settings)
        except ScanLabError as err:
            raise InputError(f"{where}: {err}") from None
        rigs.append({"label": _safe_label(e.get("label", kind)), "kind": kind,
                     "settings": values})
    _unique([r["label"] for r in rigs], path, "rigs", [r["kind"] for r in rigs])
    return rigs


def _plan_methods(path, entries, rigs):
    runs = []  # (rig label, method, folder, given params, resolved values)
    for i, e in enumerate(entries):
        where = _where(path, "methods", i, e if isinstance(e, dict) else {})
        _check_keys(e, _METHOD_KEYS, where, extra_ok=True)
        try:
            m = registry.get(e.get("name"))
        except ScanLabError as err:
            raise InputError(f"{where}: {err}") from None
        grid = e.get("grid", {})
        if not isinstance(grid, dict) or any(not isinstance(v, list) or not v
                                             for v in grid.values()):
            raise InputError(f"{where}: grid must be a table of non-empty lists, e.g. "
                             "grid = { window = [5, 9] }")
        fixed = {k: v for k, v in e.items() if k not in _METHOD_KEYS}
        both = sorted(set(fixed) & set(grid))
        if both:
            raise InputError(f"{where}: {', '.join(both)} is both a fixed parameter and in the "
                             "grid; keep one")
        label = e.get("label", m.name)
        if not isinstance(label, str) or not label:
            raise InputError(f"{where}: label must be a non-empty string, e.g. label = \"ssd-small\"")
        only = e.get("rigs")
        if only is not None and (not isinstance(only, list) or
                                 not all(isinstance(r, str) for r in only)):
            raise InputError(f"{where}: rigs must be a list of rig labels, e.g. rigs = [\"stereo\"]")
        fits = [r for r in rigs if r["kind"] in m.rigs and (only is None or r["label"] in only)]
        if only is not None:
            missing = sorted(set(only) - {r["label"] for r in rigs})
            if missing:
                raise InputError(f"{where}: rigs {', '.join(missing)} are not in the plan; its "
                                 f"rigs are {', '.join(r['label'] for r in rigs)}")
        if not fits:
            raise InputError(f"{where}: method {m.name} fits none of the plan's rigs "
                             f"({', '.join(r['kind'] for r in rigs) or 'none'}); it works with "
                             f"rig {', '.join(m.rigs)}")
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            given = dict(fixed, **dict(zip(keys, combo)))
            try:
                values = m.resolve(given)
            except ScanLabError as err:
                raise InputError(f"{where}: {err}") from None
            folder = run_folder_name(label, {k: values[k] for k in keys})
            for r in fits:
                runs.append({"rig": r["label"], "method": m.name, "folder": folder,
                             "parameters": given, "values": values})
    for r in rigs:
        _unique([x["folder"] for x in runs if x["rig"] == r["label"]], path, "methods",
                [x["method"] for x in runs if x["rig"] == r["label"]])
    return runs


def _unique(labels, path, table, what, hint='give one of them a label = "..."'):
    seen = {}
    for label, w in zip(labels, what):
        if label in seen:
            raise InputError(f"{path}: [[{table}]]: two entries would write to the folder "
                             f"{label!r} ({seen[label]} and {w}); "
                             f"{hint}")
        seen[label] = w


def load_plan(path):
    """Read and check a plan file; nothing is rendered.

    Parameters
    ----------
    path : str
        A TOML file with ``[[objects]]``, ``[[rigs]]`` and ``[[methods]]`` tables (see the
        module docstring). Relative object paths are relative to the plan's folder.

    Returns
    -------
    dict
        ``captures``: list of capture tasks (``object``, ``rig``, ``kind``, ``spec``,
        ``object_name``, ``settings``, ``hash``), ``runs``: list of runs (``object``, ``rig``,
        ``method``, ``folder``, ``parameters``, ``values``, ``capture`` (its capture's index),
        ``hash``).

    Raises
    ------
    InputError
        An unreadable plan, an unknown key, rig, method or parameter, a glob matching nothing, a
        method that fits no rig of the plan, two entries writing to the same folder.
    """
    import tomllib
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except OSError as err:
        raise InputError(f"cannot read plan {path}: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"plan {path} is not valid TOML: {err}") from None
    except UnicodeDecodeError as err:
        raise InputError(f"plan {path} is not UTF-8 text (byte {err.start}); save it as "
                         "UTF-8") from None
    unknown = sorted(set(doc) - {"objects", "rigs", "methods"})
    if unknown:
        raise InputError(f"{path}: unknown table(s) {', '.join(unknown)}; a plan has "
                         "[[objects]], [[rigs]] and [[methods]]")
    for table in ("objects", "rigs", "methods"):
        if not isinstance(doc.get(table), list) or not doc[table]:
            raise InputError(f"{path}: the plan needs at least one [[{table}]] entry")
    root = os.path.dirname(os.path.abspath(path))
    objects = _plan_objects(path, doc["objects"], root)
    rigs = _plan_rigs(path, doc["rigs"])
    method_runs = _plan_methods(path, doc["methods"], rigs)
    captures, runs = [], []
    for o in objects:
        for r in rigs:
            cap_hash = _hash({"format": FORMAT, "object": o["digest"], "rig": r["kind"],
                              "settings": r["settings"]})
            captures.append({"object": o["label"], "rig": r["label"], "kind": r["kind"],
                             "spec": o["spec"], "object_name": o["object_name"],
                             "settings": r["settings"], "hash": cap_hash})
            for x in method_runs:
                if x["rig"] != r["label"]:
                    continue
                runs.append(dict(x, object=o["label"], capture=len(captures) - 1,
                                 hash=_hash({"format": FORMAT, "capture": cap_hash,
                                             "method": x["method"], "params": x["values"]})))
    return {"path": os.path.abspath(path), "captures": captures, "runs": runs}


# --- the tasks (run on the workers) -------------------------------------------------------------

def _read_meta(folder):
    try:
        with open(os.path.join(folder, META_FILE), encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def _output_state(folder, expected_hash):
    """``"missing"``, ``"complete"`` (its batch.json matches and lists only files that exist) or
    ``"foreign"`` (it exists but from other inputs, or not written by a batch)."""
    if not os.path.exists(folder):
        return "missing", None
    meta = _read_meta(folder)
    if (meta and meta.get("hash") == expected_hash
            and all(os.path.exists(os.path.join(folder, f)) for f in meta.get("files", []))):
        return "complete", meta
    return "foreign", meta


def _write_meta(folder, kind, hash_, inputs, files, seconds, cpu_seconds, **extra):
    from ..core.io.atomic import atomic_write_bytes
    meta = {"format": FORMAT, "kind": kind, "hash": hash_, "inputs": inputs, "files": files,
            "seconds": round(seconds, 3), "cpu_s": round(cpu_seconds, 3),
            "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "host": socket.gethostname(), "pid": os.getpid(), **extra}  # which worker wrote it
    atomic_write_bytes(os.path.join(folder, META_FILE),
                       json.dumps(meta, indent=1, default=str).encode("utf-8"))


def _refuse_foreign(folder, meta):
    why = ("was written from other inputs (the plan changed)" if meta
           else "was not written by scanlab batch")
    return (f"{folder} exists and {why}; pass --force (force=True) to replace it, or use "
            "another --out")


def _error_text(err):
    if isinstance(err, ScanLabError):
        return str(err)
    return f"{type(err).__name__}: {err}"


def _walk_files(folder):
    out = []
    for base, _dirs, names in os.walk(folder):
        out += [os.path.relpath(os.path.join(base, n), folder) for n in names]
    return sorted(out)


_BLENDER_SCRIPTS = re.compile(r"[/\\](bpy|blender)[/\\]\d+\.\d+[/\\]scripts([/\\]|$)")


def _forget_inherited_blender_paths():
    """A worker spawned by a process that imported bpy inherits its sys.path, with Blender's
    scripts folders (their ``modules/bpy`` shadows the bpy module: "No module named '_bpy'").
    Drop them before this process imports bpy itself; bpy adds them back."""
    if "bpy" not in sys.modules:
        sys.path[:] = [p for p in sys.path if not _BLENDER_SCRIPTS.search(p)]


def _fix_render_threads():
    """Make every scene this process loads render with ``$SCANLAB_WORKER_THREADS`` threads.

    ``api.capture`` starts from a new empty file each time, so the setting goes in a persistent
    ``load_post`` handler (installed once per process) rather than on the current scene."""
    import bpy
    value = os.environ.get(THREADS_ENV, "0")
    try:
        threads = int(value)
    except ValueError:
        raise InputError(f"{THREADS_ENV} must be a whole number of render threads, got "
                         f"{value!r}; unset it to render on every core") from None
    if threads <= 0 or any(getattr(h, "__name__", "") == "_scanlab_worker_threads"
                           for h in bpy.app.handlers.load_post):
        return

    @bpy.app.handlers.persistent
    def _scanlab_worker_threads(*_args):
        for scene in bpy.data.scenes:
            scene.render.threads_mode, scene.render.threads = "FIXED", threads

    bpy.app.handlers.load_post.append(_scanlab_worker_threads)


def capture_task(task, out, force=False):
    """Render one capture of the plan into ``out/<object>/<rig>/capture`` (a worker's job).

    Skips a complete capture with the same input hash; never raises: a failure comes back as
    ``status = "failed"`` with its ``error``.

    Returns
    -------
    dict
        ``status`` (``"done"``, ``"cached"`` or ``"failed"``), ``folder``, ``seconds``,
        ``error``, ``hash``.
    """
    folder = os.path.join(out, task["object"], task["rig"], "capture")
    info = {"object": task["object"], "rig": task["rig"], "folder": folder, "hash": task["hash"],
            "status": "failed", "error": "", "seconds": None}
    try:
        state, meta = _output_state(folder, task["hash"])
        if state == "complete":
            return dict(info, status="cached", seconds=meta.get("seconds"))
        if state == "foreign" and not force:
            return dict(info, error=_refuse_foreign(folder, meta))
        _forget_inherited_blender_paths()
        _fix_render_threads()
        from . import api
        from ..core.io.atomic import atomic_folder
        from ..core.io.images import write_png
        with _BPY_LOCK:
            t0, cpu0 = time.perf_counter(), time.process_time()
            with atomic_folder(folder, overwrite=True, what="capture") as tmp:
                api.capture(task["spec"], rig=task["kind"], out=tmp,
                            object_name=task["object_name"], settings=task["settings"],
                            overwrite=True)
                seconds = time.perf_counter() - t0
                import bpy
                render_threads = bpy.context.scene.render.threads  # what Cycles used
                from ..core.capture import Capture
                cap = Capture.load(tmp)
                frames = cap.frames_of(cap.camera().name) or range(len(cap.frames))
                if len(frames):  # the summary's picture of the capture: its first image
                    write_png(os.path.join(tmp, "preview.png"), cap.image(frames[0]), srgb=True)
                inputs = {k: task[k] for k in ("spec", "object_name", "kind", "settings")}
                _write_meta(tmp, "capture", task["hash"], inputs,
                            [f for f in _walk_files(tmp) if f != META_FILE], seconds,
                            time.process_time() - cpu0,
                            render_threads=render_threads)
        return dict(info, status="done", seconds=round(seconds, 3))
    except Exception as err:  # reported in the summary; the rest of the plan goes on
        return dict(info, error=_error_text(err))


def method_task(run, capture_info, out, force=False):
    """Run one method on a capture and write ``out/<object>/<rig>/<run>/`` (a worker's job).

    ``capture_info`` is what :func:`capture_task` returned (Dask passes it when the capture is
    done). Never raises; a failure comes back as ``status = "failed"``.

    Returns
    -------
    dict
        ``status``, ``folder``, ``metrics`` (the contents of metrics.json), ``seconds``,
        ``error``.
    """
    folder = os.path.join(out, run["object"], run["rig"], run["folder"])
    info = _run_info(run, folder)
    try:
        if capture_info["status"] == "failed":
            return dict(info, error=f"capture failed: {capture_info['error']}")
        state, meta = _output_state(folder, run["hash"])
        if state == "complete":
            return dict(info, status="cached", metrics=_read_metrics(folder))
        if state == "foreign" and not force:
            return dict(info, error=_refuse_foreign(folder, meta))
        from . import api
        from ..core.capture import Capture
        from ..core.io.atomic import atomic_folder
        if not os.path.isfile(os.path.join(capture_info["folder"], "capture.json")):
            raise CaptureError(f"capture {capture_info['folder']} is not there on this worker: "
                               "--out must be a folder every worker sees at the same path "
                               "(a shared file system)")
        cap = Capture.load(capture_info["folder"])
        m = registry.get(run["method"])
        t0, cpu0 = time.perf_counter(), time.process_time()
        with atomic_folder(folder, overwrite=True, what="output folder") as tmp:
            extra = {"capture_s": capture_info["seconds"]} if capture_info["seconds"] else {}
            summary = api._run_and_save(cap, m, run["values"], tmp, None, None, extra)
            files = summary["files"] + _write_preview(tmp, cap)
            seconds = time.perf_counter() - t0
            _write_meta(tmp, "run", run["hash"],
                        {"capture": capture_info["hash"], "method": run["method"],
                         "params": run["values"]}, files, seconds, time.process_time() - cpu0)
        return dict(info, status="done", metrics=_read_metrics(folder), seconds=round(seconds, 3))
    except Exception as err:  # reported in the summary; the rest of the plan goes on
        return dict(info, error=_error_text(err))


def _run_info(run, folder, **values):
    info = {"object": run["object"], "rig": run["rig"], "method": run["method"],
            "run": run["folder"], "parameters": run["parameters"], "folder": folder,
            "status": "failed", "error": "", "metrics": {}, "seconds": None}
    info.update(values)
    return info


def _read_metrics(folder):
    try:
        with open(os.path.join(folder, "metrics.json"), encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def _write_preview(folder, cap):
    """``preview.png``: the result's surface (result.ply) seen by the capture's first camera."""
    from ..core.io.images import write_png
    from ..core.io.ply import read_ply
    from .report import splat
    ply = os.path.join(folder, "result.ply")
    if not os.path.exists(ply):
        return []
    write_png(os.path.join(folder, "preview.png"), splat(read_ply(ply)["points"], cap.camera()))
    return ["preview.png"]


# --- running a plan -----------------------------------------------------------------------------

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


def run_plan(plan, out, scheduler=None, workers=None, force=False, progress=None, log=None):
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

    Returns
    -------
    list of dict
        One row per run: ``object``, ``rig``, ``method``, ``run``, ``parameters``, ``status``
        (``done``, ``cached``, ``failed``), ``error``, ``metrics``, ``seconds``, ``folder``.
    """
    log = log or print
    if not isinstance(plan, dict):
        plan = load_plan(plan)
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
        if _output_state(folder, c["hash"])[0] == "complete":
            cap_results[i] = capture_task(c, out)
    for i, r in enumerate(runs):
        folder = os.path.join(out, r["object"], r["rig"], r["folder"])
        if _output_state(folder, r["hash"])[0] == "complete":
            run_results[i] = _run_info(r, folder, status="cached", metrics=_read_metrics(folder))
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
                result = {"status": "failed", "error": _error_text(err), "seconds": None,
                          "folder": "", "hash": ""}
                if kind == "run":
                    result = _run_info(runs[i], "", error=_error_text(err))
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


# --- the summary --------------------------------------------------------------------------------

def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (int, float, str, bool)) or v is None:
            out[key] = v
    return out


_FIXED = ("object", "rig", "method", "parameters", "status")


def _rows(results):
    rows = []
    for r in results:
        metrics = {k: v for k, v in (r.get("metrics") or {}).items()
                   if k not in ("method", "rig", "params", "timings")}
        timings = (r.get("metrics") or {}).get("timings", {})
        row = {"object": r["object"], "rig": r["rig"], "method": r["method"],
               "parameters": " ".join(f"{k}={_format_value(v)}"
                                      for k, v in r["parameters"].items()),
               "status": r["status"]}
        row.update(_flatten(metrics))
        row.update(_flatten(timings, "timings."))
        row["task_s"] = r.get("seconds")
        row["error"] = r.get("error", "")
        row["folder"] = os.path.join(r["object"], r["rig"], r["run"])
        rows.append(row)
    return rows


def _columns(rows):
    metric_cols = sorted({k for row in rows for k in row} -
                         set(_FIXED) - {"task_s", "error", "folder"})
    metric_cols = [k for k in metric_cols if not k.startswith("timings.")] + \
        [k for k in metric_cols if k.startswith("timings.")]
    return list(_FIXED) + metric_cols + ["task_s", "error", "folder"]


_PICTURES = ("preview.png", "disparity.png", "depth_error.png", "normals.png")

_SORT_JS = """
document.querySelectorAll('th').forEach((th, col) => th.addEventListener('click', () => {
  const body = th.closest('table').tBodies[0], up = th.dataset.up !== '1';
  document.querySelectorAll('th').forEach(h => delete h.dataset.up);
  th.dataset.up = up ? '1' : '0';
  const key = tr => { const t = tr.cells[col].textContent.trim(), n = parseFloat(t);
    return t === '' ? null : (isNaN(n) ? t : n); };
  [...body.rows].sort((a, b) => { const x = key(a), y = key(b);
    if (x === null || y === null) return (x === null) - (y === null);
    const c = typeof x === 'number' && typeof y === 'number' ? x - y
      : String(x).localeCompare(String(y));
    return up ? c : -c; }).forEach(tr => body.appendChild(tr));
}));
"""


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def write_summary(out, results):
    """Write ``out/summary.csv`` and ``out/summary.html`` (a table sortable by any column by a
    click on its header, with the capture's first image and the run's pictures).

    Parameters
    ----------
    out : str
        The plan's output folder.
    results : list of dict
        What :func:`run_plan` returns.

    Returns
    -------
    (str, str)
        The two paths.
    """
    from ..core.io.atomic import atomic_write_bytes
    rows = _rows(results)
    cols = _columns(rows)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _cell(row.get(k)) for k in cols})
    csv_path = os.path.join(out, "summary.csv")
    atomic_write_bytes(csv_path, buf.getvalue().encode("utf-8"))

    n_failed = sum(r["status"] == "failed" for r in rows)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>ScanLab batch</title>",
             "<style>body{font-family:sans-serif;margin:1.5em}table{border-collapse:collapse}"
             "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right;vertical-align:top}"
             "th{background:#eee;cursor:pointer;position:sticky;top:0}"
             "td.t{text-align:left}tr.failed td{background:#fdd}"
             "img{width:96px;image-rendering:pixelated;border:1px solid #ccc;margin:1px}</style>"
             "</head><body><h1>ScanLab batch</h1>",
             f"<p>{len(rows)} runs, {n_failed} failed. Click a column header to sort by it "
             "(again to reverse). Data: <a href='summary.csv'>summary.csv</a>.</p>",
             "<table><thead><tr><th>pictures</th>" +
             "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr></thead><tbody>"]
    for row in rows:
        run_dir = os.path.join(out, row["folder"])
        cap_rel = os.path.join(os.path.dirname(row["folder"]), "capture", "preview.png")
        pics = [cap_rel] if os.path.exists(os.path.join(out, cap_rel)) else []
        pics += [os.path.join(row["folder"], p) for p in _PICTURES
                 if os.path.exists(os.path.join(run_dir, p))]
        imgs = "".join(f"<a href='{html.escape(p)}'><img src='{html.escape(p)}' "
                       f"title='{html.escape(p)}'></a>" for p in pics)
        cells = []
        for c in cols:
            v = row.get(c)
            text = html.escape(_cell(v))
            if c == "folder" and row["status"] != "failed":
                text = f"<a href='{html.escape(row['folder'])}/'>{text}</a>"
            cls = " class='t'" if not isinstance(v, (int, float)) or isinstance(v, bool) else ""
            cells.append(f"<td{cls}>{text}</td>")
        parts.append(f"<tr class='{html.escape(row['status'])}'><td class='t'>{imgs}</td>"
                     + "".join(cells) + "</tr>")
    parts += ["</tbody></table>", f"<script>{_SORT_JS}</script></body></html>"]
    html_path = os.path.join(out, "summary.html")
    atomic_write_bytes(html_path, "\n".join(parts).encode("utf-8"))
    return csv_path, html_path
