"""End to end on the command line: scanlab scan of a textured object with the stereo rig.

The result points must lie within 1 % of the object's bounding-box diagonal of the true
surface for at least 90 % of them (issue 2), and every promised file must be there.
"""

import json
import os
import signal
import subprocess
import sys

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
    # the coverage predicted before the capture, with its hint (one side of the object)
    assert "coverage: ssd can recover" in stdout and "from one side" in stdout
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
    assert 0 < metrics["coverage_predicted"]["share"] < 0.6  # one side seen
    assert cap.meta["coverage"]["ssd"] == metrics["coverage_predicted"]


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


#: Every moment of a scan's start-up and its first render, in order: plain Python before bpy;
#: inside ``import bpy`` (its start-up scripts: the UI, Cycles, the glTF add-on), OpenImageIO;
#: the output folder's creation, the scene reset, the object load (an OBJ file: the built-in
#: ``demo`` is not loaded by an importer), a render. Without the held
#: signals, "import:bl_ui" crashed Blender (exit 139) and "import:cycles.engine" lost Cycles
#: (a TypeError traceback), both leaving a blender_* folder in the temporary directory.
STAGES = ["before-blender", "import:bl_ui", "import:cycles.engine",
          "import:io_scene_gltf2.blender", "import:OpenImageIO", "blender-started",
          "output-folder", "reset-scene", "load-object", "render"]

#: A unit cube as an OBJ file (the input of the "load-object" stage).
CUBE_OBJ = "".join(f"v {x} {y} {z}\n" for x in (0, 1) for y in (0, 1) for z in (0, 1)) + \
    "f 1 3 4 2\nf 5 6 8 7\nf 1 2 6 5\nf 3 7 8 4\nf 1 5 7 3\nf 2 4 8 6\n"


def _interrupted_scan(tmp_path, stage, sig="SIGINT"):
    out = tmp_path / "work" / "interrupted"
    out.parent.mkdir()
    tmp = tmp_path / "tmp"  # the run's temporary directory: scanlab-render-*, blender_*
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp), SCANLAB_TEST_INTERRUPT_AT=stage,
               SCANLAB_TEST_INTERRUPT_SIGNAL=sig)
    obj = "demo"
    if stage == "load-object":
        obj = tmp_path / "in" / "cube.obj"
        obj.parent.mkdir()
        obj.write_text(CUBE_OBJ)
    proc = subprocess.run(SCANLAB + ["scan", str(obj), "--rig", "stereo", "--method", "ssd",
                                     "--resolution", "64", "48", "--samples", "1",
                                     "--out", str(out)],
                          capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 128 + int(getattr(signal, sig)), (proc.returncode,
                                                                proc.stderr[-3000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last == f"scanlab: interrupted; no partial output was left ({sig})", proc.stderr
    assert os.listdir(out.parent) == [], os.listdir(out.parent)
    assert os.listdir(tmp) == [], os.listdir(tmp)
    if stage == "load-object":
        assert obj.read_text() == CUBE_OBJ


@pytest.mark.parametrize("stage", STAGES)
def test_ctrl_c_leaves_no_partial_output(tmp_path, stage):
    """A Ctrl-C at each stage (sent by the process itself when it gets there, so no timing
    luck): exit 130, one line, no traceback, nothing next to the output or in the temp dir.
    A stage the scan never reaches would let it finish with 0 and fail the test."""
    _interrupted_scan(tmp_path, stage)


@pytest.mark.parametrize("stage, sig", [("render", "SIGTERM"), ("render", "SIGHUP"),
                                        ("import:bl_ui", "SIGTERM")])
def test_sigterm_and_sighup_clean_up_as_ctrl_c(tmp_path, stage, sig):
    """kill, a closed terminal: the same clean-up as Ctrl-C, exit 128 + the signal number."""
    _interrupted_scan(tmp_path, stage, sig)
