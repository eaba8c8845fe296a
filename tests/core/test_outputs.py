"""Outputs never destroy data: --force refuses inputs and protected folders; file-system faults
end with one line and nothing partial (issue 17)."""

import errno
import os
import pathlib

import numpy as np
import pytest

from scanlab.core.errors import OutputError, ScanLabError
from scanlab.core.io.atomic import atomic_folder, atomic_write_bytes, check_output
from scanlab.jobs import cli

from .test_cli import _stereo_capture_folder


def tree(root):
    """Every file (bytes) and folder (None) under ``root``, by relative path."""
    root = pathlib.Path(root)
    out = {}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = None if p.is_dir() else p.read_bytes()
    return out


def run_main(capsys, *argv):
    code = cli.main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def one_error_line(code, err):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("scanlab: error:"), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def capture_folder(tmp_path_factory):
    return _stereo_capture_folder(tmp_path_factory.mktemp("inputs") / "cap")


@pytest.fixture
def work(tmp_path, capture_folder, monkeypatch):
    """tmp/home (HOME), tmp/cwd (the current folder), tmp/data/{cap, left.png, right.png, obj.obj}."""
    import shutil
    from scanlab.core.io.images import write_png
    data = tmp_path / "data"
    shutil.copytree(capture_folder, data / "cap")
    rng = np.random.default_rng(0)
    img = rng.random((24, 32)).astype(np.float32)
    write_png(data / "left.png", img)
    write_png(data / "right.png", np.roll(img, -2, axis=1))
    (data / "obj.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "home").mkdir()
    (tmp_path / "cwd").mkdir()
    (tmp_path / "cwd" / "mine.txt").write_text("keep me")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path / "cwd")
    return tmp_path


def _cases():
    d = "{t}/data"
    stereo = ["stereo", f"{d}/left.png", f"{d}/right.png", "--max-disp", "4"]
    recon = ["reconstruct", f"{d}/cap", "--method", "ssd"]
    scan = ["scan", f"{d}/obj.obj", "--rig", "stereo", "--method", "ssd"]
    return [
        (recon + ["--out", f"{d}/cap"], "input"),             # the capture itself
        (recon + ["--out", d], "input"),                      # the folder holding it
        (recon + ["--out", f"{d}/cap/images"], "inside the input folder"),
        (recon + ["--out", "."], "current folder"),
        (recon + ["--out", "{t}"], "current folder"),        # holds the current folder
        (recon + ["--out", "{t}/home"], "home folder"),
        (recon + ["--out", ""], "empty"),
        (recon + ["--out", "   "], "empty"),
        (scan + ["--out", "."], "current folder"),
        (scan + ["--out", d], "input"),
        (["capture", f"{d}/obj.obj", "--rig", "stereo", "--out", d], "input"),
        (stereo + ["--out", f"{d}/left.png"], "input"),
        (stereo + ["--out", "."], "current folder"),
        (stereo + ["--out", ""], "empty"),
        (["export", f"{d}/cap", "--format", "colmap", "--out", f"{d}/cap"], "input"),
        (["import-capture", f"{d}/cap", "--out", f"{d}/cap"], "input"),
        (["align", f"{d}/obj.obj", f"{d}/obj.obj", "--out", f"{d}/obj.obj"], "input"),
    ]


@pytest.mark.parametrize("args, needle", _cases())
def test_force_never_replaces_an_input_or_a_protected_folder(work, capsys, args, needle):
    before = tree(work)
    args = [a.replace("{t}", str(work)) for a in args] + ["--force"]
    code, _, err = run_main(capsys, *args)
    line = one_error_line(code, err)
    assert needle in line, line
    assert tree(work) == before


def test_out_empty_is_refused_without_force(work, capsys):
    code, _, err = run_main(capsys, "reconstruct", str(work / "data" / "cap"), "--method", "ssd",
                            "--out", "")
    assert "empty" in one_error_line(code, err)


def test_protected_folders_in_the_api(work):
    from scanlab.jobs import api
    cap = work / "data" / "cap"
    before = tree(work)
    for out in (cap, work / "data", os.getcwd(), os.path.expanduser("~"), "/", ""):
        with pytest.raises(OutputError):
            api.reconstruct(cap, method="ssd", out=out, overwrite=True)
    for out in (None, 3, b"bytes", ["a"]):
        with pytest.raises(ScanLabError):  # not a TypeError from os.path
            api.reconstruct(cap, method="ssd", out=out, overwrite=True)
    assert tree(work) == before


def test_the_check_is_in_atomic_folder_itself(work):
    """Every writer of a folder (batch, demo, export, the operators) gets the same check."""
    for final in ("/", os.getcwd(), os.path.expanduser("~")):
        with pytest.raises(OutputError):
            with atomic_folder(final, overwrite=True):
                pytest.fail("the block ran")
    with pytest.raises(OutputError, match="input"):
        with atomic_folder(work / "data", overwrite=True, inputs=[work / "data" / "obj.obj"]):
            pytest.fail("the block ran")


def test_an_output_inside_an_input_may_be_new(work):
    """Only replacing is refused: a new folder inside the capture folder is fine."""
    assert check_output(work / "data" / "cap" / "new", [work / "data" / "cap"], True)


# --- file-system faults -------------------------------------------------------------------------

def test_out_below_a_regular_file(work, capsys):
    code, _, err = run_main(capsys, "reconstruct", str(work / "data" / "cap"), "--method", "ssd",
                            "--out", str(work / "cwd" / "mine.txt" / "sub" / "out"))
    line = one_error_line(code, err)
    assert "mine.txt is a file, not a folder" in line


def test_a_name_too_long(work, capsys):
    before = tree(work)
    out = work / "cwd" / "new" / ("x" * 300)
    code, _, err = run_main(capsys, "reconstruct", str(work / "data" / "cap"), "--method", "ssd",
                            "--out", str(out))
    assert "longer than this file system allows" in one_error_line(code, err)
    code, _, err = run_main(capsys, "stereo", str(work / "data" / "left.png"),
                            str(work / "data" / "right.png"), "--max-disp", "4", "--out",
                            str(work / "cwd" / ("y" * 300 + ".pfm")))
    assert "longer than this file system allows" in one_error_line(code, err)
    assert tree(work) == before


def test_a_folder_where_a_file_is_expected(work, capsys):
    (work / "cwd" / "disp.pfm").mkdir()
    before = tree(work)
    code, _, err = run_main(capsys, "stereo", str(work / "data" / "left.png"),
                            str(work / "data" / "right.png"), "--max-disp", "4", "--out",
                            str(work / "cwd" / "disp.pfm"), "--force")
    assert "is a folder" in one_error_line(code, err)
    assert tree(work) == before


def test_a_read_only_location(work, capsys, monkeypatch):
    """os.access cannot fake read-only for root: the write itself fails with EROFS."""
    real_mkdtemp = __import__("tempfile").mkdtemp

    def erofs(*a, **k):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), k.get("dir"))
    monkeypatch.setattr("tempfile.mkdtemp", erofs)
    before = tree(work)
    code, _, err = run_main(capsys, "reconstruct", str(work / "data" / "cap"), "--method", "ssd",
                            "--out", str(work / "cwd" / "a" / "b" / "out"))
    monkeypatch.setattr("tempfile.mkdtemp", real_mkdtemp)
    line = one_error_line(code, err)
    assert "Read-only file system" in line and str(work / "cwd" / "a" / "b") in line
    assert tree(work) == before  # the parent folders made for it are gone too


@pytest.mark.parametrize("code_", [errno.ENOSPC, errno.EIO])
def test_a_full_disk_while_writing_a_file(work, code_, monkeypatch):
    import builtins  # noqa: F401
    target = work / "cwd" / "x" / "y.bin"
    real = os.fdopen

    class Failing:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            raise OSError(code_, os.strerror(code_))
    monkeypatch.setattr(os, "fdopen", lambda fd, mode: Failing(real(fd, mode)))
    before = tree(work)
    with pytest.raises(OutputError, match=str(target)):
        atomic_write_bytes(target, b"data")
    assert tree(work) == before


# --- stop signals -------------------------------------------------------------------------------

@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_a_stop_signal_during_a_reconstruction_leaves_nothing(work, sig):
    """The process signals itself once the result files are in the partial folder (no timing):
    exit 128 + the signal, one line, nothing beside the output, the capture unchanged. Before,
    SIGTERM / SIGHUP killed the process and left ``.out.partial-*``."""
    import signal
    import subprocess
    import sys
    before = tree(work)
    out = work / "cwd" / "out"
    env = dict(os.environ, SCANLAB_TEST_INTERRUPT_AT="result-saved",
               SCANLAB_TEST_INTERRUPT_SIGNAL=sig)
    proc = subprocess.run([sys.executable, "-m", "scanlab.jobs.cli", "reconstruct",
                           str(work / "data" / "cap"), "--method", "ssd", "--out", str(out)],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 128 + int(getattr(signal, sig)), proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines()[-1] == \
        f"scanlab: interrupted; no partial output was left ({sig})", proc.stderr
    assert "Traceback" not in proc.stderr
    assert tree(work) == before


def test_scratch_folders_of_dead_processes_are_removed(tmp_path, monkeypatch):
    """A run killed by SIGKILL cannot clean up its render folder; the next one removes it (only
    folders of this machine's processes that no longer run: a live one's stays)."""
    import subprocess
    import sys
    import tempfile
    from scanlab.core.io.atomic import _host, remove_scratch_folder, scratch_folder
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f"scanlab-render-{_host()}-{dead}-abcd1234"
    live = tmp_path / f"scanlab-render-{_host()}-{os.getpid()}-efgh5678"
    other = tmp_path / f"scanlab-render-otherhost-{dead}-ijkl9012"
    for d in (stale, live, other):
        (d / "frame0000.exr").parent.mkdir()
        (d / "frame0000.exr").write_bytes(b"x")
    new = scratch_folder("scanlab-render")
    assert os.path.dirname(new) == str(tmp_path)
    assert not stale.exists() and live.exists() and other.exists()
    remove_scratch_folder(new)
    assert sorted(os.listdir(tmp_path)) == sorted([live.name, other.name])
