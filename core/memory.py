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


#: Working memory per pixel of a run's largest image besides the images themselves, for
#: methods without a figure of their own (rectified copies, grey and gradient images, per-pixel
#: costs, the result and its masks): 16 float32 arrays.
RUN_BYTES_PER_PIXEL = 64

#: What every run allocates whatever its size (numba's thread workspaces, allocator arenas):
#: measured 3.6-7.3 MB above the post-import baseline on the smallest stereo runs. A run that
#: compiles its numba kernels (the first after an install) needs ~15 MB more, not counted.
RUN_FIXED_BYTES = 8 * 1024 ** 2


def check_run(what, image_shapes, channels=3, work=None, hint="use smaller images"):
    """Refuse a run whose estimated peak memory exceeds the limit, before any work starts.

    The estimate is an upper bound on the run's peak above its baseline: the images (float32)
    plus the method's working memory (``work``; default :data:`RUN_BYTES_PER_PIXEL` per pixel
    of the largest image) plus :data:`RUN_FIXED_BYTES`.

    Parameters
    ----------
    what : str
        The run, for the message ("ssd on capture cap/").
    image_shapes : iterable of (H, W)
        Every image the run reads (all frames), in pixels.
    channels : int
        Channels per image as decoded (float32).
    work : list of (str, int), optional
        The method's working memory as (what, bytes) parts, e.g. ``[("cost volume
        (480, 640, 64)", 157286400), ("per-pixel arrays", 19660800)]``.
    hint : str
        How to reduce the estimate (shown in the message).

    Returns
    -------
    int
        The estimate in bytes.
    """
    shapes = [(int(h), int(w)) for h, w in image_shapes]
    images = sum(h * w for h, w in shapes) * int(channels) * 4
    if work is None:
        work = [("working arrays",
                 max((h * w for h, w in shapes), default=0) * RUN_BYTES_PER_PIXEL)]
    parts = [(f"{len(shapes)} image(s)", images)] + [(n, int(b)) for n, b in work]
    parts.append(("fixed", RUN_FIXED_BYTES))
    need, limit = sum(b for _, b in parts), limit_bytes()
    if need > limit:
        detail = ", ".join(f"{n} {_megabytes(b)}" for n, b in parts)
        raise MemoryLimitError(
            f"{what} needs up to {_megabytes(need)} ({detail}), over the limit of "
            f"{_megabytes(limit)}; {hint} (or raise SCANLAB_MEMORY_LIMIT_MB)")
    return need


def _megabytes(nbytes):
    """'12 MB', '0.25 MB' or '3 KB': a size readable at every scale."""
    mb = nbytes / 1024 ** 2
    if mb >= 10:
        return f"{mb:.0f} MB"
    if mb >= 0.01:
        return f"{mb:.2f} MB"
    return f"{nbytes / 1024:.1f} KB"
