"""Signal handling around blocking Blender calls: see :mod:`scanlab.core.signals` (bpy-free, so
the atomic writers in ``core`` share it)."""

from ..core.signals import (STOP_SIGNALS, arm_import_interruption, defer_sigint,  # noqa: F401
                            deferred, interrupting_signals, interruption_point)
