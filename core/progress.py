"""Progress and cancellation for long work.

A method takes two optional callables: ``progress(fraction, message)`` with ``fraction`` in
[0, 1], and ``cancelled() -> bool``. These helpers make both optional and let a method hand
a sub-range of its progress to a step it calls.
"""

from .errors import CancelledError


def report(progress, fraction, message=""):
    """Call ``progress(fraction, message)`` if a callback was given (fraction clipped to [0, 1])."""
    if progress is not None:
        progress(min(1.0, max(0.0, float(fraction))), message)


def check_cancelled(cancelled):
    """Raise :class:`CancelledError` if ``cancelled()`` says so."""
    if cancelled is not None and cancelled():
        raise CancelledError("cancelled by the user")


def subrange(progress, start, end):
    """A progress callback mapping [0, 1] of a step onto [start, end] of its caller's progress."""
    if progress is None:
        return None

    def sub(fraction, message=""):
        progress(start + (end - start) * min(1.0, max(0.0, float(fraction))), message)

    return sub
