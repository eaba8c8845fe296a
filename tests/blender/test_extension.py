"""The extension: manifest validates, the zip builds, installs into a temporary repository,
enables as bl_ext.<repo>.scanlab, and registers / unregisters twice with nothing left over."""

import os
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


def test_zip_contents(package):
    names = zipfile.ZipFile(package).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert any(n.startswith("addon/rigs/stereo.py") for n in names)
    assert any(n.startswith("core/capture.py") for n in names)
    for bad in (".venv/", ".git/", "tests/", "bench/", ".cache/", "__pycache__/", "out/"):
        assert not any(n.startswith(bad) or f"/{bad}" in n for n in names), bad
    assert not any(n.endswith((".zip", ".pyc")) for n in names)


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
