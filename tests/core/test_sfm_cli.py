"""``scanlab sfm``: structure from motion on a folder of PNG frames, against the synthetic truth."""

import json
import os

import numpy as np
import pytest

from scanlab.jobs import cli
from scanlab.core.io.exchange import read_colmap_cameras
from scanlab.core.io.images import write_png
from scanlab.core.sfm.colmap import read_colmap_points
from scanlab.core.sfm.geometry import pose_errors, similarity_to_truth
from ..scenes.sfm import render_orbit_capture

FOCAL_PX = 300.0


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """24 frames, 200x150, of the textured sphere (15 degrees apart) as 8-bit PNG files, and
    the true capture."""
    cap = render_orbit_capture(frames=24, width=200, height=150, focal_px=FOCAL_PX, seed=3)
    folder = tmp_path_factory.mktemp("sfm_frames")
    for i in range(len(cap.frames)):                      # loop over frames
        write_png(str(folder / f"view_{i:03d}.png"), cap.image(i, gray=True))
    return str(folder), cap


def _errors(out, cap):
    """Rotation errors (deg) and centre errors (fraction of the orbit diameter) of the written
    COLMAP model after the best similarity onto the true cameras."""
    cams = read_colmap_cameras(os.path.join(out, "sparse"))
    assert [c.name for c in cams] == [f"view_{i:03d}.png" for i in range(len(cap.frames))]
    Rs, ts = np.array([c.R for c in cams]), np.array([c.t for c in cams])
    Rt, tt = np.array([c.R for c in cap.cameras]), np.array([c.t for c in cap.cameras])
    sim = similarity_to_truth(Rs, ts, Rt, tt)
    rot, cerr = pose_errors(Rs, ts, Rt, tt, sim)
    centres = -np.einsum("fji,fj->fi", Rt, tt)
    diameter = np.max(np.linalg.norm(centres[:, None] - centres[None], axis=2))
    return cams, rot, cerr / diameter, sim


def test_sfm_with_known_focal_recovers_the_orbit(frames, tmp_path, capsys):
    folder, cap = frames
    out = str(tmp_path / "run")
    assert cli.main(["sfm", folder, "--out", out, "--focal-px", str(FOCAL_PX)]) == 0
    assert {"sparse", "result.ply", "metrics.json"} <= set(os.listdir(out))
    cams, rot, cfrac, sim = _errors(out, cap)
    # measured on these PNG frames: 0.56 deg mean, 1.09 max, 0.34 % of the diameter centres
    assert rot.mean() < 1.0 and rot.max() < 2.0
    assert cfrac.mean() < 0.01
    np.testing.assert_allclose(cams[0].K[0, 0], FOCAL_PX, rtol=1e-9)
    # the sparse points, mapped by the same similarity, lie on the sphere of radius 0.6 m
    pts, _ = read_colmap_points(os.path.join(out, "sparse"))
    r = np.linalg.norm(sim["scale"] * pts @ sim["rotation"].T + sim["translation"], axis=1)
    assert abs(np.median(r) - 0.6) < 0.02
    metrics = json.load(open(os.path.join(out, "metrics.json"), encoding="utf-8"))
    assert metrics["method"] == "bundle_adjustment" and "surface" not in metrics
    assert "rotation_error_deg_mean" not in metrics["cameras"]      # no ground truth
    assert metrics["cameras"]["frames_placed"] == len(cap.frames)
    # an existing output is kept without --force
    assert cli.main(["sfm", folder, "--out", out, "--focal-px", "300"]) == 2
    assert "--force" in capsys.readouterr().err


def test_sfm_estimates_the_focal_length(frames, tmp_path):
    folder, cap = frames
    out = str(tmp_path / "run")
    assert cli.main(["sfm", folder, "--out", out, "--estimate-focal"]) == 0
    cams, rot, cfrac, _ = _errors(out, cap)
    # measured on these PNG frames: f 282.5 px (true 300), 0.47 deg mean rotation, 0.30 %
    assert abs(cams[0].K[0, 0] / FOCAL_PX - 1) < 0.12
    assert rot.mean() < 1.0 and cfrac.mean() < 0.01


def test_sfm_factorization_method(frames, tmp_path):
    folder, cap = frames
    out = str(tmp_path / "run")
    assert cli.main(["sfm", folder, "--out", out, "--focal-px", str(FOCAL_PX),
                     "--method", "factorization"]) == 0
    _, rot, cfrac, _ = _errors(out, cap)
    # measured on these PNG frames: 0.55 deg mean, 1.00 max, 0.31 % centres
    assert rot.mean() < 1.0 and cfrac.mean() < 0.01


def _one_line_error(argv, capsys, needle):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err


def test_sfm_input_errors_are_one_line(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    out = str(tmp_path / "out")
    _one_line_error(["sfm", str(empty), "--out", out, "--focal-px", "300"], capsys,
                    "0 PNG/JPEG images")
    _one_line_error(["sfm", str(tmp_path / "nowhere"), "--out", out, "--focal-px", "300"],
                    capsys, "does not exist")
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for i, shape in enumerate([(48, 64), (48, 64), (40, 64)]):
        write_png(str(mixed / f"f{i}.png"), np.full(shape, 0.5))
    _one_line_error(["sfm", str(mixed), "--out", out, "--focal-px", "300"], capsys,
                    "f2.png is 64x40 but f0.png is 64x48")
    broken = tmp_path / "broken"
    broken.mkdir()
    for i in range(3):
        write_png(str(broken / f"f{i}.png"), np.full((48, 64), 0.5))
    (broken / "f1.jpg").write_bytes(b"not a jpeg")
    _one_line_error(["sfm", str(broken), "--out", out, "--focal-px", "300"], capsys,
                    "f1.jpg is not a readable JPG image")
    plain = tmp_path / "plain"                        # PNG files: no EXIF focal length
    plain.mkdir()
    for i in range(3):
        write_png(str(plain / f"f{i}.png"), np.full((48, 64), 0.5))
    _one_line_error(["sfm", str(plain), "--out", out], capsys, "no EXIF focal length")
    _one_line_error(["sfm", str(plain), "--out", out], capsys, "--focal-px")
    _one_line_error(["sfm", str(broken), "--out", out, "--focal-px", "-5"], capsys,
                    "positive")
    assert not os.path.exists(out)


def test_camera_paths_image_draws_both_paths_from_above():
    from scanlab.jobs.demo import camera_paths_image
    true = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    rec = np.array([[0.0, 1.0, 1.0], [1.0, 1.0, 1.0], [np.nan] * 3])
    size, margin = 120, 10
    img = camera_paths_image(true, rec, size=size, margin=margin)
    assert img.shape == (size, size, 3)
    lo, hi = margin, size - 1 - margin                 # the unit square fills the inner box
    # world +y is up in the picture: the true path (y = 0) is the bottom edge, green
    green, red = np.array([0, 160, 0]) / 255, np.array([220, 0, 0]) / 255
    for row, col, colour in ((hi, lo, green), (hi, hi, green), (lo, lo, red), (lo, hi, red)):
        np.testing.assert_allclose(img[row, col], colour, atol=0.02)   # the dot's centre
    assert np.all(img[size // 2, size // 2] == 1.0)       # nothing drawn between the paths


def test_an_image_not_placed_is_named_with_its_reason(frames, tmp_path, capsys):
    """A photo of something else among the frames: left out, and said so by name, with why, in
    the output and in metrics.json."""
    import shutil
    folder, cap = frames
    mixed = tmp_path / "mixed"
    shutil.copytree(folder, mixed)
    write_png(str(mixed / "view_012.png"), np.random.default_rng(0).random((150, 200)))
    out = str(tmp_path / "run")
    assert cli.main(["sfm", str(mixed), "--out", out, "--focal-px", str(FOCAL_PX)]) == 0
    printed = capsys.readouterr().out
    metrics = json.load(open(os.path.join(out, "metrics.json"), encoding="utf-8"))
    missing = metrics["cameras"]["images_not_placed"]
    assert [m["image"] for m in missing] == ["view_012.png"]
    assert metrics["cameras"]["frames_placed"] == len(cap.frames) - 1
    assert "reconstructed points" in missing[0]["reason"]
    assert f"not placed: view_012.png: {missing[0]['reason']}" in printed
    assert f"{len(cap.frames) - 1} of {len(cap.frames)} images placed" in printed
