"""The plan of a batch: reading and checking the TOML file, the run folder names and the
content hashes that say whether an output is up to date (see :mod:`scanlab.jobs.batch`)."""

import glob
import hashlib
import itertools
import json
import os
import re

from ...core import registry
from ...core.errors import InputError, ScanLabError

#: Version of the hashed inputs and of ``batch.json``; a change invalidates old outputs.
FORMAT = 1
META_FILE = "batch.json"
_OBJECT_KEYS = {"path", "name", "object", "label"}
_RIG_KEYS = {"kind", "label", "resolution", "samples"}
_METHOD_KEYS = {"name", "grid", "label", "rigs"}
_MESH_EXTS = (".obj", ".ply", ".stl", ".glb", ".gltf", ".blend")
#: Most runs a plan may expand to (objects x rigs x method grids) unless ``max_runs`` says
#: otherwise (``scanlab batch --max-runs N``): a grid typed wrong should not become days of
#: renders or gigabytes of task lists. Captures count against it too.
DEFAULT_MAX_RUNS = 1000


def _safe_label(text):
    """A folder name: letters, digits and ``._=+-``; anything else becomes ``_``."""
    label = re.sub(r"[^A-Za-z0-9._=+\-]", "_", str(text)).strip("._") or "_"
    return label


def format_value(v):
    """A parameter value as folder names and the summary spell it (``true``, ``0.5``, ``9``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def run_folder_name(method, grid_values):
    """Folder name of one run: ``method`` or ``method__name=value__...`` (grid order).

    Parameters
    ----------
    method : str
        The method's name (or the plan entry's ``label``).
    grid_values : dict
        The grid parameters of this run, in the grid's order (name -> resolved value).
    """
    parts = [method] + [f"{k}={format_value(v)}" for k, v in grid_values.items()]
    return _safe_label("__".join(parts))


def _file_digest(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _hash(doc):
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def _where(path, table, i, entry):
    name = entry.get("label") or entry.get("name") or entry.get("kind") or entry.get("path")
    return f"{path}: [[{table}]] #{i + 1}" + (f" ({name})" if name else "")


def _check_keys(entry, allowed, where, extra_ok=False):
    if not isinstance(entry, dict):
        raise InputError(f"{where} must be a table of keys, got {entry!r}")
    if not extra_ok:
        unknown = sorted(set(entry) - allowed)
        if unknown:
            raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
                             f"{', '.join(sorted(allowed))}")


def _inside(root, path):
    root = os.path.realpath(root)
    return os.path.commonpath([root, os.path.realpath(path)]) == root


def _glob_base(pattern):
    """The folder a glob starts from: its components before the first one with magic."""
    parts = pattern.split(os.sep)
    for i, part in enumerate(parts):
        if glob.has_magic(part):
            return os.sep.join(parts[:i]) or os.sep
    return os.path.dirname(pattern)


def _plan_objects(path, entries, root, max_runs, allow_absolute):
    objects = []
    for i, e in enumerate(entries):
        where = _where(path, "objects", i, e if isinstance(e, dict) else {})
        _check_keys(e, _OBJECT_KEYS, where)
        if ("path" in e) == ("name" in e):
            raise InputError(f"{where}: give exactly one of path = \"FILE or GLOB\" or "
                             "name = \"<built-in asset>\"")
        if "name" in e:
            name = e["name"]
            if not isinstance(name, str) or not name or os.path.splitext(name)[1]:
                raise InputError(f"{where}: name must be a built-in asset name (demo, sphere, "
                                 f"cup, suzanne), got {name!r}; files go in path = ...")
            objects.append({"label": _safe_label(e.get("label", name)), "spec": name,
                            "object_name": None, "digest": f"asset:{name}"})
            continue
        pattern = e["path"]
        if not isinstance(pattern, str) or not pattern or "\0" in pattern:
            raise InputError(f"{where}: path must be a file name or glob string")
        full = os.path.normpath(os.path.join(root, os.path.expanduser(pattern)))
        outside = f"{where}: {pattern!r} leads outside the plan's folder {root}; object " \
                  "paths are relative to it (pass --allow-absolute-paths, " \
                  "allow_absolute=True, to read objects elsewhere)"
        if glob.has_magic(full):
            if not allow_absolute and not _inside(root, _glob_base(full)):
                raise InputError(outside)  # before walking: "/**/*" would read everything
            files, budget = [], max_runs - len(objects)
            for f in glob.iglob(full, recursive=True):
                if os.path.splitext(f)[1].lower() not in _MESH_EXTS:
                    continue
                if not allow_absolute and not _inside(root, f):
                    continue  # a symbolic link out of the folder: not the plan's to read
                files.append(f)
                if len(files) > budget:
                    raise InputError(f"{where}: {pattern!r} matches more than {budget} object "
                                     f"files, over the plan's limit of {max_runs} runs "
                                     "(raise it with --max-runs N)")
            files.sort()
        else:
            if not allow_absolute and not _inside(root, full):
                raise InputError(outside)
            files = [full] if os.path.splitext(full)[1].lower() in _MESH_EXTS else []
        if not files:
            raise InputError(f"{where}: {pattern!r} matches no object file ({', '.join(_MESH_EXTS)}"
                             f") under {root}; paths are relative to the plan's folder")
        if "label" in e and len(files) > 1:
            raise InputError(f"{where}: label applies to one file, but {pattern!r} matches "
                             f"{len(files)}")
        for f in files:
            if not os.path.isfile(f):
                raise InputError(f"{where}: object file {f} does not exist")
            ext = os.path.splitext(f)[1].lower()
            if ext == ".blend" and not e.get("object"):
                raise InputError(f"{where}: {f} is a .blend file: name the object inside it "
                                 "with object = \"NAME\"")
            if ext != ".blend" and e.get("object"):
                raise InputError(f"{where}: object = ... only applies to .blend files")
            stem = os.path.splitext(os.path.basename(f))[0]
            label = e.get("label") or (f"{stem}-{e['object']}" if e.get("object") else stem)
            objects.append({"label": _safe_label(label), "spec": os.path.abspath(f),
                            "object_name": e.get("object"),
                            "digest": f"file:{_file_digest(f)}:{e.get('object') or ''}"})
    _unique([o["label"] for o in objects], path, "objects", [o["spec"] for o in objects])
    return objects


def _plan_rigs(path, entries):
    from ..api import rig_settings
    rigs = []
    for i, e in enumerate(entries):
        where = _where(path, "rigs", i, e if isinstance(e, dict) else {})
        _check_keys(e, _RIG_KEYS, where, extra_ok=True)
        kind = e.get("kind")
        if not isinstance(kind, str):
            raise InputError(f"{where}: give the rig's kind = \"...\" (one of "
                             f"{', '.join(registry.rigs())})")
        settings = {k: v for k, v in e.items() if k not in _RIG_KEYS}
        resolution = e.get("resolution")
        if resolution is not None and (not isinstance(resolution, list) or len(resolution) != 2):
            raise InputError(f"{where}: resolution must be [width, height], got {resolution!r}")
        try:
            values = rig_settings(kind, resolution, e.get("samples"), settings)
        except ScanLabError as err:
            raise InputError(f"{where}: {err}") from None
        rigs.append({"label": _safe_label(e.get("label", kind)), "kind": kind,
                     "settings": values})
    _unique([r["label"] for r in rigs], path, "rigs", [r["kind"] for r in rigs])
    return rigs


def _plan_methods(path, entries, rigs, max_runs, n_objects):
    runs = []  # (rig label, method, folder, given params, resolved values)
    for i, e in enumerate(entries):
        where = _where(path, "methods", i, e if isinstance(e, dict) else {})
        _check_keys(e, _METHOD_KEYS, where, extra_ok=True)
        try:
            m = registry.get(e.get("name"))
        except ScanLabError as err:
            raise InputError(f"{where}: {err}") from None
        grid = e.get("grid", {})
        if not isinstance(grid, dict) or any(not isinstance(v, list) or not v
                                             for v in grid.values()):
            raise InputError(f"{where}: grid must be a table of non-empty lists, e.g. "
                             "grid = { window = [5, 9] }")
        fixed = {k: v for k, v in e.items() if k not in _METHOD_KEYS}
        both = sorted(set(fixed) & set(grid))
        if both:
            raise InputError(f"{where}: {', '.join(both)} is both a fixed parameter and in the "
                             "grid; keep one")
        label = e.get("label", m.name)
        if not isinstance(label, str) or not label:
            raise InputError(f"{where}: label must be a non-empty string, e.g. label = \"ssd-small\"")
        only = e.get("rigs")
        if only is not None and (not isinstance(only, list) or
                                 not all(isinstance(r, str) for r in only)):
            raise InputError(f"{where}: rigs must be a list of rig labels, e.g. rigs = [\"stereo\"]")
        fits = [r for r in rigs if r["kind"] in m.rigs and (only is None or r["label"] in only)]
        if only is not None:
            missing = sorted(set(only) - {r["label"] for r in rigs})
            if missing:
                raise InputError(f"{where}: rigs {', '.join(missing)} are not in the plan; its "
                                 f"rigs are {', '.join(r['label'] for r in rigs)}")
        if not fits:
            raise InputError(f"{where}: method {m.name} fits none of the plan's rigs "
                             f"({', '.join(r['kind'] for r in rigs) or 'none'}); it works with "
                             f"rig {', '.join(m.rigs)}")
        keys = list(grid)
        size = len(fits) * n_objects
        for k in keys:
            size *= len(grid[k])
        total = len(runs) * n_objects + size
        if total > max_runs:  # counted before the grid is expanded
            raise InputError(f"{where}: the plan expands to {total} runs or more ({n_objects} "
                             f"object(s) x {len(fits)} rig(s) x grid "
                             f"{' x '.join(str(len(grid[k])) for k in keys) or '1'} here), over "
                             f"its limit of {max_runs}; shrink the grid or raise the limit "
                             "with --max-runs N (max_runs=N)")
        for combo in itertools.product(*(grid[k] for k in keys)):
            given = dict(fixed, **dict(zip(keys, combo)))
            try:
                values = m.resolve(given)
            except ScanLabError as err:
                raise InputError(f"{where}: {err}") from None
            folder = run_folder_name(label, {k: values[k] for k in keys})
            if folder == "capture":  # beside the run folders: a run must not replace it
                raise InputError(f"{where}: the run folder would be named 'capture', the "
                                 "folder of the capture itself; give another label")
            for r in fits:
                runs.append({"rig": r["label"], "method": m.name, "folder": folder,
                             "parameters": given, "values": values})
    for r in rigs:
        _unique([x["folder"] for x in runs if x["rig"] == r["label"]], path, "methods",
                [x["method"] for x in runs if x["rig"] == r["label"]])
    return runs


def _unique(labels, path, table, what, hint='give one of them a label = "..."'):
    seen = {}
    for label, w in zip(labels, what):
        if label in seen:
            raise InputError(f"{path}: [[{table}]]: two entries would write to the folder "
                             f"{label!r} ({seen[label]} and {w}); "
                             f"{hint}")
        seen[label] = w


def load_plan(path, max_runs=DEFAULT_MAX_RUNS, allow_absolute=False):
    """Read and check a plan file; nothing is rendered.

    Parameters
    ----------
    path : str
        A TOML file with ``[[objects]]``, ``[[rigs]]`` and ``[[methods]]`` tables (see the
        module docstring). Relative object paths are relative to the plan's folder.
    max_runs : int
        Most runs (and captures) the plan may expand to (:data:`DEFAULT_MAX_RUNS`).
    allow_absolute : bool
        Object paths and globs may lead outside the plan's folder (absolute paths, ``..``,
        symbolic links); otherwise they are refused (globs before any folder is walked).

    Returns
    -------
    dict
        ``captures``: list of capture tasks (``object``, ``rig``, ``kind``, ``spec``,
        ``object_name``, ``settings``, ``hash``), ``runs``: list of runs (``object``, ``rig``,
        ``method``, ``folder``, ``parameters``, ``values``, ``capture`` (its capture's index),
        ``hash``).

    Raises
    ------
    InputError
        An unreadable plan, an unknown key, rig, method or parameter, a glob matching nothing, a
        method that fits no rig of the plan, two entries writing to the same folder.
    """
    import tomllib
    if isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 1:
        raise InputError(f"the plan's maximum number of runs must be a positive integer, got "
                         f"{max_runs!r}")
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except OSError as err:
        raise InputError(f"cannot read plan {path}: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"plan {path} is not valid TOML: {err}") from None
    except UnicodeDecodeError as err:
        raise InputError(f"plan {path} is not UTF-8 text (byte {err.start}); save it as "
                         "UTF-8") from None
    unknown = sorted(set(doc) - {"objects", "rigs", "methods"})
    if unknown:
        raise InputError(f"{path}: unknown table(s) {', '.join(unknown)}; a plan has "
                         "[[objects]], [[rigs]] and [[methods]]")
    for table in ("objects", "rigs", "methods"):
        if not isinstance(doc.get(table), list) or not doc[table]:
            raise InputError(f"{path}: the plan needs at least one [[{table}]] entry")
    root = os.path.dirname(os.path.abspath(path))
    objects = _plan_objects(path, doc["objects"], root, max_runs, allow_absolute)
    rigs = _plan_rigs(path, doc["rigs"])
    if len(objects) * len(rigs) > max_runs:
        raise InputError(f"{path}: {len(objects)} object(s) x {len(rigs)} rig(s) are "
                         f"{len(objects) * len(rigs)} captures, over the plan's limit of "
                         f"{max_runs} runs; raise it with --max-runs N")
    method_runs = _plan_methods(path, doc["methods"], rigs, max_runs, len(objects))
    captures, runs = [], []
    for o in objects:
        for r in rigs:
            cap_hash = _hash({"format": FORMAT, "object": o["digest"], "rig": r["kind"],
                              "settings": r["settings"]})
            captures.append({"object": o["label"], "rig": r["label"], "kind": r["kind"],
                             "spec": o["spec"], "object_name": o["object_name"],
                             "settings": r["settings"], "hash": cap_hash})
            for x in method_runs:
                if x["rig"] != r["label"]:
                    continue
                runs.append(dict(x, object=o["label"], capture=len(captures) - 1,
                                 hash=_hash({"format": FORMAT, "capture": cap_hash,
                                             "method": x["method"], "params": x["values"]})))
    return {"path": os.path.abspath(path), "captures": captures, "runs": runs}
