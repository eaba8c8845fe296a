"""Command line: the registry listing, one-line user errors, the stereo and evaluate commands."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from scanlab.core.io.pfm import read_pfm, write_pfm

SCANLAB = [sys.executable, "-m", "scanlab.cli"]


def run(*args, cwd=None):
    return subprocess.run(SCANLAB + list(args), capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def test_import_does_not_load_bpy():
    code = "import sys, scanlab, scanlab.api, scanlab.core.registry as r; r.methods(); " \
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
    from scanlab.core.surface.synthetic import bumpy_object, sphere_points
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
    from scanlab.cli import methods_markdown
    doc = pathlib.Path(__file__).resolve().parents[2] / "docs" / "methods.md"
    assert doc.read_text() == methods_markdown()
