"""tools/extension_wheels.py: the bundled zip's dependency list and manifest.

The download and the install into a stock Blender's Python are checked by make test-compat
(tests/compat/matrix.py); here: what is pinned, wheel names, and a manifest Blender validates.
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


def test_the_pinned_packages_are_what_the_extension_imports_at_the_installed_versions():
    versions = extension_wheels.root_versions()
    assert sorted(versions) == ["numba", "opencv-python-headless", "scikit-image", "scipy",
                                "xatlas"]
    assert "numpy" in extension_wheels.PROVIDED_BY_BLENDER
    import numba
    assert versions["numba"] == numba.__version__
    import scanlab
    assert {extension_wheels._key(d) for _, d in scanlab.DEPENDENCIES} == set(versions)


def test_wheel_names():
    assert extension_wheels.wheel_name_version(
        "scikit_image-0.26.0-cp313-cp313-win_amd64.whl") == ("scikit-image", "0.26.0")
    assert extension_wheels.is_pure("networkx-3.6.1-py3-none-any.whl")
    assert not extension_wheels.is_pure("numba-0.68.1-cp311-cp311-macosx_11_0_arm64.whl")


def test_manifest_with_wheels_validates(tmp_path):
    shutil.copy(f"{ROOT}/blender_manifest.toml", tmp_path / "blender_manifest.toml")
    shutil.copy(f"{ROOT}/__init__.py", tmp_path / "__init__.py")
    (tmp_path / "wheels").mkdir()
    names = ["numba-0.68.1-cp311-cp311-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
             "numba-0.68.1-cp313-cp313-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
             "numba-0.68.1-cp313-cp313-win_amd64.whl",
             "xatlas-0.0.11-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl"]
    for name in names:
        (tmp_path / "wheels" / name).write_bytes(b"")
    extension_wheels.write_manifest(tmp_path, names, ["linux-x64", "windows-x64"])
    text = (tmp_path / "blender_manifest.toml").read_text()
    assert 'platforms = ["linux-x64", "windows-x64"]' in text
    assert all(f'"./wheels/{name}"' in text for name in names)
    assert text.index("wheels = [") < text.index("[permissions]")
    res = subprocess.run([sys.executable, BLENDER_EXT, "validate", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
