"""Signal handling around blocking Blender calls: see :mod:`scanlab.core.signals` (bpy-free, so
the atomic writers in ``core`` share it)."""

from ..core.signals import (STOP_SIGNALS, defer_sigint, deferred, interrupting_signals,  # noqa: F401
                            interruption_point)
