"""Ctrl-C, SIGTERM and SIGHUP around blocking Blender calls and imports.

In the bpy module a KeyboardInterrupt raised while Blender runs Python callbacks (a Cycles
render, loading the startup scripts) is caught and printed by Blender, and the call carries on
(a render then reports FINISHED). One raised while a C extension initialises (``import bpy``,
``import OpenImageIO``) turns into ``ImportError: initialization failed`` or worse. So a Ctrl-C
would be lost, print a Blender traceback, or crash. :func:`defer_sigint` notes the signal
instead and raises KeyboardInterrupt once the call has returned, where the caller's clean-up
(atomic folders, scene restore, temporary render folders) handles it.

:func:`interrupting_signals` makes SIGTERM and SIGHUP raise KeyboardInterrupt as Ctrl-C does,
so a run stopped by ``kill``, a closed terminal or a batch scheduler cleans up the same way.

:func:`interruption_point` is the test hook: with ``SCANLAB_TEST_INTERRUPT_AT=STAGE`` the process
sends itself SIGINT (or ``SCANLAB_TEST_INTERRUPT_SIGNAL``) when it reaches the named stage, and
with ``import:MODULE`` when that module starts to import (:func:`arm_import_interruption`), so a
test covers every moment of start-up deterministically instead of by timing.

This module never imports bpy (core); ``addon.signals`` is the same for the Blender side.
"""

import os
import signal
import threading
from contextlib import contextmanager

#: The signals a run treats as "stop now, clean up": Ctrl-C, ``kill``, a closed terminal.
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                     if hasattr(signal, n))

#: Signals received while :func:`interrupting_signals` is active (the last one sets the exit code).
_received = []


def _main_thread():
    return threading.current_thread() is threading.main_thread()


@contextmanager
def defer_sigint():
    """Hold SIGINT, SIGTERM and SIGHUP during the block; raise KeyboardInterrupt after it if one
    arrived (also when the block raised: the interrupt wins, the clean-up is the same)."""
    hit = []
    prev = {}
    if _main_thread():
        for sig in STOP_SIGNALS:
            current = signal.getsignal(sig)
            if callable(current):  # not when ignored or handled outside Python
                prev[sig] = current
                signal.signal(sig, lambda signum, frame: hit.append(signum))
    try:
        yield
    finally:
        for sig, handler in prev.items():
            signal.signal(sig, handler)
        if hit:
            _received.append(signal.Signals(hit[-1]))
            raise KeyboardInterrupt("interrupted while Blender was busy")


def _raise_interrupt(signum, frame):
    _received.append(signal.Signals(signum))
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextmanager
def interrupting_signals():
    """SIGINT, SIGTERM and SIGHUP raise KeyboardInterrupt inside the block (main thread only).

    Yields the list of signals received (``signal.Signals``), newest last."""
    prev = {}
    _received.clear()
    if _main_thread():
        for sig in STOP_SIGNALS:
            current = signal.getsignal(sig)
            if sig == signal.SIGINT and current is not signal.default_int_handler:
                continue  # Ctrl-C ignored or handled by the embedding program: leave it
            if sig != signal.SIGINT and current is not signal.SIG_DFL:
                continue
            prev[sig] = current
            signal.signal(sig, _raise_interrupt)
    try:
        yield _received
    finally:
        for sig, handler in prev.items():
            signal.signal(sig, handler)


@contextmanager
def deferred(stage):
    """``defer_sigint`` around a named start-up stage, with its :func:`interruption_point`
    inside (where a real signal would be held)."""
    with defer_sigint():
        interruption_point(stage)
        yield


def interruption_point(stage):
    """Send this process a stop signal at ``stage`` when ``SCANLAB_TEST_INTERRUPT_AT`` names it
    (tests). ``SCANLAB_TEST_INTERRUPT_SIGNAL`` picks the signal (``SIGINT``, the default,
    ``SIGTERM`` or ``SIGHUP``).

    Parameters
    ----------
    stage : str
        The stage's name: ``before-blender``, ``blender-import``, ``blender-started``,
        ``output-folder``, ``reset-scene``, ``load-object``, ``render``, ``result-saved``,
        ``save-blend``.
    """
    if os.environ.get("SCANLAB_TEST_INTERRUPT_AT") == stage:
        _send_test_signal()


def _send_test_signal():
    name = os.environ.get("SCANLAB_TEST_INTERRUPT_SIGNAL", "SIGINT")
    sig = getattr(signal, name, None)
    if sig not in STOP_SIGNALS:
        sig = signal.SIGINT
    os.kill(os.getpid(), sig)


class _InterruptOnImport:
    """A ``sys.meta_path`` finder that sends the test signal when the module ``name`` starts to
    import (it finds nothing itself: the import goes on as usual, with the signal pending)."""

    def __init__(self, name):
        self.name = name
        self.fired = False

    def find_spec(self, fullname, path=None, target=None):
        if not self.fired and fullname == self.name:
            self.fired = True
            _send_test_signal()
        return None


def arm_import_interruption():
    """With ``SCANLAB_TEST_INTERRUPT_AT=import:MODULE``, send the test signal when ``MODULE``
    starts to import: a signal arriving *inside* a C extension's initialisation (``import
    bpy`` runs Blender's start-up scripts, each one an import), at a moment a test chooses."""
    import sys
    at = os.environ.get("SCANLAB_TEST_INTERRUPT_AT", "")
    if at.startswith("import:") and at[7:] not in sys.modules:
        if not any(isinstance(f, _InterruptOnImport) for f in sys.meta_path):
            sys.meta_path.insert(0, _InterruptOnImport(at[7:]))
