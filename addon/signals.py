"""Ctrl-C around blocking Blender calls.

In the bpy module a KeyboardInterrupt raised while Blender runs Python callbacks (a Cycles
render, loading the startup scripts) is caught and printed by Blender, and the call carries on
(a render then reports FINISHED). So a Ctrl-C would be lost, or print a Blender traceback.
:func:`defer_sigint` notes the signal instead and raises KeyboardInterrupt once the call has
returned, where the caller's clean-up (atomic folders, scene restore) handles it.
"""

import signal
import threading
from contextlib import contextmanager


@contextmanager
def defer_sigint():
    """Hold SIGINT during the block; raise KeyboardInterrupt after it if one arrived."""
    hit = []
    prev = None
    if threading.current_thread() is threading.main_thread():
        current = signal.getsignal(signal.SIGINT)
        if callable(current):  # not when Ctrl-C is ignored or handled outside Python
            prev = current
            signal.signal(signal.SIGINT, lambda signum, frame: hit.append(signum))
    try:
        yield
    finally:
        if prev is not None:
            signal.signal(signal.SIGINT, prev)
    if hit:
        raise KeyboardInterrupt("interrupted while Blender was busy")
