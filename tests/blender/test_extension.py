"""The extension: manifest validates, the zip builds, installs into a temporary repository,
enables as bl_ext.<repo>.scanlab, and registers / unregisters twice with nothing left over."""

import ast
import os
import re
import subprocess
import sys
import zipfile

import pytest

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BLENDER_EXT = os.path.join(bpy.utils.system_resource("SCRIPTS"), "addons_core", "bl_pkg", "cli",
                           "blender_ext.py")


def _names():
    return (sorted(n for n in dir(bpy.types) if n.upper().startswith("SCANLAB")),
            sorted(dir(bpy.ops.scanlab)), hasattr(bpy.types.Scene, "scanlab"))


def _ext(*args):
    return subprocess.run([sys.executable, BLENDER_EXT, *args], capture_output=True, text=True,
                          timeout=120)


def test_manifest_validates():
    res = _ext("validate", ROOT)
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    res = _ext("build", "--source-dir", ROOT, "--output-dir", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    zips = [p for p in os.listdir(out) if p.endswith(".zip")]
    assert zips == ["scanlab-0.1.0.zip"]
    return str(out / zips[0])


def _module_name(path):
    parts = path[:-3].split("/")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _literal_strings(node, constants):
    """The strings of a literal tuple or list, or of a module constant naming one."""
    if isinstance(node, ast.Name):
        return constants.get(node.id)
    if isinstance(node, (ast.Tuple, ast.List)) and all(
            isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
        return [e.value for e in node.elts]
    return None


def _imports(path, module, modules):
    """Modules of the package that ``path`` imports anywhere in it (also inside functions):
    relative imports, and ``importlib.import_module(f"{__name__}.{x}")`` with ``x`` a loop over
    a literal tuple (all sub-modules of the package when ``x`` is not known)."""
    tree = ast.parse(open(os.path.join(ROOT, path), encoding="utf-8").read())
    package = module if path.endswith("__init__.py") else module.rpartition(".")[0]
    constants = {t.id: v for n in tree.body if isinstance(n, ast.Assign)
                 for t in n.targets if isinstance(t, ast.Name)
                 for v in [_literal_strings(n.value, {})] if v}
    loops = {n.target.id: _literal_strings(n.iter, constants) for n in ast.walk(tree)
             if isinstance(n, ast.For) and isinstance(n.target, ast.Name)}
    found = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom) and n.level:
            base = package.split(".") if package else []
            base = base[:len(base) - n.level + 1]
            target = ".".join(base + ([n.module] if n.module else []))
            found.add(target)
            found |= {f"{target}.{a.name}".strip(".") for a in n.names}
        elif (isinstance(n, ast.Call) and getattr(n.func, "attr", "") == "import_module"
              and n.args and isinstance(n.args[0], ast.JoinedStr)):
            head, *rest = n.args[0].values
            assert isinstance(head, ast.FormattedValue) and head.value.id in (
                "__name__", "__package__"), f"{path}: import_module of an unknown name"
            base = module if head.value.id == "__name__" else package
            tail = "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in rest)
            names = [loops.get(v.value.id) for v in rest if isinstance(v, ast.FormattedValue)]
            if names and names[0]:
                found |= {base + tail.format(x) for x in names[0]}
            elif names:
                found |= {m for m in modules if m.startswith(base + ".")
                          and "." not in m[len(base) + 1:]}
            else:
                found.add(base + tail)
    return {m for m in found if m in modules}


def _reachable(modules):
    """Modules reached from the extension's ``__init__`` (``register()`` and the ``scanlab``
    Python API) through imports; a module's packages are imported with it."""
    seen, todo = set(), [""]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".") if m else []
        todo += [".".join(parts[:i]) for i in range(len(parts))]
        todo += _imports(modules[m], m, modules)
    return seen


#: Shipped modules that nothing shipped imports yet, with the reason they ship anyway.
_NOT_YET_IMPORTED = {
    "core.stereo.evaluate": "Middlebury scores (bad pixel rate), read by the tests; to be the one "
                            "error image of the command line's evaluate and the report",
}


def test_zip_contents(package):
    """The zip holds what the extension runs and nothing else: the manifest, Python modules the
    extension imports from its entry points, and the add-rig presets."""
    names = [n for n in zipfile.ZipFile(package).namelist() if not n.endswith("/")]
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert any(n.startswith("addon/rigs/stereo.py") for n in names)
    assert any(n.startswith("core/capture.py") for n in names)
    for bad in (".venv/", ".git", "tests/", "bench/", "tools/", "docs/", ".cache/",
                "__pycache__/", "out/", "jobs/batch/", "jobs/cli.py", "jobs/demo.py"):
        assert not any(n.startswith(bad) or f"/{bad}" in n for n in names), bad
    others = [n for n in names if not n.endswith(".py") and n != "blender_manifest.toml"]
    assert others == [], f"files the extension does not run: {others}"
    presets = [n for n in names if n.startswith("assets/")]
    assert presets and all(n.startswith("assets/presets/add_rig/") for n in presets), presets
    modules = {_module_name(n): n for n in names if n.endswith(".py") and n not in presets}
    reached = _reachable(modules)
    unused = sorted(set(modules) - reached - set(_NOT_YET_IMPORTED))
    assert unused == [], (f"shipped but never imported by the extension: {unused}; exclude "
                          "them in blender_manifest.toml [build] or move them out")
    # the command line, the demo and batch run outside Blender (pip install scanlab): nothing
    # that ships imports them
    assert {"jobs.cli", "jobs.demo", "jobs.batch"}.isdisjoint(reached)


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    prefs = bpy.context.preferences
    prefs.use_preferences_save = False  # never write the user's preferences from a test
    directory = str(tmp_path_factory.mktemp("extensions"))
    before = {r.module for r in prefs.extensions.repos}
    assert bpy.ops.preferences.extension_repo_add(
        name="scanlab_test", type="LOCAL", use_custom_directory=True,
        custom_directory=directory) == {"FINISHED"}
    new = [r for r in prefs.extensions.repos if r.module not in before]
    assert len(new) == 1
    yield new[0].module
    index = [r.module for r in prefs.extensions.repos].index(new[0].module)
    bpy.ops.preferences.extension_repo_remove(index=index, remove_files=True)


def test_install_enable_register_twice(package, repo):
    import addon_utils
    assert _names() == ([], [], False), "the development package is still registered"
    assert bpy.ops.extensions.package_install_files(
        filepath=package, repo=repo, enable_on_install=False) == {"FINISHED"}
    module = f"bl_ext.{repo}.scanlab"
    for _ in range(2):
        mod = addon_utils.enable(module, default_set=True, handle_error=None)
        assert mod is not None and mod.__name__ == module
        directory = next(r.directory for r in bpy.context.preferences.extensions.repos
                         if r.module == repo)
        assert mod.__file__.startswith(directory)
        types, ops, scene_prop = _names()
        assert {"SCANLAB_OT_add_rig", "SCANLAB_OT_capture", "SCANLAB_OT_reconstruct",
                "SCANLAB_OT_import_result", "SCANLAB_PT_main"} <= set(types)
        assert scene_prop and "add_rig" in ops
        # the installed copy works: its relative imports reach its own core
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        bpy.ops.mesh.primitive_cube_add()
        assert bpy.ops.scanlab.add_rig(kind="stereo") == {"FINISHED"}
        assert any(o.get("scanlab_rig") == "stereo" for o in bpy.data.objects)
        assert "scanlab" not in sys.modules or \
            sys.modules["scanlab"].__file__ != mod.__file__
        addon_utils.disable(module, default_set=True)
        assert _names() == ([], [], False)


# Run in a fresh process: Blender with the zip installed and enabled as an extension, then the
# README's operator script as `blender --background --python scan_it_ops.py -- OUT` runs it.
_RUN_AS_EXTENSION = r'''
import runpy, sys
import bpy
import addon_utils
zip_path, directory, script, out = sys.argv[1:5]
bpy.context.preferences.use_preferences_save = False
bpy.ops.preferences.extension_repo_add(name="scanlab_script", type="LOCAL",
                                       use_custom_directory=True, custom_directory=directory)
repo = next(r.module for r in bpy.context.preferences.extensions.repos
            if r.directory == directory)
bpy.ops.extensions.package_install_files(filepath=zip_path, repo=repo, enable_on_install=False)
addon_utils.enable(f"bl_ext.{repo}.scanlab", default_set=True, handle_error=None)
sys.argv = ["blender", "--background", "--python", script, "--", out]
runpy.run_path(script, run_name="__main__")
assert "scanlab" not in sys.modules, "the script used the development package"
print("ran as", f"bl_ext.{repo}.scanlab")
'''


def test_readme_operator_script_in_the_installed_extension(package, tmp_path):
    from .test_readme_script import check_ops_script_output, readme_script, small
    script = tmp_path / "scan_it_ops.py"
    script.write_text(small(readme_script("scan_it_ops.py")))
    runner = tmp_path / "run_as_extension.py"
    runner.write_text(_RUN_AS_EXTENSION)
    (tmp_path / "repo").mkdir()
    res = subprocess.run([sys.executable, str(runner), package, str(tmp_path / "repo"),
                          str(script), str(tmp_path / "out")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-1500:] + res.stderr[-2000:]
    assert re.search(r"^ran as bl_ext\.\w+\.scanlab$", res.stdout, re.M), res.stdout[-500:]
    check_ops_script_output(tmp_path / "out", res.stdout)
