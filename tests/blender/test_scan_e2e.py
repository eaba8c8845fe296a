"""End to end on the command line: scanlab scan of a textured object with the stereo rig.

The result points must lie within 1 % of the object's bounding-box diagonal of the true
surface for at least 90 % of them (issue 2), and every promised file must be there.
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from scanlab.core.capture import Capture
from scanlab.core.io.pfm import read_pfm
from scanlab.core.io.ply import read_ply
from scanlab.core.metrics import surface_distances

SCANLAB = [sys.executable, "-m", "scanlab.jobs.cli"]


@pytest.fixture(scope="module")
def scan_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("scan") / "demo_ssd"
    proc = subprocess.run(SCANLAB + ["scan", "demo", "--rig", "stereo", "--method", "ssd",
                                     "--resolution", "200", "150", "--samples", "8",
                                     "--out", str(out)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (out.parent / "stdout.txt").write_text(proc.stdout)
    return out


def test_scan_prints_its_summary_without_blender_log_lines(scan_dir):
    stdout = (scan_dir.parent / "stdout.txt").read_text()
    assert "ssd on rig stereo: wrote" in stdout and "accuracy" in stdout
    # Cycles' "Saved: ..." and the .blend save's "Info: Saved" lines are hidden by the CLI
    assert "Saved" not in stdout and "render" not in stdout.lower(), stdout[:1000]


def test_scan_writes_every_output(scan_dir):
    for name in ("capture/capture.json", "result.ply", "disparity.pfm", "depth.pfm",
                 "metrics.json", "scene.blend"):
        assert (scan_dir / name).exists(), name
    cap = Capture.load(scan_dir / "capture")
    left = cap.camera("left")
    assert read_pfm(scan_dir / "depth.pfm").shape == (left.height, left.width)
    metrics = json.loads((scan_dir / "metrics.json").read_text())
    assert metrics["method"] == "ssd" and metrics["timings"]["capture_s"] > 0


def test_scan_result_lies_on_the_true_surface(scan_dir):
    cap = Capture.load(scan_dir / "capture")
    pts = read_ply(scan_dir / "result.ply")["points"]
    assert len(pts) > 1000
    d = surface_distances(pts, cap.surface_points())
    within = np.mean(d <= 0.01 * cap.diagonal)
    assert within >= 0.90, f"only {within:.1%} of the points within 1 % of the diagonal"
    metrics = json.loads((scan_dir / "metrics.json").read_text())
    assert metrics["surface"]["within_1pct"] == pytest.approx(within, abs=0.02)


def test_result_is_object_only(scan_dir):
    """Background (ground plane) is removed by the object mask: no point below the object."""
    cap = Capture.load(scan_dir / "capture")
    lo, hi = cap.bounds
    pts = read_ply(scan_dir / "result.ply")["points"]
    margin = 0.05 * cap.diagonal
    inside = np.all((pts >= lo - margin) & (pts <= hi + margin), axis=1)
    assert inside.mean() > 0.99


def test_ctrl_c_leaves_no_partial_output(tmp_path):
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(SCANLAB + ["scan", "demo", "--rig", "stereo", "--method", "ssd",
                                       "--resolution", "200", "150", "--samples", "64",
                                       "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # wait until the capture has started (a partial folder exists), then interrupt
    deadline = time.time() + 300
    while time.time() < deadline and not any(p.name.startswith(".interrupted")
                                             for p in tmp_path.iterdir()):
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode != 0
    assert "Traceback" not in err
    assert os.listdir(tmp_path) == [], os.listdir(tmp_path)
