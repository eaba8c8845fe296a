"""The README's headless script runs as written (plain python with the bpy module)."""

import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_readme_headless_script_runs(tmp_path):
    text = (ROOT / "README.md").read_text()
    script = re.search(r"```python\n(# scan_it\.py.*?)```", text, re.S).group(1)
    (tmp_path / "scan_it.py").write_text(script.replace("resolution_x=320, resolution_y=240",
                                                        "resolution_x=96, resolution_y=72"))
    out = subprocess.run([sys.executable, "scan_it.py"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "out/script/scene.blend").is_file()
    assert (tmp_path / "out/script/capture/capture.json").is_file()
