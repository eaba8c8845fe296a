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


@contextmanager
def folder_lock(folder, what="this folder"):
    """Hold ``folder/.scanlab.lock`` while the block runs; a second holder is refused.

    The lock names the process (``host pid``); a lock left by a process of this machine that
    no longer runs (killed, crashed) is taken over, one of another machine is respected.

    Raises
    ------
    ScanLabError
        Another live run holds the lock.
    """
    path = os.path.join(os.path.abspath(os.fspath(folder)), ".scanlab.lock")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            break
        except FileExistsError:
            try:
                with open(path, encoding="utf-8") as f:
                    host, pid = (f.read().split() + ["", ""])[:2]
            except OSError:
                host, pid = "", ""
            if host == _host() and pid.isdigit() and not _alive(int(pid)):
                try:
                    os.unlink(path)  # left by a run that was killed: take it over
                except FileNotFoundError:
                    pass
                continue
            raise ScanLabError(f"{what} is in use by another ScanLab run (process {pid or '?'} "
                               f"on {host or '?'}, {path}); wait for it to finish, or delete "
                               "the lock file if that run is gone") from None
    else:
        raise ScanLabError(f"cannot lock {path}; delete it if no other ScanLab run uses it")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(f"{_host()} {os.getpid()}\n")
        yield path
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass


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
