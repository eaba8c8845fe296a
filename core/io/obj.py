"""A check of Wavefront OBJ files before Blender's importer reads them.

Blender's OBJ importer drops vertices whose coordinates are NaN or infinite without a word
(and the faces using them); the object then silently misses part of its surface. This module
counts such vertex lines and warns.
"""

import os
import re
import warnings

from ..errors import FileFormatError, ScanLabWarning

# a "v" line with a coordinate token nan / inf / infinity (a comment's "info" is not one)
_BAD_VERTEX = re.compile(rb"^[ \t]*v(?:[ \t]+[^ \t\r\n#]+)*?[ \t]+[+-]?(?:nan|inf(?:inity)?)"
                         rb"(?=[ \t\r\n#]|$)", re.IGNORECASE | re.MULTILINE)
_CHUNK = 16 * 1024 ** 2


def count_nonfinite_vertices(path):
    """Number of ``v`` lines of the OBJ at ``path`` holding a NaN or infinite coordinate."""
    count, tail = 0, b""
    try:
        with open(path, "rb") as f:
            while True:
                block = f.read(_CHUNK)
                if not block:
                    break
                data = tail + block
                cut = data.rfind(b"\n") + 1  # whole lines only; the rest goes to the next round
                if cut == 0:
                    tail = data
                    continue
                count += len(_BAD_VERTEX.findall(data, 0, cut))
                tail = data[cut:]
            count += len(_BAD_VERTEX.findall(tail))
    except OSError as err:
        raise FileFormatError(f"cannot read OBJ {path}: {err.strerror}") from None
    return count


def check_obj(path):
    """Warn (:class:`ScanLabWarning`) when the OBJ at ``path`` has NaN / inf vertices, which
    Blender's importer drops together with their faces. Returns their number."""
    path = os.fspath(path)
    n = count_nonfinite_vertices(path)
    if n:
        warnings.warn(f"{path}: {n} vertex line(s) hold NaN or infinite coordinates; Blender's "
                      "importer drops them and the faces that use them", ScanLabWarning,
                      stacklevel=2)
    return n
