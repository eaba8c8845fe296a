"""Up-front memory estimates, so a method refuses a volume instead of being killed."""

import math
import os

from .errors import MemoryLimitError

#: Default limit for one allocated volume (bytes); ``SCANLAB_MEMORY_LIMIT_MB`` overrides it.
DEFAULT_LIMIT_BYTES = 4 * 1024 ** 3


def limit_bytes():
    """The configured memory limit in bytes (``SCANLAB_MEMORY_LIMIT_MB``, else 4 GB).

    Raises
    ------
    MemoryLimitError
        The variable is set but not a finite positive number of megabytes (``inf``, ``abc``,
        ``0``, ``-5``): a limit that cannot be honoured is refused, not ignored.
    """
    value = os.environ.get("SCANLAB_MEMORY_LIMIT_MB")
    if value is None or not value.strip():
        return DEFAULT_LIMIT_BYTES
    try:
        mb = float(value)
    except ValueError:
        mb = None
    if mb is None or not math.isfinite(mb) or mb <= 0:
        raise MemoryLimitError(f"SCANLAB_MEMORY_LIMIT_MB={value!r} is not a positive number of "
                               "megabytes; set it to e.g. 2048, or unset it for the default "
                               f"({DEFAULT_LIMIT_BYTES // 1024 ** 2} MB)")
    return max(1, int(mb * 1024 ** 2))


def check_allocation(what, shape, itemsize, hint=""):
    """Raise :class:`MemoryLimitError` if an array of ``shape`` x ``itemsize`` bytes is over the limit.

    Parameters
    ----------
    what : str
        What the volume is, for the message ("cost volume", "voxel grid").
    shape : tuple of int
        Shape of the array to allocate.
    itemsize : int
        Bytes per element.
    hint : str
        How to reduce the size (shown in the message).
    """
    n = 1
    for s in shape:
        n *= int(s)
    need = n * int(itemsize)
    limit = limit_bytes()
    if need > limit:
        raise MemoryLimitError(
            f"the {what} {tuple(int(s) for s in shape)} needs {_megabytes(need)}, over the "
            f"limit of {_megabytes(limit)}; {hint or 'reduce its size'} "
            "(or raise SCANLAB_MEMORY_LIMIT_MB)")
    return need


def _megabytes(nbytes):
    """'12 MB', '0.25 MB' or '3 KB': a size readable at every scale."""
    mb = nbytes / 1024 ** 2
    if mb >= 10:
        return f"{mb:.0f} MB"
    if mb >= 0.01:
        return f"{mb:.2f} MB"
    return f"{nbytes / 1024:.1f} KB"
