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


def release_long_job():
    """End the running long job (every exit path of a modal operator calls this)."""
    _long_job["name"] = None
