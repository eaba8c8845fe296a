"""The tasks of a batch that a worker runs (one capture, one method run), the worker's bpy
set-up, and the ``batch.json`` that marks each complete output with the hash of its inputs."""

import json
import os
import re
import socket
import sys
import threading
import time

from ...core import registry
from ...core.errors import CaptureError, InputError, ScanLabError
from .plan import FORMAT, META_FILE

#: One capture at a time per worker process: bpy is one scene, not thread-safe.
_BPY_LOCK = threading.Lock()
#: Render threads of a worker's Cycles (set by the embedded cluster to cores // workers, as
#: NUMBA_NUM_THREADS): workers that each render on every core only take turns on them.
THREADS_ENV = "SCANLAB_WORKER_THREADS"


def _read_meta(folder):
    try:
        with open(os.path.join(folder, META_FILE), encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def output_state(folder, expected_hash):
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
    from ...core.io.atomic import atomic_write_bytes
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


def error_text(err):
    """The one-line error of a failed task: a ScanLabError's message, else ``Type: message``."""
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
        state, meta = output_state(folder, task["hash"])
        if state == "complete":
            return dict(info, status="cached", seconds=meta.get("seconds"))
        if state == "foreign" and not force:
            return dict(info, error=_refuse_foreign(folder, meta))
        _forget_inherited_blender_paths()
        _fix_render_threads()
        from .. import api
        from ...core.io.atomic import atomic_folder
        from ...core.io.images import write_png
        with _BPY_LOCK:
            t0, cpu0 = time.perf_counter(), time.process_time()
            with atomic_folder(folder, overwrite=True, what="capture",
                               inputs=[task["spec"]]) as tmp:
                api.capture(task["spec"], rig=task["kind"], out=tmp,
                            object_name=task["object_name"], settings=task["settings"],
                            overwrite=True)
                seconds = time.perf_counter() - t0
                import bpy
                render_threads = bpy.context.scene.render.threads  # what Cycles used
                from ...core.capture import Capture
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
        return dict(info, error=error_text(err))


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
    info = run_info(run, folder)
    try:
        if capture_info["status"] == "failed":
            return dict(info, error=f"capture failed: {capture_info['error']}")
        state, meta = output_state(folder, run["hash"])
        if state == "complete":
            return dict(info, status="cached", metrics=read_metrics(folder))
        if state == "foreign" and not force:
            return dict(info, error=_refuse_foreign(folder, meta))
        from .. import runner
        from ...core.capture import Capture
        from ...core.io.atomic import atomic_folder
        if not os.path.isfile(os.path.join(capture_info["folder"], "capture.json")):
            raise CaptureError(f"capture {capture_info['folder']} is not there on this worker: "
                               "--out must be a folder every worker sees at the same path "
                               "(a shared file system)")
        cap = Capture.load(capture_info["folder"])
        m = registry.get(run["method"])
        t0, cpu0 = time.perf_counter(), time.process_time()
        with atomic_folder(folder, overwrite=True, what="output folder",
                           inputs=[capture_info["folder"]]) as tmp:
            extra = {"capture_s": capture_info["seconds"]} if capture_info["seconds"] else {}
            summary = runner.run_and_save(cap, m, run["values"], tmp, None, None, extra)
            files = summary["files"] + _write_preview(tmp, cap)
            seconds = time.perf_counter() - t0
            _write_meta(tmp, "run", run["hash"],
                        {"capture": capture_info["hash"], "method": run["method"],
                         "params": run["values"]}, files, seconds, time.process_time() - cpu0)
        return dict(info, status="done", metrics=read_metrics(folder), seconds=round(seconds, 3))
    except Exception as err:  # reported in the summary; the rest of the plan goes on
        return dict(info, error=error_text(err))


def run_info(run, folder, **values):
    """The summary row of one run (``failed`` until ``values`` say otherwise)."""
    info = {"object": run["object"], "rig": run["rig"], "method": run["method"],
            "run": run["folder"], "parameters": run["parameters"], "folder": folder,
            "status": "failed", "error": "", "metrics": {}, "seconds": None}
    info.update(values)
    return info


def read_metrics(folder):
    """``metrics.json`` of a run folder as a dict, ``{}`` when it is missing or unreadable."""
    try:
        with open(os.path.join(folder, "metrics.json"), encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def _write_preview(folder, cap):
    """``preview.png``: the result's surface (result.ply) seen by the capture's first camera."""
    from ...core.io.images import write_png
    from ...core.io.ply import read_ply
    from ..report import splat
    ply = os.path.join(folder, "result.ply")
    if not os.path.exists(ply):
        return []
    write_png(os.path.join(folder, "preview.png"), splat(read_ply(ply)["points"], cap.camera()))
    return ["preview.png"]
