"""Up-front memory estimates, so a method refuses a volume instead of being killed."""

import os

from .errors import MemoryLimitError

#: Default limit for one allocated volume (bytes); ``SCANLAB_MEMORY_LIMIT_MB`` overrides it.
DEFAULT_LIMIT_BYTES = 4 * 1024 ** 3


def limit_bytes():
    """The configured per-volume memory limit in bytes."""
    value = os.environ.get("SCANLAB_MEMORY_LIMIT_MB")
    if value:
        try:
            return int(float(value) * 1024 ** 2)
        except ValueError:
            raise MemoryLimitError(
                f"SCANLAB_MEMORY_LIMIT_MB={value!r} is not a number of megabytes") from None
    return DEFAULT_LIMIT_BYTES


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
