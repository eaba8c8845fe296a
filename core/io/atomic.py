"""Atomic writes and path checks: nothing half-written, nothing outside its folder, no input or
protected folder replaced."""

import errno
import os
import re
import shutil
import socket
import tempfile
from contextlib import contextmanager

from ..errors import CaptureError, OutputError, ScanLabError
from ..signals import defer_sigint

#: errno values that mean "this location cannot take the output" (the user's to fix).
_WRITE_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EFBIG, errno.ENAMETOOLONG,
                 errno.ENOTDIR, errno.EISDIR, errno.EEXIST, errno.EMLINK}


def describe_os_error(err, path=None):
    """One line naming the path and the cause of an ``OSError``.

    Parameters
    ----------
    err : OSError
    path : str, optional
        The path to name (default: ``err.filename``).

    Returns
    -------
    str
        ``"cannot write X: No space left on device"`` for the errors of a location that cannot
        take the output, ``"X: cause"`` for the others.
    """
    name = path or err.filename or "?"
    cause = err.strerror or str(err) or type(err).__name__
    name = os.fsdecode(name) if isinstance(name, bytes) else name
    return f"{'cannot write ' if err.errno in _WRITE_ERRNOS else ''}{name}: {cause}"


def _contains(folder, path):
    """``path`` is ``folder`` or lies inside it (both absolute, normalised)."""
    folder = folder.rstrip(os.sep) or os.sep
    return path == folder or path.startswith(folder if folder == os.sep else folder + os.sep)


def _forms(path):
    """The absolute and the resolved (symbolic links followed) form of ``path``."""
    return {os.path.abspath(path), os.path.realpath(path)}


def check_output(path, inputs=(), overwrite=False, what="output folder", file=False):
    """Refuse an output that cannot be written or would destroy data; returns its absolute path.

    Checked before any work starts, and again by :func:`atomic_folder` (so every writer of a
    folder shares this one check):

    - the path is a non-empty string (or ``os.PathLike``);
    - an existing output is replaced only with ``overwrite``, and never when it is, holds, or
      lies inside one of ``inputs`` (capture folder, object file, images), or is (or holds) the
      current folder, the home folder or a filesystem root (a mount point);
    - ``file``: an existing output is not a folder;
    - the nearest existing parent is a writable folder (not a regular file), and no name is
      longer than the file system allows.

    Parameters
    ----------
    path : str or os.PathLike
    inputs : iterable of str or os.PathLike
        The files and folders the command reads (missing ones and ``None`` are skipped).
    overwrite : bool
        ``--force``.
    what : str
        What the output is, for the messages ("output folder", "error image").
    file : bool
        The output is one file, not a folder.

    Raises
    ------
    OutputError
    """
    if isinstance(path, bytes) or not isinstance(path, (str, os.PathLike)):
        raise OutputError(f"the {what} must be a path (str), got {type(path).__name__} "
                          f"{path!r:.60}")
    path = os.fspath(path)
    if not isinstance(path, str):
        raise OutputError(f"the {what} must be a str path, got {type(path).__name__}")
    if not path.strip():
        raise OutputError(f"the {what} is empty; give a path (--out {'FILE' if file else 'DIR'})")
    if "\0" in path:
        raise OutputError(f"the {what} {path!r} contains a NUL character")
    full = os.path.abspath(path)
    if os.path.lexists(full):
        reason = _protected(full, inputs)
        if reason:
            raise OutputError(f"refusing to {'replace' if overwrite else 'write'} {what} "
                              f"{full}: {reason}; choose another --out")
        if not overwrite:
            raise OutputError(f"{what} {full} already exists; choose another "
                              f"{'file' if file else 'folder'} or pass --force "
                              "(overwrite=True) to replace it")
        if file and os.path.isdir(full):
            raise OutputError(f"{what} {full} is a folder; give a file name")
        if not file and not os.path.isdir(full):
            raise OutputError(f"{what} {full} is a file, not a folder; give a folder name")
    _check_parent(full, what, file)
    return full


def _protected(full, inputs):
    """Why ``full`` must not be replaced, or ''."""
    outs = _forms(full)
    if os.path.ismount(full) or os.path.dirname(full) == full:
        return "it is a filesystem root"
    for label, place in (("the current folder", os.getcwd()),
                         ("your home folder", os.path.expanduser("~"))):
        if any(_contains(o, p) for o in outs for p in _forms(place)):
            return f"it is or holds {label} {place}"
    for inp in inputs or ():
        if inp is None or isinstance(inp, bytes) or not isinstance(inp, (str, os.PathLike)):
            continue
        inp = os.fspath(inp)
        if not inp or not os.path.lexists(inp):
            continue
        ins = _forms(inp)
        if any(_contains(o, i) for o in outs for i in ins):
            return f"it is or holds the input {inp}"
        if os.path.isdir(inp) and any(_contains(i, o) for o in outs for i in ins):
            return f"it lies inside the input folder {inp}"
    return ""


def _check_parent(full, what, file=False):
    parent = os.path.dirname(full)
    while not os.path.lexists(parent) and os.path.dirname(parent) != parent:
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise OutputError(f"cannot create {what} {full}: {parent} is a file, not a folder")
    try:
        name_max = os.pathconf(parent, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        name_max = 255
    parts = [p for p in full.split(os.sep) if p]
    # a folder is built as ".NAME.partial-HOST-PID-XXXXXXXX" beside it
    margin = 0 if file else len(f"..partial-{_owner_tag()}-") + 8
    for i, part in enumerate(parts):
        allowed = name_max - (margin if i == len(parts) - 1 else 0)
        if len(os.fsencode(part)) > allowed:
            raise OutputError(f"cannot create {what} {full}: the name {part[:24]}... is "
                              f"{len(os.fsencode(part))} bytes, longer than this file system "
                              f"allows here ({allowed} bytes)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write {what} {full}: {parent} is read-only or not writable "
                          "by you")


def _makedirs(folder):
    """``os.makedirs(folder, exist_ok=True)``; returns the folders it created, deepest last."""
    created = []
    f = os.path.abspath(folder)
    while not os.path.isdir(f):
        created.append(f)
        up = os.path.dirname(f)
        if up == f:
            break
        f = up
    for d in reversed(created):
        try:
            os.mkdir(d)
        except FileExistsError:
            if not os.path.isdir(d):
                raise
    return created[::-1]


def _remove_created(created):
    for d in reversed(created):
        try:
            os.rmdir(d)
        except OSError:
            pass


def atomic_write_bytes(path, data):
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename.

    Any failure (a full or read-only disk, Ctrl-C) leaves neither the temporary file nor the
    folders this call created; an ``OSError`` becomes an :class:`OutputError` naming ``path``.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    created, tmp = [], None
    try:
        created = _makedirs(folder)
        with defer_sigint():
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-",
                                       suffix=os.path.basename(path)[-40:])
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException as err:
        with defer_sigint():  # a second Ctrl-C must not stop the clean-up halfway
            if tmp is not None and os.path.lexists(tmp):
                os.unlink(tmp)
            _remove_created(created)
        if isinstance(err, OSError) and not isinstance(err, ScanLabError):
            raise OutputError(describe_os_error(err, path)) from err
        raise


def atomic_write_files(items):
    """Write several files so that either all of them are written or none changes.

    Parameters
    ----------
    items : list of (path, bytes)

    Each goes to a temporary file beside it first; the earlier versions are moved aside, the
    new files renamed in, and the earlier versions deleted only when every rename succeeded.
    On any failure the files written so far are removed and the earlier versions put back; an
    ``OSError`` becomes an :class:`OutputError` naming the path it concerned.
    """
    tmps, moved, placed, created = {}, {}, [], []
    current = None
    try:
        for path, data in items:
            current = path = os.fspath(path)
            if os.path.isdir(path) and not os.path.islink(path):  # never moved aside
                raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), path)
            folder = os.path.dirname(os.path.abspath(path))
            created += _makedirs(folder)
            with defer_sigint():
                fd, tmps[path] = tempfile.mkstemp(dir=folder, prefix=".tmp-",
                                                  suffix=os.path.basename(path)[-40:])
            with os.fdopen(fd, "wb") as f:
                f.write(data)
        with defer_sigint():
            for path, _ in items:
                current = path = os.fspath(path)
                if os.path.lexists(path):
                    aside = tmps[path] + ".old"
                    os.rename(path, aside)
                    moved[path] = aside
                os.rename(tmps[path], path)
                del tmps[path]
                placed.append(path)
        for aside in moved.values():
            try:
                os.unlink(aside)
            except OSError:
                pass
    except BaseException as err:
        with defer_sigint():  # a second Ctrl-C must not stop the clean-up halfway
            for path in placed:
                if os.path.lexists(path):
                    os.unlink(path)
            for path, aside in moved.items():
                os.replace(aside, path)
            for tmp in tmps.values():
                if os.path.lexists(tmp):
                    os.unlink(tmp)
            _remove_created(created)
        if isinstance(err, OSError) and not isinstance(err, ScanLabError):
            raise OutputError(describe_os_error(err, current)) from err
        raise


@contextmanager
def atomic_folder(final, overwrite=False, what="folder", inputs=()):
    """Yield a temporary folder beside ``final`` that becomes ``final`` when the block succeeds.

    An exception (or Ctrl-C) inside the block removes the temporary folder (and the parent
    folders made for it) and leaves any existing ``final`` as it was. An existing ``final`` is
    replaced only when ``overwrite``, and never when :func:`check_output` refuses it (an input
    of the command, the current or home folder, a filesystem root). An ``OSError`` becomes an
    :class:`OutputError` naming the final path and the cause.
    """
    final = check_output(final, inputs, overwrite, what)
    parent = os.path.dirname(final)
    created, tmp = [], None
    try:
        created = _makedirs(parent)
        _remove_stale_partials(parent, os.path.basename(final))
        with defer_sigint():  # no moment where the folder exists and nobody owns it
            tmp = tempfile.mkdtemp(dir=parent,
                                   prefix=f".{os.path.basename(final)}.partial-{_owner_tag()}-")
        yield tmp
        if os.path.exists(final) and not overwrite:
            # another run (a second `scanlab scan --out` on the same folder) finished first
            raise ScanLabError(f"{what} {final} was created by another run while this one "
                               "worked; choose another folder or pass --force "
                               "(overwrite=True) to replace it")
        if os.path.exists(final):
            check_output(final, inputs, overwrite, what)  # it may have changed meanwhile
            with defer_sigint():  # the swap is two renames: no signal between them
                old = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(final)}.old-")
                os.rmdir(old)
                os.replace(final, old)
                try:
                    os.replace(tmp, final)
                except BaseException:
                    os.replace(old, final)  # put the earlier output back
                    raise
                tmp = None
                shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
            tmp = None
    except BaseException as err:
        with defer_sigint():  # a second Ctrl-C must not stop the clean-up halfway
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
            _remove_created(created)
        if isinstance(err, OSError) and not isinstance(err, ScanLabError):
            raise OutputError(describe_os_error(err, _final_name(err.filename, final))) \
                from err
        if isinstance(err, OutputError) and tmp and tmp in str(err):  # from a writer inside
            raise OutputError(str(err).replace(tmp, final)) from err.__cause__
        raise


def _final_name(name, final):
    """``name`` with this process's temporary folder of ``final`` (``.NAME.partial-*``,
    ``.NAME.old-*``) replaced by ``final``: the user knows the final name, not ours."""
    if not isinstance(name, str):
        return final
    parent, base = os.path.split(final)
    if os.path.dirname(name) == parent or name.startswith(parent + os.sep):
        rest = name[len(parent) + 1:]
        first, _, tail = rest.partition(os.sep)
        if first.startswith((f".{base}.partial-", f".{base}.old-")):
            return os.path.join(final, tail) if tail else final
    return name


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


def _remove_stale_partials(parent, base, prefix=None):
    """Remove the temporary folders of ``parent/base`` that a process of this machine left
    when it was killed or crashed (SIGKILL, a crash inside Blender): nothing cleaned them up,
    and that process no longer runs. Folders of live processes and of other machines (a
    shared batch folder) stay."""
    prefix = prefix or f".{base}.partial-{_host()}-"
    try:
        names = os.listdir(parent)
    except OSError:
        return
    for name in names:
        pid = name[len(prefix):].split("-", 1)[0] if name.startswith(prefix) else ""
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(os.path.join(parent, name), ignore_errors=True)


def scratch_folder(prefix):
    """A new private folder ``TMPDIR/PREFIX-HOST-PID-XXXXXXXX`` for intermediate files (Cycles'
    EXR renders); the caller removes it with :func:`remove_scratch_folder`.

    Folders of the same prefix left by processes of this machine that no longer run (SIGKILL,
    a crash inside Blender, where no clean-up runs) are removed first, so they do not pile up.

    Parameters
    ----------
    prefix : str
        The start of the folder's name (``"scanlab-render"``).

    Returns
    -------
    str
        The absolute path of the new, empty folder.
    """
    base = tempfile.gettempdir()
    _remove_stale_partials(base, None, prefix=f"{prefix}-{_host()}-")
    with defer_sigint():  # the folder exists only once its name is known to the caller
        return tempfile.mkdtemp(prefix=f"{prefix}-{_owner_tag()}-", dir=base)


def remove_scratch_folder(folder):
    """Remove a :func:`scratch_folder` (``None``: nothing), even while a stop signal arrives."""
    if folder:
        with defer_sigint():
            shutil.rmtree(folder, ignore_errors=True)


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
