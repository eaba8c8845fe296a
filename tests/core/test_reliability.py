"""Input that passed validation and failed deep inside, or was silently ignored (issue 17):
each is now one line ``scanlab: error: ...`` (exit 2) or a ``scanlab: warning: ...`` line.
None of these tests starts Blender: every refusal comes before it."""

import json
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest

from scanlab.core.errors import CaptureError, InputError, ScanLabError, ScanLabWarning
from scanlab.jobs import api, cli

from .test_cli import _stereo_capture_folder
from .test_outputs import one_error_line, run_main, tree


@pytest.fixture(scope="module")
def capture_folder(tmp_path_factory):
    return _stereo_capture_folder(tmp_path_factory.mktemp("rel") / "cap")


@pytest.fixture
def pair(tmp_path):
    from scanlab.core.io.images import write_png
    img = np.random.default_rng(0).random((24, 32)).astype(np.float32)
    write_png(tmp_path / "left.png", img)
    write_png(tmp_path / "right.png", np.roll(img, -2, axis=1))
    return tmp_path


def _stereo(pair, *extra):
    return ["stereo", str(pair / "left.png"), str(pair / "right.png"), "--max-disp", "4",
            "--out", str(pair / "d.pfm"), *extra]


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "abc", "0", "-5", "1e400"])
def test_a_memory_limit_that_cannot_be_honoured_is_refused(pair, capsys, monkeypatch, value):
    """Before: inf raised OverflowError (traceback), abc / 0 / -5 were ignored."""
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", value)
    code, _, err = run_main(capsys, *_stereo(pair))
    assert "SCANLAB_MEMORY_LIMIT_MB" in one_error_line(code, err)
    assert not (pair / "d.pfm").exists()


def test_a_valid_memory_limit_is_used(pair, capsys, monkeypatch):
    from scanlab.core import memory
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "1.5")
    assert memory.limit_bytes() == int(1.5 * 1024 ** 2)
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", " ")
    assert memory.limit_bytes() == memory.DEFAULT_LIMIT_BYTES


@pytest.mark.parametrize("name", ["max_disparity", "min_disparity", "method", "left"])
def test_stereo_set_of_an_argument_is_refused(pair, capsys, name):
    """Before: ``--set max_disparity=40`` beside ``--max-disp`` was a TypeError traceback."""
    code, _, err = run_main(capsys, *_stereo(pair, "--set", f"{name}=40"))
    assert f"--set {name}" in one_error_line(code, err)


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf"])
def test_evaluate_threshold_must_be_positive(tmp_path, capsys, value):
    """Before: ``--threshold -1`` reported "bad 100 %" and exit 0."""
    from scanlab.core.io.pfm import write_pfm
    for name in ("d.pfm", "g.pfm"):
        write_pfm(tmp_path / name, np.ones((4, 5), np.float32))
    code, _, err = run_main(capsys, "evaluate", str(tmp_path / "d.pfm"), str(tmp_path / "g.pfm"),
                            "--threshold", value)
    assert "--threshold" in one_error_line(code, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.pfm", "g.pfm"]


def test_methods_into_a_closed_pipe():
    """``scanlab methods | head -1``: the reader has what it wanted; no BrokenPipeError
    traceback (before: a traceback and exit 1)."""
    proc = subprocess.Popen([sys.executable, "-m", "scanlab.jobs.cli", "methods"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = proc.stdout.readline()
    proc.stdout.close()  # as head -1 does after its line
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert first.strip()
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert proc.returncode in (0, 141), proc.returncode  # 141: as when killed by SIGPIPE


@pytest.mark.parametrize("kwargs", [
    {"resolution": "640x480"}, {"resolution": (640,)}, {"resolution": (640, -1)},
    {"resolution": (64.5, 48)}, {"resolution": (True, 48)}, {"resolution": 5},
    {"settings": [("samples", 4)]}, {"settings": {3: 4}}, {"samples": 4, "settings": {"samples": "abc"}},
    {"resolution": (64, 48), "settings": {"resolution_x": 32}},
])
def test_capture_api_refuses_malformed_settings(tmp_path, kwargs):
    """A ScanLabError naming the setting, before Blender starts (not a TypeError/ValueError)."""
    with pytest.raises(ScanLabError):
        api.capture("demo", rig="stereo", out=str(tmp_path / "c"), **kwargs)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("overrides", [[("samples", 4)], "samples=4", {None: 1}, {"": 1}])
def test_scan_api_refuses_malformed_overrides(tmp_path, overrides):
    with pytest.raises(ScanLabError):
        api.scan("demo", rig="stereo", method="ssd", out=str(tmp_path / "s"),
                 overrides=overrides)
    assert list(tmp_path.iterdir()) == []


def test_scan_samples_given_twice_is_refused(tmp_path, capsys):
    """Before: ``--set samples=abc`` beside ``--samples 8`` was silently ignored."""
    code, _, err = run_main(capsys, "scan", "demo", "--rig", "stereo", "--method", "ssd",
                            "--samples", "8", "--set", "samples=abc", "--out", str(tmp_path / "s"))
    assert "samples is given twice" in one_error_line(code, err)


@pytest.mark.parametrize("left", [[[0.1, 0.2], [0.3]], [[0.1, "x"], [0.3, 0.4]], object()])
def test_stereo_api_refuses_ragged_or_non_numeric_images(left):
    with pytest.raises(ScanLabError):
        api.stereo(left, np.zeros((2, 2), np.float32), max_disparity=1)


@pytest.mark.parametrize("params", [[("block_size", 5)], "block_size=5", {5: 1}])
def test_reconstruct_api_refuses_params_that_are_not_a_mapping(tmp_path, capture_folder, params):
    with pytest.raises(InputError, match="params"):
        api.reconstruct(capture_folder, method="ssd", out=str(tmp_path / "o"), params=params)
    assert list(tmp_path.iterdir()) == []


def test_singular_k_is_refused():
    """Positive focal lengths, last row zero: before, a LinAlgError deep in a method."""
    from scanlab.core.camera import Camera
    K = [[100.0, 0, 32], [0, 100.0, 24], [0, 0, 0]]
    with pytest.raises(InputError, match="singular"):
        Camera("left", 64, 48, K, np.eye(3), np.zeros(3))
    Camera("left", 64, 48, [[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]], np.eye(3), np.zeros(3))


def _edit_capture(src, dst, edit):
    shutil.copytree(src, dst)
    doc = json.loads((dst / "capture.json").read_text())
    edit(doc)
    (dst / "capture.json").write_text(json.dumps(doc))  # json writes NaN as NaN
    return dst


@pytest.mark.parametrize("field, value", [("bounds_min", [float("nan"), 0, 0]),
                                          ("bounds_max", [0, float("inf"), 0]),
                                          ("bounds_min", [9, 9, 9])])
def test_nan_or_inverted_bounds_in_capture_json(tmp_path, capsys, capture_folder, field, value):
    cap = _edit_capture(capture_folder, tmp_path / "cap",
                        lambda d: d["object"].__setitem__(field, value))
    before = tree(tmp_path)
    code, _, err = run_main(capsys, "reconstruct", str(cap), "--method", "ssd",
                            "--out", str(tmp_path / "out"))
    assert "bounds" in one_error_line(code, err)
    assert tree(tmp_path) == before


def test_singular_k_in_capture_json(tmp_path, capsys, capture_folder):
    def edit(doc):
        doc["cameras"][0]["K"][2] = [0, 0, 0]
    cap = _edit_capture(capture_folder, tmp_path / "cap", edit)
    code, _, err = run_main(capsys, "reconstruct", str(cap), "--method", "ssd",
                            "--out", str(tmp_path / "out"))
    assert "singular" in one_error_line(code, err)


@pytest.mark.parametrize("shape", ["coincident", "collinear"])
def test_align_of_a_cloud_without_shape_is_refused(tmp_path, capsys, shape):
    """Before: an arbitrary transform, exit 0."""
    from scanlab.core.io.ply import write_ply
    rng = np.random.default_rng(1)
    good = rng.random((200, 3))
    bad = np.tile([[0.3, 0.2, 0.1]], (200, 1)) if shape == "coincident" else \
        np.outer(rng.random(200), [1.0, 2.0, 3.0])
    write_ply(tmp_path / "bad.ply", bad)
    write_ply(tmp_path / "good.ply", good)
    for src, tgt in (("bad", "good"), ("good", "bad")):
        code, _, err = run_main(capsys, "align", str(tmp_path / f"{src}.ply"),
                                str(tmp_path / f"{tgt}.ply"), "--out", str(tmp_path / "a.ply"))
        assert ("coincide" if shape == "coincident" else "one line") in one_error_line(code, err)
    assert not (tmp_path / "a.ply").exists()


# --- glTF and OBJ checks before Blender's importers -----------------------------------------

def _gltf(tmp_path, buffer_uri=None, image_uri=None):
    doc = {"asset": {"version": "2.0"}, "meshes": [], "accessors": []}
    if buffer_uri is not None:
        doc["buffers"] = [{"uri": buffer_uri, "byteLength": 4}]
    if image_uri is not None:
        doc["images"] = [{"uri": image_uri}]
    path = tmp_path / "m.gltf"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("uri, needle", [("/etc/passwd", "absolute"),
                                         ("file:///etc/passwd", "absolute"),
                                         ("%2Fetc%2Fpasswd", "absolute"),
                                         ("../outside.bin", "outside"),
                                         ("missing.bin", "does not exist")])
def test_gltf_buffer_uris_stay_beside_the_file(tmp_path, uri, needle):
    """Before: an absolute buffer URI was read, a missing one gave Blender's long traceback."""
    from scanlab.core.errors import FileFormatError
    from scanlab.core.io.gltf import check_gltf
    (tmp_path.parent / "outside.bin").write_bytes(b"1234")
    with pytest.raises(FileFormatError, match=needle):
        check_gltf(_gltf(tmp_path, buffer_uri=uri))


def test_gltf_buffers_beside_or_embedded_pass(tmp_path):
    from scanlab.core.io.gltf import check_gltf
    (tmp_path / "m%20b.bin").write_bytes(b"1234")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_gltf(_gltf(tmp_path, buffer_uri="m%2520b.bin"))
        check_gltf(_gltf(tmp_path, buffer_uri="data:application/octet-stream;base64,AAAAAA=="))


def test_gltf_missing_texture_is_a_warning(tmp_path):
    from scanlab.core.io.gltf import check_gltf
    with pytest.warns(ScanLabWarning, match="texture image .*tex.png does not exist"):
        check_gltf(_gltf(tmp_path, image_uri="tex.png"))


def test_obj_nonfinite_vertices_are_counted(tmp_path):
    from scanlab.core.io.obj import check_obj
    path = tmp_path / "m.obj"
    path.write_text("# info: inf is not a vertex here\nv 0 0 0\nv nan 1 0\nv 1 -inf 0\n"
                    "v 1 1 INF\nv 1 1 1 # inf\nvn nan 0 0\nf 1 2 3\n")
    with pytest.warns(ScanLabWarning, match="3 vertex line"):
        assert check_obj(path) == 3
    (tmp_path / "ok.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_obj(tmp_path / "ok.obj") == 0


def test_a_warning_is_one_line_on_the_command_line(capsys, monkeypatch, pair):
    def warns(args, progress):
        warnings.warn("m.gltf: texture image tex.png does not exist", ScanLabWarning)
        return 0
    monkeypatch.setattr(cli, "_cmd_stereo", warns)
    code, _, err = run_main(capsys, *_stereo(pair))
    assert code == 0
    assert err.strip().splitlines() == ["scanlab: warning: m.gltf: texture image tex.png does "
                                        "not exist"]


# --- unbounded work: batch plans ------------------------------------------------------------

def _plan(folder, objects, grid="", name="plan.toml"):
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(objects + "[[rigs]]\nkind = 'stereo'\n[[methods]]\nname = 'ssd'\n" + grid)
    return path


def test_a_plan_has_a_stated_maximum_of_runs(tmp_path):
    """Before: a grid of 1.6 million runs was accepted and grew to 2.9 GB. Now it is refused
    before the grid is expanded, and the limit can be raised."""
    from scanlab.jobs.batch import load_plan
    from scanlab.jobs.batch.plan import DEFAULT_MAX_RUNS
    big = "grid = { " + ", ".join(f"p{i} = [{', '.join(map(str, range(20)))}]"
                                  for i in range(5)) + " }\n"  # 20^5 = 3.2 million
    path = _plan(tmp_path, "[[objects]]\nname = 'demo'\n", big.replace("p0", "window"))
    with pytest.raises(InputError, match=f"3200000 runs.*limit of {DEFAULT_MAX_RUNS}"):
        load_plan(path)
    small = "grid = { window = [3, 5, 7], median = [1, 3] }\n"
    path = _plan(tmp_path, "[[objects]]\nname = 'demo'\n[[objects]]\nname = 'sphere'\n", small)
    assert len(load_plan(path)["runs"]) == 12
    with pytest.raises(InputError, match="12 runs.*limit of 10"):
        load_plan(path, max_runs=10)
    assert len(load_plan(path, max_runs=12)["runs"]) == 12
    for bad in (0, -1, 2.5, True, "10"):
        with pytest.raises(InputError, match="maximum number of runs"):
            load_plan(path, max_runs=bad)


def test_batch_max_runs_on_the_command_line(tmp_path, capsys):
    path = _plan(tmp_path, "[[objects]]\nname = 'demo'\n",
                 "grid = { window = [3, 5, 7] }\n")
    code, _, err = run_main(capsys, "batch", str(path), "--out", str(tmp_path / "out"),
                            "--workers", "0", "--max-runs", "2")
    assert "limit of 2" in one_error_line(code, err)
    assert not (tmp_path / "out").exists()


def test_plan_globs_stay_inside_the_plan_folder(tmp_path):
    """Before: ``path = "/**/*"`` walked the whole file system, /proc included."""
    from scanlab.jobs.batch import load_plan
    (tmp_path / "outside.obj").write_text("v 0 0 0\n")
    plans = tmp_path / "plans"
    (plans / "objs").mkdir(parents=True)
    (plans / "objs" / "in.obj").write_text("v 0 0 0\n")
    os_link = plans / "objs" / "link.obj"
    os_link.symlink_to(tmp_path / "outside.obj")
    for pattern in ("/**/*", "/etc/*.obj", "../*.obj", "../outside.obj", "~/*.obj",
                    str(tmp_path / "outside.obj")):
        path = _plan(plans, f"[[objects]]\npath = '{pattern}'\n")
        with pytest.raises(InputError, match="outside the plan's folder"):
            load_plan(path)
    path = _plan(plans, "[[objects]]\npath = 'objs/*.obj'\n")
    assert [o["object"] for o in load_plan(path)["captures"]] == ["in"]  # the link is skipped
    both = load_plan(path, allow_absolute=True)["captures"]
    assert sorted(o["object"] for o in both) == ["in", "link"]
    path = _plan(plans, f"[[objects]]\npath = '{tmp_path}/*.obj'\n")
    assert [o["object"] for o in load_plan(path, allow_absolute=True)["captures"]] == ["outside"]


def test_a_glob_matching_too_many_files_stops_early(tmp_path):
    from scanlab.jobs.batch import load_plan
    for i in range(30):
        (tmp_path / f"m{i:02d}.obj").write_text("v 0 0 0\n")
    path = _plan(tmp_path, "[[objects]]\npath = '*.obj'\n")
    with pytest.raises(InputError, match="matches more than 20 object files"):
        load_plan(path, max_runs=20)
    assert len(load_plan(path, max_runs=30)["runs"]) == 30


def test_the_memory_limit_covers_the_run_before_it_starts(tmp_path, capsys, monkeypatch,
                                                         capture_folder, pair):
    """Before, only volumes were checked (a 3072x2304 ssd run peaked at 969 MB under a 100 MB
    limit). The run's estimate (images, the method's working memory, a fixed 8 MB) is
    checked first; per-method figures against measured peaks in test_memory_estimate.py."""
    from scanlab.core import memory
    need = memory.check_run("x", [(48, 64), (48, 64)])
    assert need == 2 * 48 * 64 * 3 * 4 + 48 * 64 * memory.RUN_BYTES_PER_PIXEL + \
        memory.RUN_FIXED_BYTES
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "4")
    out = tmp_path / "out"
    code, _, err = run_main(capsys, "reconstruct", str(capture_folder), "--method", "ssd",
                            "--out", str(out))
    line = one_error_line(code, err)
    assert "ssd on" in line and "needs up to" in line and "over the limit of 4.00 MB" in line, \
        line
    assert not out.exists() and not any(p.name.startswith(".out") for p in tmp_path.iterdir())
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "64")
    code, _, err = run_main(capsys, *_stereo(pair))  # 24 x 32 grey: 8.1 MB, runs
    assert code == 0, err
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "0.01")
    code, _, err = run_main(capsys, *_stereo(pair, "--force"))
    assert "over the limit" in one_error_line(code, err)


def test_a_run_folder_named_capture_is_refused(tmp_path):
    """It would replace the capture it reads (DIR/<object>/<rig>/capture)."""
    from scanlab.jobs.batch import load_plan
    path = _plan(tmp_path, "[[objects]]\nname = 'demo'\n", "label = 'capture'\n")
    with pytest.raises(InputError, match="named 'capture'"):
        load_plan(path)
