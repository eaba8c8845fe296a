"""PLY point clouds and meshes (binary little-endian on write; ASCII and binary on read)."""

import os

import numpy as np

from ..errors import FileFormatError
from .atomic import atomic_write_bytes

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_MAX_ELEMENTS = 1 << 27


def write_ply(path, points, colors=None, normals=None, faces=None, attributes=None):
    """Write a point cloud or triangle mesh as binary PLY, atomically (see :func:`ply_bytes`)."""
    atomic_write_bytes(path, ply_bytes(points, colors, normals, faces, attributes))


def ply_bytes(points, colors=None, normals=None, faces=None, attributes=None):
    """A point cloud or triangle mesh as the bytes of a binary PLY file.

    Parameters
    ----------
    points : (N, 3) float
        Vertex positions (metres, Blender world unless stated).
    colors : (N, 3) float in [0, 1] or uint8, optional
    normals : (N, 3) float, optional
    faces : (M, 3) int, optional
        Triangles as vertex indices.
    attributes : dict of str -> (N,) float, optional
        Extra per-vertex scalars (e.g. ``confidence``), written as float properties.

    Returns
    -------
    bytes
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    n = len(pts)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    cols = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float32).reshape(-1, 3)
        _check_len(nrm, n, "normals")
        for i, k in enumerate(("nx", "ny", "nz")):
            fields.append((k, "<f4"))
            cols[k] = nrm[:, i]
    if colors is not None:
        c = np.asarray(colors)
        if c.dtype != np.uint8:
            c = np.round(np.clip(np.nan_to_num(c.astype(np.float32)), 0, 1) * 255).astype(np.uint8)
        c = c.reshape(-1, 3)
        _check_len(c, n, "colors")
        for i, k in enumerate(("red", "green", "blue")):
            fields.append((k, "u1"))
            cols[k] = c[:, i]
    for name, values in (attributes or {}).items():
        v = np.asarray(values, dtype=np.float32).reshape(-1)
        _check_len(v, n, f"attribute {name}")
        fields.append((name, "<f4"))
        cols[name] = v
    vert = np.empty(n, dtype=fields)
    for k, v in cols.items():
        vert[k] = v
    header = ["ply", "format binary_little_endian 1.0", "comment written by ScanLab",
              f"element vertex {n}"]
    names = {"<f4": "float", "u1": "uchar"}
    header += [f"property {names[t]} {k}" for k, t in fields]
    body = [vert.tobytes()]
    if faces is not None:
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(f) and (f.min() < 0 or f.max() >= n):
            raise FileFormatError("mesh faces index vertices that do not exist")
        header += [f"element face {len(f)}", "property list uchar int vertex_indices"]
        rec = np.empty(len(f), dtype=[("n", "u1"), ("v", "<i4", (3,))])
        rec["n"] = 3
        rec["v"] = f
        body.append(rec.tobytes())
    header.append("end_header")
    return ("\n".join(header) + "\n").encode("ascii") + b"".join(body)


def _check_len(a, n, what):
    if len(a) != n:
        raise FileFormatError(f"{what} has {len(a)} rows for {n} points")


def read_ply_header(path, raw=None):
    """Parse and check a PLY header without reading the data.

    Used before a PLY goes to Blender's own importer, which aborts the process on a header it
    cannot parse (an element count beyond int32, for one).

    Parameters
    ----------
    path : str or path
    raw : bytes, optional
        The file's bytes when already read (otherwise at most the first 1 MB is read).

    Returns
    -------
    fmt : str
        ``"ascii"``, ``"binary_little_endian"`` or ``"binary_big_endian"``.
    elements : list of (name, count, properties)
        ``properties`` as (name, type) or (name, "list", count type, item type).
    body : int
        Offset of the first data byte.

    Raises
    ------
    FileFormatError
        Not a PLY, an unknown format or type, a count above 2^27, no vertex element.
    """
    path = os.fspath(path)
    if raw is None:
        try:
            with open(path, "rb") as fh:
                raw = fh.read(1 << 20)
        except OSError as err:
            raise FileFormatError(f"cannot read PLY {path}: {err.strerror}") from None
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise FileFormatError(f"{path} is not a PLY file (no 'ply' magic or no end_header)")
    nl = raw.find(b"\n", end)
    body = nl + 1 if nl >= 0 else len(raw)
    try:
        lines = raw[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: PLY header is not ASCII") from None
    fmt = None
    elements = []
    for ln in lines[1:]:
        w = ln.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format" and len(w) >= 2:
            fmt = w[1]
        elif w[0] == "element" and len(w) == 3:
            try:
                count = int(w[2])
            except ValueError:
                raise FileFormatError(f"{path}: element count {w[2]!r} is not an integer") from None
            if count < 0 or count > _MAX_ELEMENTS:
                raise FileFormatError(f"{path}: element {w[1]} declares {count} items, "
                                      "which is not plausible")
            elements.append((w[1], count, []))
        elif w[0] == "property" and elements:
            if len(w) == 5 and w[1] == "list":
                if w[2] not in _PLY_TYPES or w[3] not in _PLY_TYPES:
                    raise FileFormatError(f"{path}: unknown PLY list type in {ln!r}")
                elements[-1][2].append((w[4], "list", w[2], w[3]))
            elif len(w) == 3 and w[1] in _PLY_TYPES:
                elements[-1][2].append((w[2], w[1]))
            else:
                raise FileFormatError(f"{path}: cannot parse PLY property line {ln!r}")
        elif w[0] in ("end_header",):
            break
        elif w[0] not in ("property",):
            raise FileFormatError(f"{path}: unexpected PLY header line {ln!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FileFormatError(f"{path}: PLY format {fmt!r} is not ascii or binary")
    if not any(e[0] == "vertex" for e in elements):
        raise FileFormatError(f"{path}: PLY has no vertex element")
    return fmt, elements, body


def read_ply(path):
    """Read a PLY file.

    Returns
    -------
    dict
        ``points`` (N, 3) float64; optionally ``normals`` (N, 3), ``colors`` (N, 3) float in
        [0, 1], ``faces`` (M, 3) int64 (polygons fan-triangulated), and any other vertex
        properties by name.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as err:
        raise FileFormatError(f"cannot read PLY {path}: {err.strerror}") from None
    fmt, elements, start = read_ply_header(path, raw)
    body = raw[start:]
    try:
        data = _read_ascii(elements, body) if fmt == "ascii" else \
            _read_binary(elements, body, "<" if fmt == "binary_little_endian" else ">")
    except FileFormatError as err:
        raise FileFormatError(f"{path}: {err}") from None
    vert = data["vertex"]
    out = {}
    for k in ("x", "y", "z"):
        if k not in vert:
            raise FileFormatError(f"{path}: PLY vertices have no {k!r} property")
    out["points"] = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64)
    if all(k in vert for k in ("nx", "ny", "nz")):
        out["normals"] = np.stack([vert["nx"], vert["ny"], vert["nz"]], axis=1).astype(np.float64)
    if all(k in vert for k in ("red", "green", "blue")):
        c = np.stack([vert["red"], vert["green"], vert["blue"]], axis=1)
        scale = 255.0 if np.issubdtype(c.dtype, np.integer) else 1.0
        out["colors"] = c.astype(np.float64) / scale
    for k, v in vert.items():
        if k not in ("x", "y", "z", "nx", "ny", "nz", "red", "green", "blue"):
            out[k] = v
    if "face" in data:
        polys = data["face"].get("vertex_indices", data["face"].get("vertex_index"))
        if polys is not None:
            tris = [np.stack([p[[0] * (len(p) - 2)], p[1:-1], p[2:]], axis=1)
                    for p in polys if len(p) >= 3] if isinstance(polys, list) else [polys]
            f = np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)
            if len(f) and (f.min() < 0 or f.max() >= len(out["points"])):
                raise FileFormatError(f"{path}: PLY faces index vertices that do not exist")
            out["faces"] = f
    return out


def _read_binary(elements, body, endian):
    data, pos = {}, 0
    for name, count, props in elements:
        if all(len(p) == 2 for p in props):
            dt = np.dtype([(p[0], endian + _PLY_TYPES[p[1]]) for p in props])
            need = dt.itemsize * count
            if len(body) - pos < need:
                raise FileFormatError(f"truncated: element {name} needs {need} bytes")
            rec = np.frombuffer(body, dtype=dt, count=count, offset=pos)
            pos += need
            data[name] = {p[0]: rec[p[0]].copy() for p in props}
            continue
        # a list property: the common fixed-size triangle case is read in one go
        if len(props) == 1 and props[0][1] == "list":
            _, _, ctype, itype = props[0]
            cdt, idt = np.dtype(endian + _PLY_TYPES[ctype]), np.dtype(endian + _PLY_TYPES[itype])
            if count and len(body) - pos >= cdt.itemsize:
                first = int(np.frombuffer(body, cdt, 1, pos)[0])
                dt = np.dtype([("n", cdt), ("v", idt, (max(first, 1),))])
                if first >= 3 and len(body) - pos >= dt.itemsize * count:
                    rec = np.frombuffer(body, dtype=dt, count=count, offset=pos)
                    if np.all(rec["n"] == first):
                        pos += dt.itemsize * count
                        v = rec["v"].astype(np.int64)
                        if first == 3:
                            data[name] = {props[0][0]: v}
                        else:
                            data[name] = {props[0][0]: [row for row in v]}
                        continue
        cols = {p[0]: [] for p in props}
        for _ in range(count):
            for p in props:
                if p[1] == "list":
                    cdt, idt = np.dtype(endian + _PLY_TYPES[p[2]]), np.dtype(endian + _PLY_TYPES[p[3]])
                    if len(body) - pos < cdt.itemsize:
                        raise FileFormatError(f"truncated in element {name}")
                    k = int(np.frombuffer(body, cdt, 1, pos)[0])
                    pos += cdt.itemsize
                    if k < 0 or len(body) - pos < k * idt.itemsize:
                        raise FileFormatError(f"truncated list in element {name}")
                    cols[p[0]].append(np.frombuffer(body, idt, k, pos).astype(np.int64))
                    pos += k * idt.itemsize
                else:
                    dt = np.dtype(endian + _PLY_TYPES[p[1]])
                    if len(body) - pos < dt.itemsize:
                        raise FileFormatError(f"truncated in element {name}")
                    cols[p[0]].append(np.frombuffer(body, dt, 1, pos)[0])
                    pos += dt.itemsize
        data[name] = {k: (v if any(p[0] == k and p[1] == "list" for p in props) else np.array(v))
                      for k, v in cols.items()}
    return data


def _read_ascii(elements, body):
    tokens = body.split()
    data, pos = {}, 0
    for name, count, props in elements:
        cols = {p[0]: [] for p in props}
        for _ in range(count):
            for p in props:
                try:
                    if p[1] == "list":
                        k = int(tokens[pos])
                        if k < 0:
                            raise FileFormatError(f"negative list length in element {name}")
                        cols[p[0]].append(np.array([int(t) for t in tokens[pos + 1:pos + 1 + k]],
                                                   dtype=np.int64))
                        if len(cols[p[0]][-1]) != k:
                            raise IndexError
                        pos += 1 + k
                    else:
                        cols[p[0]].append(float(tokens[pos]))
                        pos += 1
                except IndexError:
                    raise FileFormatError(f"truncated ASCII data in element {name}") from None
                except ValueError:
                    raise FileFormatError(f"non-numeric ASCII value in element {name}") from None
        data[name] = {k: (v if any(p[0] == k and p[1] == "list" for p in props) else
                          np.array(v, dtype=np.float64)) for k, v in cols.items()}
    return data
