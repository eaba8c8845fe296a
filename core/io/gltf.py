"""A check of glTF files before Blender's importer reads them.

Blender 5.0's glTF importer crashes the process (SIGSEGV) on a triangle primitive without
indices that has fewer than 3 vertices, reads a buffer at any absolute path the file names,
and answers a missing buffer file with a long traceback. This module reads only the JSON part
of a ``.gltf`` / ``.glb`` and refuses those cases (one line each), and warns of a missing
texture image (the importer drops it silently); everything else is left to the importer,
which reports its own errors.
"""

import json
import os
import struct
import warnings
from urllib.parse import unquote

from ..errors import FileFormatError, ScanLabWarning

_TRIANGLE_MODES = (4, 5, 6)  # TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN
_MAX_JSON_BYTES = 64 * 1024 * 1024


def _json_part(path):
    try:
        with open(path, "rb") as f:
            head = f.read(20)
            if head[:4] != b"glTF":
                f.seek(0)
                return f.read(_MAX_JSON_BYTES + 1)
            if len(head) < 20 or head[16:20] != b"JSON":
                raise FileFormatError(f"{path}: a .glb must start with its JSON chunk")
            (length,) = struct.unpack("<I", head[12:16])
            if length > _MAX_JSON_BYTES:
                raise FileFormatError(f"{path}: the glTF JSON chunk declares {length} bytes, "
                                      "which is not plausible")
            return f.read(length)
    except OSError as err:
        raise FileFormatError(f"cannot read glTF {path}: {err.strerror}") from None


def check_gltf(path):
    """Refuse a glTF that would crash Blender's importer.

    Parameters
    ----------
    path : str or path
        A ``.gltf`` (JSON) or ``.glb`` (binary) file.

    Raises
    ------
    FileFormatError
        The JSON cannot be parsed, or a triangle primitive without indices has fewer than 3
        vertices (the message names the mesh and the primitive).
    """
    path = os.fspath(path)
    data = _json_part(path)
    if len(data) > _MAX_JSON_BYTES:
        raise FileFormatError(f"{path}: the glTF JSON is larger than 64 MB")
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise FileFormatError(f"{path} is not a glTF file (its JSON does not parse: {err})") \
            from None
    if not isinstance(doc, dict):
        raise FileFormatError(f"{path}: the glTF JSON must be an object")
    _check_uris(path, doc)
    accessors = doc.get("accessors")
    meshes = doc.get("meshes")
    if not isinstance(accessors, list) or not isinstance(meshes, list):
        return  # nothing the importer would build a mesh from; it reports its own errors
    for i, mesh in enumerate(meshes):
        prims = mesh.get("primitives") if isinstance(mesh, dict) else None
        for j, prim in enumerate(prims if isinstance(prims, list) else []):
            if not isinstance(prim, dict) or "indices" in prim or \
                    prim.get("mode", 4) not in _TRIANGLE_MODES:
                continue
            attrs = prim.get("attributes")
            k = attrs.get("POSITION") if isinstance(attrs, dict) else None
            if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k < len(accessors):
                continue
            count = accessors[k].get("count") if isinstance(accessors[k], dict) else None
            if isinstance(count, int) and count < 3:
                raise FileFormatError(
                    f"{path}: meshes[{i}].primitives[{j}] is a triangle primitive with "
                    f"{count} vertices and no indices, which crashes Blender's glTF importer; "
                    "remove it or export the mesh again")


def _external_file(path, uri, where):
    """The file a relative ``uri`` of the glTF at ``path`` names; refuses absolute URIs,
    schemes (``file:``, ``http:``) and ``..`` that leave the file's folder."""
    if not isinstance(uri, str) or not uri:
        raise FileFormatError(f"{path}: {where}.uri must be a non-empty string")
    name = unquote(uri)
    if os.path.isabs(name) or name.startswith(("/", "\\")) or ":" in name.split("/")[0]:
        raise FileFormatError(f"{path}: {where}.uri {uri!r:.80} is absolute; a glTF may only "
                              "name files beside it (relative URIs) or embed data: URIs")
    folder = os.path.dirname(os.path.abspath(path))
    full = os.path.normpath(os.path.join(folder, name))
    if os.path.commonpath([os.path.realpath(folder), os.path.realpath(full)]) != \
            os.path.realpath(folder):
        raise FileFormatError(f"{path}: {where}.uri {uri!r:.80} leads outside the file's "
                              "folder")
    return full


def _check_uris(path, doc):
    """Buffers must be embedded or beside the file and exist; a missing image is a warning."""
    for key, required in (("buffers", True), ("images", False)):
        items = doc.get(key)
        for i, item in enumerate(items if isinstance(items, list) else []):
            if not isinstance(item, dict) or "uri" not in item:
                continue  # the .glb's own buffer, or an image in a buffer view
            uri = item["uri"]
            if isinstance(uri, str) and uri.startswith("data:"):
                continue
            full = _external_file(path, uri, f"{key}[{i}]")
            if os.path.isfile(full):
                continue
            if required:
                raise FileFormatError(f"{path}: {key}[{i}] names {full}, which does not exist")
            warnings.warn(f"{path}: texture image {full} does not exist; the object is "
                          "imported without it", ScanLabWarning, stacklevel=3)
