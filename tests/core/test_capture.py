"""Capture folder: round trip, atomic writes, validation naming the field."""

import json
import os

import numpy as np
import pytest

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.capture import Capture, CaptureWriter
from scanlab.core.errors import CaptureError, ScanLabError


def _camera(name="left", eye=(0, -2, 0.5)):
    R, t = look_at(eye, (0, 0, 0))
    return Camera(name, 32, 24, intrinsics(32, 24, 40.0), R, t)


def _write(folder, **kw):
    rng = np.random.default_rng(0)
    img = rng.random((24, 32, 3)).astype(np.float32)
    depth = np.full((24, 32), 2.0, np.float32)
    depth[0, 0] = np.nan
    with CaptureWriter(folder, rig="stereo", **kw) as w:
        w.add_camera(_camera())
        w.add_frame("left", img)
        w.add_ground_truth("left", depth=depth, mask=depth > 0)
        w.set_object("cube", [-1, -1, -1], [1, 1, 1], surface_points=rng.random((10, 3)))
    return img, depth


def test_round_trip(tmp_path):
    img, depth = _write(tmp_path / "cap")
    cap = Capture.load(tmp_path / "cap")
    assert cap.rig == "stereo"
    cam = cap.camera("left")
    np.testing.assert_allclose(cam.K, _camera().K)
    np.testing.assert_allclose(cap.image(0), img, atol=0)  # EXR float32 is lossless
    d = cap.gt("left", "depth")
    assert np.isnan(d[0, 0]) and d[1, 1] == 2.0
    assert cap.gt("left", "mask").sum() == 24 * 32 - 1
    assert cap.diagonal == pytest.approx(np.sqrt(12))
    doc = json.loads((tmp_path / "cap" / "capture.json").read_text())
    assert {"name", "width", "height", "K", "R", "t"} <= set(doc["cameras"][0])


def test_never_overwrites_and_interrupt_leaves_nothing(tmp_path):
    _write(tmp_path / "cap")
    before = (tmp_path / "cap" / "capture.json").read_bytes()
    with pytest.raises(ScanLabError, match="already exists"):
        _write(tmp_path / "cap")
    with pytest.raises(RuntimeError):
        with CaptureWriter(tmp_path / "cap", rig="stereo", overwrite=True) as w:
            w.add_camera(_camera())
            raise RuntimeError("interrupted")
    assert (tmp_path / "cap" / "capture.json").read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["cap"]


def test_projection_round_trip():
    cam = _camera()
    X = np.array([[0.1, 0.2, 0.3], [-0.2, 0.1, 0.0]])
    uv, z = cam.project(X)
    o, d = cam.pixel_rays(uv)
    np.testing.assert_allclose(o + d * z[:, None], X, atol=1e-9)


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.pop("version"), "version"),
    (lambda d: d.update(version=99), "newer"),
    (lambda d: d["cameras"][0].pop("K"), "K"),
    (lambda d: d["cameras"][0].update(K=[[1, 0], [0, 1]]), "K"),
    (lambda d: d["cameras"][0].update(width="wide"), "width"),
    (lambda d: d["frames"][0].update(image="../../etc/passwd"), r"\.\."),
    (lambda d: d["frames"][0].update(image="/etc/passwd"), "absolute"),
    (lambda d: d["frames"][0].update(camera="nobody"), "camera"),
    (lambda d: d.update(cameras=[]), "cameras"),
])
def test_malformed_capture_names_the_field(tmp_path, edit, field):
    _write(tmp_path / "cap")
    path = tmp_path / "cap" / "capture.json"
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(CaptureError, match=field):
        Capture.load(tmp_path / "cap")


def test_symlink_escape_is_refused(tmp_path):
    _write(tmp_path / "cap")
    (tmp_path / "secret.exr").write_bytes(b"x")
    os.symlink(tmp_path / "secret.exr", tmp_path / "cap" / "images" / "link.exr")
    path = tmp_path / "cap" / "capture.json"
    doc = json.loads(path.read_text())
    doc["frames"][0]["image"] = "images/link.exr"
    path.write_text(json.dumps(doc))
    with pytest.raises(CaptureError, match="outside"):
        Capture.load(tmp_path / "cap")


def test_every_package_is_declared_in_pyproject():
    """A non-editable install must carry every subpackage of the extension."""
    import pathlib
    import tomllib
    root = pathlib.Path(__file__).resolve().parents[2]
    declared = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"scanlab"}
    for init in root.glob("**/__init__.py"):
        rel = init.parent.relative_to(root)
        if rel.parts and rel.parts[0] in ("addon", "core", "operators"):
            found.add(".".join(("scanlab",) + rel.parts))
    assert found <= declared, sorted(found - declared)


def test_folder_lock_refuses_a_live_holder_and_takes_over_a_dead_one(tmp_path):
    import subprocess
    import sys
    from scanlab.core.io.atomic import _host, folder_lock
    with folder_lock(tmp_path) as path:
        assert open(path).read().split() == [_host(), str(os.getpid())]
        with pytest.raises(ScanLabError, match="in use by another ScanLab run"):
            with folder_lock(tmp_path):
                pass
    assert not os.path.exists(path)  # released
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    with open(path, "w") as f:  # left by a killed run of this machine
        f.write(f"{_host()} {dead}\n")
    with folder_lock(tmp_path):
        assert open(path).read().split()[1] == str(os.getpid())
    with open(path, "w") as f:  # another machine's run on a shared folder is respected
        f.write("some-other-host 1\n")
    with pytest.raises(ScanLabError, match="some-other-host"):
        with folder_lock(tmp_path):
            pass
