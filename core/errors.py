"""The errors ScanLab raises for things a user can fix.

Every message says what was wrong and what to do. Operators turn a :class:`ScanLabError` into
``self.report({'ERROR'}, str(err))``; the command line prints it as one line and exits non-zero.
"""


class ScanLabError(Exception):
    """Base class: a user-facing error whose message names the input, the field and the fix."""


class InputError(ScanLabError):
    """An argument or image is not usable (wrong shape, type, range, or degenerate content)."""


class CaptureError(ScanLabError):
    """A capture folder or ``capture.json`` is missing, malformed, or unsafe."""


class FileFormatError(ScanLabError):
    """A PFM / PLY / image / calibration file cannot be read."""


class MemoryLimitError(ScanLabError):
    """A volume (cost volume, voxel grid, TSDF) would need more memory than the configured limit."""


class OutputError(ScanLabError, OSError):
    """An output cannot be written: it would replace an input or a protected folder, or the file
    system refused it (full, read-only, name too long, a file where a folder is expected)."""


class CancelledError(ScanLabError):
    """The user cancelled long work (Esc in Blender, Ctrl-C on the command line)."""


class RegistryError(ScanLabError):
    """An unknown method, rig or parameter, or a method that does not fit the rig."""


class ScanLabWarning(UserWarning):
    """Degraded but usable input (vertices dropped, a texture missing): the run goes on; the
    command line prints it as one line ``scanlab: warning: ...``."""
