"""Command line: the registry listing, one-line user errors, the stereo and evaluate commands."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from scanlab.core.io.pfm import read_pfm, write_pfm

SCANLAB = [sys.executable, "-m", "scanlab.jobs.cli"]


def run(*args, cwd=None):
    return subprocess.run(SCANLAB + list(args), capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def test_import_does_not_load_bpy():
    code = "import sys, scanlab, scanlab.jobs.api, scanlab.core.registry as r; r.methods(); " \
           "print('bpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_methods_json_lists_registry():
    out = run("methods", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    names = {m["name"] for m in doc["methods"]}
    assert "ssd" in names
    ssd = next(m for m in doc["methods"] if m["name"] == "ssd")
    assert "stereo" in ssd["rigs"] and ssd["result"] == "depth"
    assert all({"name", "type", "default", "help"} <= set(p) for p in ssd["params"])
    assert "stereo" in {r["kind"] for r in doc["rigs"]}


@pytest.mark.parametrize("args, needle", [
    (("scan", "nope.obj", "--rig", "stereo", "--method", "ssd", "--out", "OUT"), "nope.obj"),
    (("scan", "demo", "--rig", "warp", "--method", "ssd", "--out", "OUT"), "unknown rig"),
    (("scan", "demo", "--rig", "stereo", "--method", "magic", "--out", "OUT"), "unknown method"),
    (("reconstruct", "missing_capture", "--method", "ssd", "--out", "OUT"), "does not exist"),
    (("stereo", "a.png", "b.png", "--max-disp", "16", "--out", "d.pfm"), "does not exist"),
    (("frobnicate",), "invalid choice"),
    (("stereo", "a.png"), "required"),
])
def test_user_errors_are_one_line(tmp_path, args, needle):
    out = run(*args, cwd=tmp_path)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("scanlab: error:") and needle in lines[0]
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "OUT").exists()


def test_method_not_fitting_rig_lists_fitting_ones(tmp_path):
    from scanlab.core import registry
    others = [m for m in registry.methods() if "stereo" not in m.rigs]
    assert others, "every family but stereo is missing from the registry"
    out = run("scan", "demo", "--rig", "stereo", "--method", others[0].name, "--out", "OUT",
              cwd=tmp_path)
    assert out.returncode == 2
    assert "does not fit rig 'stereo'" in out.stderr and "ssd" in out.stderr


def test_stereo_and_evaluate_commands(tmp_path, data_dir):
    pair = data_dir / "middlebury-tsukuba"
    disp_path = tmp_path / "disp.pfm"
    out = run("stereo", str(pair / "left.png"), str(pair / "right.png"), "--method", "ssd",
              "--max-disp", "16", "--out", str(disp_path))
    assert out.returncode == 0, out.stderr
    disp = read_pfm(disp_path)
    gt = read_pfm(pair / "disp_left.pfm")
    assert disp.shape == gt.shape
    known = np.isfinite(gt)
    bad = np.mean(~(np.abs(disp - gt)[known] <= 1.0))
    ev = run("evaluate", str(disp_path), str(pair / "disp_left.pfm"), "--mask",
             str(pair / "nonocc_left.png"), "--threshold", "1")
    assert ev.returncode == 0, ev.stderr
    line = next(ln for ln in ev.stdout.splitlines() if ln.strip().startswith("all"))
    reported = float(line.split("bad")[1].split("%")[0])
    assert reported == pytest.approx(100 * bad, abs=0.01)
    assert os.path.exists(tmp_path / "disp_error.png")
    # an existing output is never overwritten without --force
    again = run("stereo", str(pair / "left.png"), str(pair / "right.png"), "--max-disp", "16",
                "--out", str(disp_path))
    assert again.returncode == 2 and "already exists" in again.stderr


def test_evaluate_counts_missing_estimates_as_bad(tmp_path):
    gt = np.full((10, 10), 5.0, np.float32)
    est = gt.copy()
    est[:5] = np.nan
    write_pfm(tmp_path / "gt.pfm", gt)
    write_pfm(tmp_path / "est.pfm", est)
    ev = run("evaluate", str(tmp_path / "est.pfm"), str(tmp_path / "gt.pfm"))
    assert ev.returncode == 0, ev.stderr
    assert "bad  50.00 %" in ev.stdout


def test_align_and_mesh_commands(tmp_path):
    from scanlab.core.io.ply import read_ply, write_ply
    from ..scenes.surface import bumpy_object, sphere_points
    pts, nrm = bumpy_object(20000)[:2]  # not symmetric, so the pose is defined
    a = np.radians(5.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    moved = pts @ R.T + [0.01, -0.02, 0.005]
    write_ply(tmp_path / "target.ply", pts, normals=nrm)
    write_ply(tmp_path / "source.ply", moved, normals=nrm @ R.T)
    out = run("align", str(tmp_path / "source.ply"), str(tmp_path / "target.ply"),
              "--out", str(tmp_path / "aligned.ply"))
    assert out.returncode == 0, out.stderr
    rmse = float(next(ln for ln in out.stdout.splitlines() if ln.startswith("rmse:")).split()[1])
    assert rmse < 1e-4
    aligned = read_ply(tmp_path / "aligned.ply")["points"]
    assert np.abs(aligned - pts).max() < 1e-3  # same points, same order, moved back
    sph, sph_n = sphere_points(20000, radius=0.5, seed=3)[:2]
    write_ply(tmp_path / "sphere.ply", sph, normals=sph_n)
    mesh = run("mesh", str(tmp_path / "sphere.ply"), "--method", "poisson", "--set", "depth=6",
               "--out", str(tmp_path / "mesh.ply"))
    assert mesh.returncode == 0, mesh.stderr
    v = read_ply(tmp_path / "mesh.ply")["points"]
    r = np.linalg.norm(v, axis=1)
    assert np.quantile(np.abs(r - 0.5), 0.9) < 0.01  # within 1 % of the diameter for 90 %
    bad = run("mesh", str(tmp_path / "sphere.ply"), "--set", "colour=1", "--out",
              str(tmp_path / "m2.ply"))
    assert bad.returncode == 2 and "colour" in bad.stderr


def test_methods_reference_in_docs_is_current():
    """docs/methods.md is the --set reference the README points to: regenerate it with
    `scanlab methods --markdown > docs/methods.md` when a rig or method changes."""
    import pathlib
    from scanlab.jobs.cli import methods_markdown
    doc = pathlib.Path(__file__).resolve().parents[2] / "docs" / "methods.md"
    assert doc.read_text() == methods_markdown()


def test_evaluate_does_not_replace_an_error_image_without_force(tmp_path):
    gt = np.full((6, 8), 3.0, np.float32)
    write_pfm(tmp_path / "gt.pfm", gt)
    write_pfm(tmp_path / "est.pfm", gt + 0.5)
    (tmp_path / "est_error.png").write_bytes(b"mine")
    ev = run("evaluate", str(tmp_path / "est.pfm"), str(tmp_path / "gt.pfm"))
    assert ev.returncode == 2 and "est_error.png already exists" in ev.stderr
    assert (tmp_path / "est_error.png").read_bytes() == b"mine"
    ev = run("evaluate", str(tmp_path / "est.pfm"), str(tmp_path / "gt.pfm"), "--force")
    assert ev.returncode == 0, ev.stderr
    from scanlab.core.io.images import read_image
    assert read_image(tmp_path / "est_error.png").shape == (6, 8, 3)


def _stereo_capture_folder(folder):
    """The synthetic stereo capture of test_stereo_synth, written as a capture folder."""
    from scanlab.core.capture import CaptureWriter
    from .test_stereo_synth import capture
    cap = capture(width=64, height=48, focal=80.0)
    with CaptureWriter(folder, rig=cap.rig, rig_params=cap.rig_params) as w:
        for cam in cap.cameras:
            w.add_camera(cam)
        for i, fr in enumerate(cap.frames):
            w.add_frame(fr["camera"], cap.image(i), name=fr["camera"])
        lo, hi = cap.bounds
        w.set_object("plane", lo, hi)
    return folder


# A reconstruction that takes long: the method's work is replaced by a sleep after it has
# written into the temporary output folder, so Ctrl-C lands inside the atomic folder.
_SLOW_RECONSTRUCT = """
import os, sys, time
from scanlab.jobs import cli, runner
def slow(cap, m, values, folder, *a, **k):
    open(os.path.join(folder, "half-written.ply"), "w").write("ply")
    print("working", flush=True)
    time.sleep(120)
runner.run_and_save = slow
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("existing", [False, True])
def test_ctrl_c_during_reconstruct_leaves_the_previous_state(tmp_path, existing):
    import signal
    cap = _stereo_capture_folder(tmp_path / "cap")
    out = tmp_path / "out"
    if existing:
        done = run("reconstruct", str(cap), "--method", "ssd", "--out", str(out))
        assert done.returncode == 0, done.stderr
        before = {p.name: p.read_bytes() for p in out.iterdir()}
    args = ["reconstruct", str(cap), "--method", "ssd", "--out", str(out)] + \
        (["--force"] if existing else [])
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_RECONSTRUCT] + args,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "working"
    partial = [p for p in tmp_path.iterdir() if p.name.startswith(".out.partial-")]
    assert len(partial) == 1 and (partial[0] / "half-written.ply").exists()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted; no partial output was left" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == (["cap", "out"] if existing else ["cap"])
    if existing:
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_run_finishing_second_does_not_replace_the_first(tmp_path):
    """Two runs on one --out without --force: the one that ends second is refused and the
    first one's output stays (it used to be moved aside and deleted)."""
    from scanlab.core.errors import ScanLabError
    from scanlab.core.io.atomic import atomic_folder
    final = tmp_path / "out"
    with pytest.raises(ScanLabError, match="created by another run while this one worked"):
        with atomic_folder(final) as slow:
            (tmp_path / "slow.txt").write_text("")
            with atomic_folder(final) as fast:
                with open(os.path.join(fast, "result.txt"), "w") as f:
                    f.write("first")
            with open(os.path.join(slow, "result.txt"), "w") as f:
                f.write("second")
    assert (final / "result.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "slow.txt"]


def test_a_crashed_runs_temporary_folder_is_removed_by_the_next_run(tmp_path):
    """A process killed hard (SIGKILL, a crash inside Blender) cannot clean up; the next run on
    the same output removes its temporary folder. A live process's and another machine's stay."""
    from scanlab.core.io.atomic import _host, atomic_folder
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f".out.partial-{_host()}-{dead}-abc"
    live = tmp_path / f".out.partial-{_host()}-{os.getpid()}-def"
    other = tmp_path / f".out.partial-elsewhere-{dead}-ghi"
    for d in (stale, live, other):
        d.mkdir()
    with atomic_folder(tmp_path / "out") as tmp:
        assert os.path.basename(tmp).startswith(f".out.partial-{_host()}-{os.getpid()}-")
    assert not stale.exists() and live.exists() and other.exists()
    assert (tmp_path / "out").is_dir()
