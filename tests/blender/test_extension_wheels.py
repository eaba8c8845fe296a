"""tools/extension_wheels.py: the bundled zip's dependency list and manifest.

The download and the install into a Python without numba were checked by hand (README, In
Blender); here: the closure of what the extension imports, and a manifest Blender validates.
"""

import importlib.util
import os
import shutil
import subprocess
import sys

from .test_extension import BLENDER_EXT, ROOT

_spec = importlib.util.spec_from_file_location(
    "extension_wheels", os.path.join(ROOT, "tools", "extension_wheels.py"))
extension_wheels = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(extension_wheels)


def test_runtime_closure_has_the_compiled_dependencies_but_not_numpy():
    versions = extension_wheels.runtime_closure()
    for name in ("numba", "llvmlite", "opencv-python-headless", "scikit-image", "scipy",
                 "xatlas"):
        assert name in versions, name
    assert "numpy" not in versions and "bpy" not in versions
    import numba
    assert versions["numba"] == numba.__version__


def test_manifest_with_wheels_validates(tmp_path):
    shutil.copy(f"{ROOT}/blender_manifest.toml", tmp_path / "blender_manifest.toml")
    shutil.copy(f"{ROOT}/__init__.py", tmp_path / "__init__.py")
    (tmp_path / "wheels").mkdir()
    names = ["numba-0.68.1-cp311-cp311-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
             "xatlas-0.0.11-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl"]
    for name in names:
        (tmp_path / "wheels" / name).write_bytes(b"")
    extension_wheels.write_manifest(tmp_path, names, "linux-x64")
    text = (tmp_path / "blender_manifest.toml").read_text()
    assert 'platforms = ["linux-x64"]' in text and f'"./wheels/{names[0]}"' in text
    assert text.index("wheels = [") < text.index("[permissions]")
    res = subprocess.run([sys.executable, BLENDER_EXT, "validate", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
