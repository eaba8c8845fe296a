"""Fault injection: every writer runs against a file system that fails (ENOSPC, EROFS, EIO) at
the n-th write operation, for every n up to the last one (issue 17).

The write layer is replaced for the duration of a run (:class:`FaultyFS`): creating a file or
folder, a file's data, a rename. From the n-th operation on, every creation and every write of
data fails, as on a disk that is full (or remounted read-only) and stays so; a rename fails
only when it is the n-th operation itself, and removals never fail (they free space). Asserted
for each n: the command exits 2 with one line naming a path and the cause, the folder holding
inputs and outputs is byte-identical to before the run (so nothing partial, and an existing
output that ``--force`` would replace is intact), and without a fault the run succeeds.
"""

import builtins
import errno
import os
import re
import shutil
import tempfile

import numpy as np
import pytest

from scanlab.core.errors import OutputError
from scanlab.jobs import cli

from .test_cli import _stereo_capture_folder
from .test_outputs import tree

CODES = [errno.ENOSPC, errno.EROFS, errno.EIO]
PROGRESS = re.compile(r"^\[\d+:\d\d\] ")  # the progress lines before the error


class FaultyFS:
    """Counts the write operations under ``root``; the ``fail_at``-th fails with ``code``."""

    def __init__(self, root, fail_at=None, code=errno.ENOSPC):
        self.root = os.path.realpath(root) + os.sep
        self.fail_at, self.code = fail_at, code
        self.count = 0
        self.failed = False

    def _under(self, path):
        try:
            path = os.fspath(path)
        except TypeError:
            return False
        if isinstance(path, int):
            return False
        if isinstance(path, bytes):
            path = os.fsdecode(path)
        return os.path.realpath(os.path.abspath(path)).startswith(self.root)

    def op(self, path, kind="write"):
        if not self._under(path):
            return
        self.count += 1
        if self.fail_at is None:
            return
        if self.count == self.fail_at or (self.count > self.fail_at and kind == "write"):
            self.failed = True
            raise OSError(self.code, os.strerror(self.code), os.fspath(path))

    def file(self, f, path):
        fs = self

        class Writer:
            """The file, with its first write counted and every write checked."""
            first = True

            def write(self, data):
                if self.first:
                    self.first = False
                    fs.op(path)
                elif fs.fail_at is not None and fs.count >= fs.fail_at and fs._under(path):
                    raise OSError(fs.code, os.strerror(fs.code), path)
                return f.write(data)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()

            def __getattr__(self, name):
                return getattr(f, name)

            def __iter__(self):
                return iter(f)

        return Writer()

    def install(self, monkeypatch):
        real_open, real_fdopen = builtins.open, os.fdopen
        real_mkdir, real_replace, real_mkstemp = os.mkdir, os.replace, tempfile.mkstemp
        real_rename = os.rename

        def open_(file, mode="r", *a, **k):
            if isinstance(file, int) or not any(c in mode for c in "wax+"):
                return real_open(file, mode, *a, **k)
            self.op(file)
            return self.file(real_open(file, mode, *a, **k), os.fspath(file))

        def fdopen(fd, mode="r", *a, **k):
            f = real_fdopen(fd, mode, *a, **k)
            if not any(c in mode for c in "wax+"):
                return f
            try:
                path = os.readlink(f"/proc/self/fd/{f.fileno()}")
            except OSError:
                return f
            return self.file(f, path)

        def mkdir(path, *a, **k):
            self.op(path)
            return real_mkdir(path, *a, **k)

        def mkstemp(suffix=None, prefix=None, dir=None, text=False):
            self.op(os.path.join(dir or tempfile.gettempdir(), (prefix or "") + "X"))
            return real_mkstemp(suffix, prefix, dir, text)

        def replace(src, dst, *a, **k):
            self.op(dst, "rename")
            return real_replace(src, dst, *a, **k)

        def rename(src, dst, *a, **k):
            self.op(dst, "rename")
            return real_rename(src, dst, *a, **k)

        monkeypatch.setattr(builtins, "open", open_)
        monkeypatch.setattr(os, "fdopen", fdopen)
        monkeypatch.setattr(os, "mkdir", mkdir)
        monkeypatch.setattr(os, "replace", replace)
        monkeypatch.setattr(os, "rename", rename)
        monkeypatch.setattr(tempfile, "mkstemp", mkstemp)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A capture, a stereo pair, two point clouds, a Middlebury folder, made once."""
    from scanlab.core.io.images import write_png
    from scanlab.core.io.ply import write_ply
    from scanlab.core.io.pfm import write_pfm
    root = tmp_path_factory.mktemp("fault-inputs")
    cap = _stereo_capture_folder(root / "cap")
    rng = np.random.default_rng(0)
    img = rng.random((24, 32)).astype(np.float32)
    write_png(root / "left.png", img)
    write_png(root / "right.png", np.roll(img, -2, axis=1))
    write_pfm(root / "disp.pfm", np.full((24, 32), 2.0, np.float32))
    write_pfm(root / "gt.pfm", np.full((24, 32), 2.5, np.float32))
    pts = rng.random((300, 3))
    write_ply(root / "a.ply", pts)
    write_ply(root / "b.ply", pts + [0.01, 0.0, 0.0])
    sphere = rng.normal(size=(400, 3))
    sphere /= np.linalg.norm(sphere, axis=1)[:, None]
    write_ply(root / "sphere.ply", sphere, normals=sphere)
    # two overlapping halves of the sphere for merge (its mesh and merge.json both go out)
    write_ply(root / "half_a.ply", sphere[sphere[:, 0] > -0.3], normals=sphere[sphere[:, 0] > -0.3])
    write_ply(root / "half_b.ply", sphere[sphere[:, 0] < 0.3], normals=sphere[sphere[:, 0] < 0.3])
    assert cli.main(["export", str(cap), "--format", "middlebury",
                     "--out", str(root / "mb")]) == 0
    return root


def _commands(d, out):
    """(argv, output name) of every command that writes, with ``d`` the inputs' folder."""
    return {
        "reconstruct": ["reconstruct", f"{d}/cap", "--method", "ssd", "--out", out],
        "stereo": ["stereo", f"{d}/left.png", f"{d}/right.png", "--max-disp", "4",
                   "--out", out + ".pfm"],
        "evaluate": ["evaluate", f"{d}/disp.pfm", f"{d}/gt.pfm", "--error-image", out + ".png"],
        "export-colmap": ["export", f"{d}/cap", "--format", "colmap", "--out", out],
        "export-nerfstudio": ["export", f"{d}/cap", "--format", "nerfstudio", "--out", out],
        "export-middlebury": ["export", f"{d}/cap", "--format", "middlebury", "--out", out],
        "import-capture": ["import-capture", f"{d}/mb", "--out", out],
        "align": ["align", f"{d}/a.ply", f"{d}/b.ply", "--out", out + ".ply"],
        "mesh": ["mesh", f"{d}/sphere.ply", "--set", "depth=5", "--out", out + ".ply"],
        "merge": ["merge", f"{d}/half_a.ply", f"{d}/half_b.ply", "--set", "resolution=32",
                  "--out", out + ".ply"],
    }


@pytest.fixture
def work(tmp_path, inputs, monkeypatch):
    shutil.copytree(inputs, tmp_path / "data")
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    return tmp_path


def _run(capsys, argv):
    code = cli.main(argv)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("existing", [False, True], ids=["new", "replacing"])
@pytest.mark.parametrize("name", list(_commands("d", "o")))
def test_every_writer_survives_a_failing_disk_at_every_write(work, capsys, monkeypatch, name,
                                                             existing):
    out = str(work / "cwd" / "out")
    argv = _commands(work / "data", out)[name]
    if existing:  # an earlier output, which --force would replace: it must stay as it was
        code, err = _run(capsys, argv)
        assert code == 0, err
        argv = argv + ["--force"]
    counter = FaultyFS(work)
    with monkeypatch.context() as m:
        counter.install(m)
        code, err = _run(capsys, argv)
    assert code == 0, err
    total = counter.count
    assert total >= 3, total  # a folder or temporary file, its data, the rename at least
    if not existing:  # the clean run's output goes: the runs below start without one
        shutil.rmtree(out, ignore_errors=True)
        for ext in (".pfm", ".png", ".ply", ".merge.json"):
            if os.path.exists(out + ext):
                os.unlink(out + ext)
    before = tree(work)
    for code_ in CODES:
        for n in range(1, total + 1):
            faulty = FaultyFS(work, n, code_)
            with monkeypatch.context() as m:
                faulty.install(m)
                code, err = _run(capsys, argv)
            where = f"{name} {errno.errorcode[code_]} at write {n}/{total}"
            assert faulty.failed, where
            lines = [ln for ln in err.strip().splitlines() if not PROGRESS.match(ln)]
            assert code == 2 and len(lines) == 1, (where, err)
            assert lines[0].startswith("scanlab: error: ") and "Traceback" not in err, where
            assert os.strerror(code_) in lines[0] and str(work) in lines[0], (where, lines[0])
            assert tree(work) == before, where


def test_the_capture_writer_survives_a_failing_disk_at_every_write(tmp_path, monkeypatch):
    """The writer a Blender capture uses (images, ground truth, capture.json), with a capture
    already in place that ``overwrite`` would replace."""
    from scanlab.core.capture import Capture
    out = tmp_path / "capture"
    _stereo_capture_folder(out)
    before = tree(tmp_path)

    def write():
        from scanlab.core.capture import CaptureWriter
        from .test_stereo_synth import capture
        cap = capture(width=64, height=48, focal=80.0)
        with CaptureWriter(out, rig=cap.rig, rig_params=cap.rig_params, overwrite=True) as w:
            for cam in cap.cameras:
                w.add_camera(cam)
            for i, fr in enumerate(cap.frames):
                w.add_frame(fr["camera"], cap.image(i), name=fr["camera"])
            w.add_ground_truth(cap.cameras[0].name, depth=np.ones((48, 64), np.float32),
                               mask=np.ones((48, 64), bool))
            lo, hi = cap.bounds
            w.set_object("plane", lo, hi, surface_points=np.random.default_rng(0).random((50, 3)))

    counter = FaultyFS(tmp_path)
    with monkeypatch.context() as m:
        counter.install(m)
        write()
    total = counter.count
    assert total >= 10, total
    Capture.load(out)  # the clean run wrote a capture that loads
    shutil.rmtree(out)
    _stereo_capture_folder(out)
    assert tree(tmp_path) == before
    for code_ in CODES:
        for n in range(1, total + 1):
            faulty = FaultyFS(tmp_path, n, code_)
            where = f"{errno.errorcode[code_]} at write {n}/{total}"
            with monkeypatch.context() as m:
                faulty.install(m)
                with pytest.raises(OutputError) as info:
                    write()
            assert faulty.failed, where
            assert os.strerror(code_) in str(info.value) and str(out) in str(info.value), \
                (where, str(info.value))
            assert tree(tmp_path) == before, where
