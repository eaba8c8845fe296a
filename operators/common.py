"""Shared by the operators: user errors become reports, paths resolve like Blender's."""

import os

import bpy

from ..core.errors import ScanLabError


def abspath(path):
    """An absolute file-system path for a Blender path ('//' = the .blend file's folder, or the
    current folder while the file is unsaved)."""
    path = bpy.path.abspath(path) if path.startswith("//") and bpy.data.filepath else \
        (path[2:] if path.startswith("//") else path)
    return os.path.abspath(os.path.expanduser(path))


def parse_assignments(text, what="params"):
    """``"a=1 b=2"`` or ``"a=1, b=2"`` -> {"a": "1", "b": "2"} (values coerced by the registry)."""
    out = {}
    for item in text.replace(",", " ").split():
        if "=" not in item:
            raise ScanLabError(f"{what}: {item!r} is not NAME=VALUE")
        name, value = item.split("=", 1)
        out[name.strip()] = value.strip()
    return out


def report_error(op, err):
    """Report ``err`` on ``op`` and return {'CANCELLED'}; only ScanLabError is a user error."""
    op.report({"ERROR"}, str(err))
    return {"CANCELLED"}


def status(context, text):
    """Show ``text`` in the status bar (None clears it); harmless without a window."""
    ws = getattr(context, "workspace", None)
    if ws is not None:
        try:
            ws.status_text_set(text)
        except (AttributeError, RuntimeError, TypeError):
            pass


# --- one long job at a time -------------------------------------------------------------------
# A modal capture and a modal reconstruction would both drive the scene and the status bar;
# interleaving them corrupts the capture (frames rendered with the other job's changes).
_long_job = {"name": None}


def running_job():
    """The name of the long operator now running (modal capture or reconstruction), or None."""
    return _long_job["name"]


def claim_long_job(op, name):
    """Mark ``name`` as the running long job; if another one runs, report it on ``op``.

    Returns
    -------
    bool
        True when ``op`` may go on; False when it must return {'CANCELLED'} (already reported).
    """
    if refused_while_busy(op):
        return False
    _long_job["name"] = name
    return True


def refused_while_busy(op):
    """Report on ``op`` and return True when a long job runs (``op`` must then cancel)."""
    if _long_job["name"] is None:
        return False
    op.report({"ERROR"}, f"ScanLab is busy with {_long_job['name']}; wait for it to finish "
                         "or press Esc to cancel it, then try again")
    return True


def start_modal(op, context, interval):
    """Run ``op`` modally: a window timer every ``interval`` seconds (``op._timer``), the
    progress bar, the modal handler; returns {'RUNNING_MODAL'} for ``invoke``."""
    wm = context.window_manager
    op._timer = wm.event_timer_add(interval, window=context.window)
    wm.progress_begin(0, 100)
    wm.modal_handler_add(op)
    return {"RUNNING_MODAL"}


def end_modal(op, context):
    """Undo :func:`start_modal` (the timer once), clear the status bar and release the long
    job :func:`claim_long_job` took."""
    wm = context.window_manager
    if op._timer is not None:
        wm.event_timer_remove(op._timer)
        op._timer = None
    wm.progress_end()
    status(context, None)
    release_long_job()


def release_long_job():
    """End the running long job (every exit path of a modal operator calls this)."""
    _long_job["name"] = None


class WorkerJob:
    """execute / invoke / modal / cancel of an operator whose job runs in a worker thread.

    Headless (or without a window) the job blocks; from the UI it runs in a thread while a modal
    timer shows its progress in the status bar, Esc cancels. Blender data is touched only on the
    main thread: the operator class defines

    - ``_setup(context) -> job`` (a dict; reads properties and Blender data),
    - ``_run(job, progress=None, cancelled=None) -> done`` (pure computation and files, the
      worker thread's part: ``jobs.runner`` for a reconstruction),
    - ``_finish(context, job, done, seconds) -> {'FINISHED'}`` (import, report),
    - ``_label(job) -> str`` (status bar and messages) and ``_busy(job) -> str`` (what another
      long job is told is running).
    """

    _timer = None

    def _run_context(self, context):
        """The context manager the blocking run is wrapped in (default: none)."""
        import contextlib
        return contextlib.nullcontext()

    def execute(self, context):
        import time
        if refused_while_busy(self):
            return {"CANCELLED"}
        try:
            job = self._setup(context)
            t0 = time.perf_counter()
            with self._run_context(context):
                done = self._run(job)
            return self._finish(context, job, done, time.perf_counter() - t0)
        except ScanLabError as err:
            return report_error(self, err)

    def invoke(self, context, event):
        import threading
        import time
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            job = self._setup(context)
        except ScanLabError as err:
            return report_error(self, err)
        if not claim_long_job(self, self._busy(job)):
            return {"CANCELLED"}
        job.update(fraction=0.0, message="starting", done=None, error=None,
                   t0=time.perf_counter())
        self._job = job
        self._cancel = threading.Event()

        def progress(fraction, message=""):
            job["fraction"], job["message"] = fraction, message

        def work():
            try:
                job["done"] = self._run(job, progress=progress, cancelled=self._cancel.is_set)
            except BaseException as err:  # noqa: BLE001 - handed to the main thread
                job["error"] = err

        self._thread = threading.Thread(target=work, name=f"{self.bl_idname}-worker",
                                        daemon=True)
        self._thread.start()
        return start_modal(self, context, 0.1)

    def _end(self, context):
        end_modal(self, context)

    def cancel(self, context):
        """Blender ends the modal run (file load, window closed): stop as Esc would."""
        self._cancel.set()
        self._thread.join()
        self._end(context)

    def modal(self, context, event):
        import time
        from ..core.errors import CancelledError
        job = self._job
        if event.type == "ESC":
            self._cancel.set()
            self._thread.join()
            self._end(context)
            self.report({"WARNING"}, f"{self._label(job)} cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if self._thread.is_alive():
            context.window_manager.progress_update(int(100 * job["fraction"]))
            status(context, f"ScanLab {self._label(job)}: {job['message']} "
                            f"({100 * job['fraction']:.0f} %) - Esc to cancel")
            return {"RUNNING_MODAL"}
        self._end(context)
        err = job["error"]
        if isinstance(err, CancelledError):
            self.report({"WARNING"}, f"{self._label(job)} cancelled")
            return {"CANCELLED"}
        if isinstance(err, ScanLabError):
            return report_error(self, err)
        if err is not None:
            raise err
        try:
            return self._finish(context, job, job["done"], time.perf_counter() - job["t0"])
        except ScanLabError as err2:
            return report_error(self, err2)
