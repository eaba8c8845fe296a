"""One version of the support matrix, run by the Python of a venv that has only that ``bpy``.

    python in_blender.py [--plain PLAIN_ZIP] ZIP WORK SCRIPT=MIN_WITHIN_1PCT...

As a new user would: the plain zip (if given) enabled first, which must say in one line on
stderr which package is missing and register nothing else; then the self-contained zip
installed through Blender's extension system (``extension_repo_add``,
``package_install_files``, ``addon_utils.enable``), every rig kind added and captured at 32x24
with the least of each count (frames, views, lights...), each operator SCRIPT
run as ``blender --background --python SCRIPT -- OUT`` runs it (``OUT`` =
``WORK/out/<script stem>``), at least MIN of its points within 1 % of the bounding-box
diagonal, its reconstruction read back with ``scanlab.import_result``, then a clean
unregister. Prints one line ``COMPAT_RESULT {json}``
(steps with their time and outcome) and exits 1 when a step failed. Blender's user folders go
to ``WORK/user`` (``BLENDER_USER_RESOURCES``, set by ``matrix.py``), never the user's own.
"""

import argparse
import contextlib
import glob
import importlib
import importlib.util
import json
import os
import runpy
import sys
import tempfile
import time
import traceback

import bpy
import addon_utils  # noqa: E402 - only importable once bpy is

#: What the zip must provide: not in this Python before the install.
BUNDLED = ("numba", "cv2", "skimage", "xatlas", "scipy")


def _names():
    return (sorted(n for n in dir(bpy.types) if n.upper().startswith("SCANLAB")),
            sorted(dir(bpy.ops.scanlab)), hasattr(bpy.types.Scene, "scanlab"))


class Steps:
    """Runs named steps, records seconds and outcome; a failed step stops the run."""

    def __init__(self):
        self.steps = []

    def run(self, name, fn, *args):
        t0 = time.perf_counter()
        try:
            detail = fn(*args)
        except BaseException as err:  # noqa: BLE001 - recorded, then the run stops
            self.steps.append({"step": name, "ok": False, "s": round(time.perf_counter() - t0, 1),
                               "error": f"{type(err).__name__}: {err}",
                               "traceback": traceback.format_exc()[-3000:]})
            raise
        self.steps.append({"step": name, "ok": True, "s": round(time.perf_counter() - t0, 1),
                           **({"detail": detail} if detail is not None else {})})
        return detail


def only_bpy():
    present = [m for m in BUNDLED if importlib.util.find_spec(m) is not None]
    assert not present, f"this Python already has {present}: not a stock Blender"
    return {"blender": bpy.app.version_string, "python": sys.version.split()[0],
            "numpy": importlib.import_module("numpy").__version__}


def add_repo(name, directory):
    prefs = bpy.context.preferences
    prefs.use_preferences_save = False
    os.makedirs(directory, exist_ok=True)
    assert bpy.ops.preferences.extension_repo_add(
        name=name, type="LOCAL", use_custom_directory=True,
        custom_directory=directory) == {"FINISHED"}
    return next(r.module for r in prefs.extensions.repos
                if os.path.realpath(r.directory) == os.path.realpath(directory))


def remove_repo(repo):
    index = [r.module for r in bpy.context.preferences.extensions.repos].index(repo)
    assert bpy.ops.preferences.extension_repo_remove(index=index, remove_files=True) == \
        {"FINISHED"}


@contextlib.contextmanager
def stderr_captured():
    """What reaches file descriptor 2 inside the block (C and Python alike), as a list."""
    lines = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield lines
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines.extend(tmp.read().splitlines())


def plain_zip_names_what_is_missing(zip_path, directory):
    repo = add_repo("plain", directory)
    assert bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo=repo, enable_on_install=False) == {"FINISHED"}
    module = f"bl_ext.{repo}.scanlab"
    with stderr_captured() as err:
        mod = addon_utils.enable(module, default_set=True, handle_error=None)
    assert mod is not None, f"{module} did not enable: {err}"
    ours = [line for line in err if "ScanLab" in line or "Traceback" in line]
    assert len(ours) == 1 and "Traceback" not in ours[0], err
    assert "self-contained" in ours[0] and "numba" in ours[0], ours
    assert _names() == ([], [], False), _names()  # no operator, panel or property
    preferences = sys.modules[f"{module}.addon.preferences"]
    assert preferences.SCANLAB_AP_preferences.is_registered  # showing that line
    remove_repo(repo)  # disables it
    assert not preferences.SCANLAB_AP_preferences.is_registered
    return ours[0]


def install(zip_path, directory):
    repo = add_repo("compat", directory)
    assert bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo=repo, enable_on_install=False) == {"FINISHED"}
    module = f"bl_ext.{repo}.scanlab"
    mod = addon_utils.enable(module, default_set=True, handle_error=None)
    assert mod is not None and mod.__name__ == module, f"{module} did not enable"
    types, ops, scene_prop = _names()
    assert {"SCANLAB_OT_add_rig", "SCANLAB_OT_capture", "SCANLAB_OT_reconstruct",
            "SCANLAB_OT_import_result", "SCANLAB_PT_main"} <= set(types), types
    assert scene_prop and "capture" in ops
    import numba
    local = bpy.utils.user_resource("EXTENSIONS", path=".local")
    assert os.path.realpath(numba.__file__).startswith(os.path.realpath(local)), \
        f"numba from {numba.__file__}, not from the extension's wheels in {local}"
    return {"module": module, "numba": numba.__version__,
            "wheels_site": os.path.dirname(os.path.dirname(numba.__file__))}


def add_every_rig(module):
    registry = importlib.import_module(f"{module}.core.registry")
    kinds = sorted(registry.rigs())
    for kind in kinds:
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.mesh.primitive_monkey_add()
        assert bpy.ops.scanlab.add_rig(kind=kind) == {"FINISHED"}, kind
        assert any(o.get("scanlab_rig") == kind for o in bpy.data.objects), kind
    return kinds


#: Every rig captured at this size; each count (frames, steps, views, lights...) at its least.
TINY = {"resolution_x": 32, "resolution_y": 24, "samples": 1}


def capture_every_rig(module, out):
    """Each rig kind captured at :data:`TINY` with the operator: what differs between versions
    in its lights, materials and render settings shows here, beyond the two scripts."""
    registry = importlib.import_module(f"{module}.core.registry")
    capture = importlib.import_module(f"{module}.core.capture")
    done = {}
    for kind, spec in sorted(registry.rigs().items()):
        settings = dict(TINY)
        for p in spec["params"]:
            if p.type is int and p.name not in settings and p.min is not None:
                settings[p.name] = p.min
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.mesh.primitive_monkey_add()
        text = " ".join(f"{k}={v}" for k, v in settings.items())
        assert bpy.ops.scanlab.add_rig(kind=kind, settings=text) == {"FINISHED"}, kind
        folder = os.path.join(out, kind)
        t0 = time.perf_counter()
        assert bpy.ops.scanlab.capture(directory=folder) == {"FINISHED"}, kind
        cap = capture.Capture.load(folder)
        assert cap.rig == kind, (cap.rig, kind)
        truth = os.listdir(os.path.join(folder, "ground_truth"))
        assert any(n.endswith(".pfm") for n in truth), (kind, truth)
        done[kind] = round(time.perf_counter() - t0, 1)
    return done


def run_script(script, out, minimum):
    sys.argv = ["blender", "--background", "--python", script, "--", out]
    runpy.run_path(script, run_name="__main__")
    result = bpy.data.objects[bpy.context.scene.scanlab.results[-1].object_name]
    metrics = json.loads(result["scanlab_metrics"])
    within = metrics["surface"]["within_1pct"]
    assert within >= minimum, f"{within:.3f} of the points within 1 %, expected >= {minimum}"
    return {"object": result.name, "vertices": len(result.data.vertices),
            "within_1pct": within, "metrics": metrics}


def read_back(out, made):
    """Import the saved reconstruction with the operator; it must match the one in the scene."""
    folders = sorted(glob.glob(os.path.join(out, "result", "*", "")))
    assert len(folders) == 1, folders
    files = sorted(glob.glob(os.path.join(folders[0], "*.ply")))
    assert files, f"no .ply in {folders[0]}: {os.listdir(folders[0])}"
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.scanlab.import_result(filepath=files[0]) == {"FINISHED"}
    obj = bpy.data.objects[bpy.context.scene.scanlab.results[-1].object_name]
    n = len(obj.data.vertices)
    assert n == made["vertices"], f"read back {n} vertices, the scene had {made['vertices']}"
    return {"file": os.path.relpath(files[0], out), "vertices": n}


def unregister(module):
    addon_utils.disable(module, default_set=True)
    left = _names()
    assert left == ([], [], False), f"left registered: {left}"


def main(argv):
    p = argparse.ArgumentParser()
    p.add_argument("--plain")
    p.add_argument("zip")
    p.add_argument("work")
    p.add_argument("scripts", nargs="*", help="SCRIPT=MIN_WITHIN_1PCT")
    args = p.parse_args(argv)
    work = os.path.abspath(args.work)
    steps = Steps()
    ok = True
    try:
        steps.run("only bpy", only_bpy)
        if args.plain:
            steps.run("plain zip: one line", plain_zip_names_what_is_missing,
                      os.path.abspath(args.plain), os.path.join(work, "plain"))
        module = steps.run("install + enable", install, os.path.abspath(args.zip),
                           os.path.join(work, "repo"))["module"]
        steps.run("every rig", add_every_rig, module)
        steps.run("every rig captured", capture_every_rig, module,
                  os.path.join(work, "out", "rigs"))
        for item in args.scripts:
            script, minimum = item.rsplit("=", 1)
            name = os.path.splitext(os.path.basename(script))[0]
            out = os.path.join(work, "out", name)
            made = steps.run(name, run_script, os.path.abspath(script), out, float(minimum))
            steps.run(f"{name} read back", read_back, out, made)
        steps.run("unregister", unregister, module)
    except BaseException:  # noqa: BLE001 - recorded in steps
        ok = False
    sys.stdout.flush()
    print("COMPAT_RESULT " + json.dumps({"ok": ok, "steps": steps.steps}), flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
