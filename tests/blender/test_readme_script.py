"""The README's headless scripts run as written (plain python with the bpy module; the
operator script also inside the installed extension, see test_extension.py)."""

import json
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def readme_script(name):
    """The README's code block that starts with ``# <name>``."""
    text = (ROOT / "README.md").read_text()
    return re.search(rf"```python\n(# {re.escape(name)}.*?)```", text, re.S).group(1)


def small(script):
    """The script at a test's image size."""
    for big in ("resolution_x=320, resolution_y=240", "resolution_x=320 resolution_y=240"):
        script = script.replace(big, big.replace("320", "96").replace("240", "72"))
    assert "96" in script
    return script


def test_readme_headless_script_runs(tmp_path):
    (tmp_path / "scan_it.py").write_text(small(readme_script("scan_it.py")))
    out = subprocess.run([sys.executable, "scan_it.py"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "out/script/scene.blend").is_file()
    assert (tmp_path / "out/script/capture/capture.json").is_file()


def check_ops_script_output(out_dir, stdout):
    """What the operator script promises: capture, result, .blend, and a usable scan."""
    out_dir = pathlib.Path(out_dir)
    assert (out_dir / "capture/capture.json").is_file()
    assert (out_dir / "result/gray_code/result.ply").is_file()  # one folder per method
    assert (out_dir / "scene.blend").is_file()
    line = next(s for s in stdout.splitlines() if s.startswith("gray_code result "))
    metrics = json.loads(line.split(" ", 2)[2])
    # Suzanne at 96x72: at least 90 % of the points within 1 % of the bounding-box diagonal
    assert metrics["surface"]["within_1pct"] > 0.9, metrics


def test_readme_operator_script_runs_in_plain_python(tmp_path):
    (tmp_path / "scan_it_ops.py").write_text(small(readme_script("scan_it_ops.py")))
    out = subprocess.run([sys.executable, "scan_it_ops.py", "out/ops"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    check_ops_script_output(tmp_path / "out/ops", out.stdout)
