"""tests/compat/matrix.py without Blender: what it counts as render log, the scripts it runs,
the interpreters it finds. (The matrix itself: make test-compat.)"""

import importlib.util
import pathlib
import subprocess

import pytest

_spec = importlib.util.spec_from_file_location(
    "compat_matrix", pathlib.Path(__file__).with_name("matrix.py"))
matrix = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(matrix)

#: What 4.5.18 and 5.2.4 print for one render, and lines of ScanLab's own that must not count.
LOG_4_5 = ("Fra:1 Mem:12.00M (Peak 12.00M) | Time:00:00.04 | Mem:0.00M, Peak:0.00M | Scene, "
           "ViewLayer | Synchronizing object | Suzanne\nSaved: '/tmp/x/frame0000.exr'\n"
           " Time: 00:00.38 (Saving: 00:00.00)\n")
LOG_5_2 = "00:08.428  render           | Saved: '/tmp/x/frame0000.exr'\n"
OURS = ("Info: capture written to /tmp/x/capture\n"
        "gray_code result {\"surface\": {\"within_1pct\": 0.99}}\n"
        "Info: Saved as \"scene.blend\"\n")


def test_render_log_lines_of_both_versions_are_counted_and_ours_are_not():
    assert len(matrix.RENDER_LOG.findall(LOG_4_5)) == 3
    assert len(matrix.RENDER_LOG.findall(LOG_5_2)) == 1
    assert matrix.RENDER_LOG.findall(OURS) == []


def test_operator_scripts_are_the_readmes_with_each_rig_and_method(tmp_path):
    args = matrix.operator_scripts(tmp_path)
    assert len(args) == len(matrix.SCRIPTS)
    for arg, (name, kind, method, minimum) in zip(args, matrix.SCRIPTS):
        path, least = arg.rsplit("=", 1)
        assert pathlib.Path(path).name == name and float(least) == minimum
        text = pathlib.Path(path).read_text()
        assert f'kind="{kind}"' in text and f'method="{method}"' in text
        assert "resolution_x=96 resolution_y=72" in text
        compile(text, path, "exec")


@pytest.mark.parametrize("version", sorted({py for py, _ in matrix.MATRIX.values()}))
def test_find_python(version):
    path = matrix.find_python(version)
    if path is None:
        pytest.skip(f"no Python {version} on this machine")
    out = subprocess.run([path, "-c", "import sys; print(sys.version_info[:2])"],
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == str(tuple(int(x) for x in version.split(".")))
