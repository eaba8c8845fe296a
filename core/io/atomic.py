"""Atomic writes and path checks: nothing half-written, nothing outside its folder."""

import os
import re
import shutil
import socket
import tempfile
from contextlib import contextmanager

from ..errors import CaptureError, ScanLabError


def atomic_write_bytes(path, data):
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextmanager
def atomic_folder(final, overwrite=False, what="folder"):
    """Yield a temporary folder beside ``final`` that becomes ``final`` when the block succeeds.

    An exception (or Ctrl-C) inside the block removes the temporary folder and leaves any
    existing ``final`` as it was. An existing ``final`` is replaced only when ``overwrite``.
    """
    final = os.path.abspath(os.fspath(final))
    if os.path.exists(final) and not overwrite:
        raise ScanLabError(f"{what} {final} already exists; choose another folder or pass "
                           "--force (overwrite=True) to replace it")
    parent = os.path.dirname(final)
    os.makedirs(parent, exist_ok=True)
    _remove_stale_partials(parent, os.path.basename(final))
    tmp = tempfile.mkdtemp(dir=parent,
                           prefix=f".{os.path.basename(final)}.partial-{_owner_tag()}-")
    try:
        yield tmp
        if os.path.exists(final) and not overwrite:
            # another run (a second `scanlab scan --out` on the same folder) finished first
            raise ScanLabError(f"{what} {final} was created by another run while this one "
                               "worked; choose another folder or pass --force "
                               "(overwrite=True) to replace it")
        if os.path.exists(final):
            old = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(final)}.old-")
            os.rmdir(old)
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _host():
    return re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname())[:40] or "host"


def _owner_tag():
    """``host-pid`` of this process, in the names of its temporary folders."""
    return f"{_host()}-{os.getpid()}"


def _alive(pid):
    if os.name == "nt":  # os.kill(pid, 0) would terminate the process there
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process, or unknown: leave its folder alone
        return True
    return True


def _remove_stale_partials(parent, base):
    """Remove the temporary folders of ``parent/base`` that a process of this machine left
    when it was killed or crashed (SIGKILL, a crash inside Blender): nothing cleaned them up,
    and that process no longer runs. Folders of live processes and of other machines (a
    shared batch folder) stay."""
    prefix = f".{base}.partial-{_host()}-"
    try:
        names = os.listdir(parent)
    except OSError:
        return
    for name in names:
        pid = name[len(prefix):].split("-", 1)[0] if name.startswith(prefix) else ""
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(os.path.join(parent, name), ignore_errors=True)


def safe_join(root, relative, what="path"):
    """``root/relative`` after checking that it stays inside ``root`` (no absolute, no ``..``,
    no symbolic link that leads out)."""
    if not isinstance(relative, str) or not relative:
        raise CaptureError(f"{what} must be a non-empty relative path string, got {relative!r}")
    if os.path.isabs(relative) or relative.startswith(("/", "\\")) or ":" in relative[:3]:
        raise CaptureError(f"{what} {relative!r} is absolute; paths in capture.json must be "
                           "relative to the capture folder")
    parts = relative.replace("\\", "/").split("/")
    if ".." in parts:
        raise CaptureError(f"{what} {relative!r} leaves the capture folder ('..' is not allowed)")
    root_real = os.path.realpath(root)
    full = os.path.join(root, *parts)
    real = os.path.realpath(full)
    if real != root_real and not real.startswith(root_real + os.sep):
        raise CaptureError(f"{what} {relative!r} leads outside the capture folder "
                           "(through a symbolic link)")
    return full
