"""Exports load back: COLMAP cameras match the capture; Middlebury export and import round-trip."""

import json

import numpy as np
import pytest

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.capture import Capture, CaptureWriter
from scanlab.core.errors import CaptureError
from scanlab.core.io.exchange import (export_capture, import_capture, read_colmap_cameras,
                                      read_middlebury_calib)


@pytest.fixture(scope="module")
def stereo_capture(tmp_path_factory):
    root = tmp_path_factory.mktemp("cap") / "capture"
    rng = np.random.default_rng(2)
    R, t = look_at((0.0, -3.0, 0.5), (0.0, 0.0, 0.5))
    left = Camera("left", 40, 30, intrinsics(40, 30, 50.0), R, t)
    b = 0.2
    right = Camera("right", 40, 30, left.K, R, t - np.array([b, 0.0, 0.0]))
    depth = (2.5 + rng.random((30, 40))).astype(np.float32)
    depth[:3] = np.nan
    with CaptureWriter(root, rig="stereo") as w:
        w.add_camera(left)
        w.add_camera(right)
        w.add_frame("left", rng.random((30, 40, 3)))
        w.add_frame("right", rng.random((30, 40, 3)))
        w.add_ground_truth("left", depth=depth)
    return root, depth, b


def test_colmap_cameras_match_the_capture(stereo_capture, tmp_path):
    root, _, _ = stereo_capture
    out = export_capture(root, "colmap", tmp_path / "colmap")
    cams = {c.name: c for c in read_colmap_cameras(out)}
    for cam in Capture.load(root).cameras:
        back = cams[cam.name]
        np.testing.assert_allclose(back.K, cam.K, atol=1e-9)
        np.testing.assert_allclose(back.R, cam.R, atol=1e-9)
        np.testing.assert_allclose(back.t, cam.t, atol=1e-9)
        assert (tmp_path / "colmap" / "images" / f"{cam.name}.png").exists()


def test_nerfstudio_transforms_put_cameras_at_their_centres(stereo_capture, tmp_path):
    root, _, _ = stereo_capture
    out = export_capture(root, "nerfstudio", tmp_path / "ns")
    doc = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    cap = Capture.load(root)
    for fr, cam in zip(doc["frames"], cap.cameras):
        M = np.array(fr["transform_matrix"])
        np.testing.assert_allclose(M[:3, 3], cam.center, atol=1e-9)
        # OpenGL camera looks down its -Z: the third column is minus the viewing direction
        np.testing.assert_allclose(-M[:3, 2], cam.forward, atol=1e-9)


def test_middlebury_round_trip(stereo_capture, tmp_path):
    root, depth, b = stereo_capture
    mb = export_capture(root, "middlebury", tmp_path / "mb")
    calib = read_middlebury_calib(tmp_path / "mb" / "calib.txt")
    assert calib["baseline"] == pytest.approx(b * 1000)
    back = Capture.load(import_capture(mb, tmp_path / "back"))
    z = back.gt("left", "depth")
    ok = np.isfinite(depth)
    np.testing.assert_allclose(z[ok], depth[ok], rtol=1e-5)
    assert np.isnan(z[~ok]).all()
    c = back.cameras
    assert np.linalg.norm(c[0].center - c[1].center) == pytest.approx(b)


def test_converging_pair_is_refused_for_middlebury(tmp_path):
    R1, t1 = look_at((-0.2, -3, 0), (0, 0, 0))
    R2, t2 = look_at((0.2, -3, 0), (0, 0, 0))
    with CaptureWriter(tmp_path / "c", rig="stereo") as w:
        w.add_camera(Camera("left", 8, 6, intrinsics(8, 6, 10), R1, t1))
        w.add_camera(Camera("right", 8, 6, intrinsics(8, 6, 10), R2, t2))
        w.add_frame("left", np.zeros((6, 8)))
        w.add_frame("right", np.zeros((6, 8)))
    with pytest.raises(CaptureError, match="rectified"):
        export_capture(tmp_path / "c", "middlebury", tmp_path / "mb")
    assert not (tmp_path / "mb").exists()


def test_import_photos_with_calibration_json(tmp_path):
    from scanlab.core.io.images import write_png
    photos = tmp_path / "photos"
    photos.mkdir()
    write_png(photos / "a.png", np.full((6, 8), 0.5))
    R, t = look_at((0, -3, 0), (0, 0, 0))
    cal = {"rig": "ring", "cameras": [{"name": "a", "image": "a.png",
                                       "K": intrinsics(8, 6, 10).tolist(), "R": R.tolist(),
                                       "t": t.tolist()}]}
    (photos / "calibration.json").write_text(json.dumps(cal))
    cap = Capture.load(import_capture(photos, tmp_path / "cap"))
    assert cap.rig == "ring" and cap.camera("a").width == 8
    assert cap.image(0).shape == (6, 8)
    cal["cameras"][0]["image"] = "../secret.png"
    (photos / "calibration.json").write_text(json.dumps(cal))
    with pytest.raises(CaptureError, match=r"\.\."):
        import_capture(photos, tmp_path / "cap2")
    assert not (tmp_path / "cap2").exists()


def _middlebury_folder(src, dst, doffs=7.5):
    """A Middlebury 2014 folder (im0, im1, calib.txt with doffs/ndisp/vmin/vmax, disp0.pfm)
    made of one of the reference pairs of tests/data."""
    import shutil
    from scanlab.core.io.images import read_image
    from scanlab.core.io.pfm import read_pfm
    dst.mkdir()
    shutil.copy(src / "left.png", dst / "im0.png")
    shutil.copy(src / "right.png", dst / "im1.png")
    shutil.copy(src / "disp_left.pfm", dst / "disp0.pfm")
    h, w = read_image(src / "left.png").shape[:2]
    gt = read_pfm(src / "disp_left.pfm")
    known = gt[np.isfinite(gt)]
    f, cx, cy = 500.0, (w - 1) / 2, (h - 1) / 2
    (dst / "calib.txt").write_text(
        f"cam0=[{f} 0 {cx}; 0 {f} {cy}; 0 0 1]\ncam1=[{f} 0 {cx + doffs}; 0 {f} {cy}; 0 0 1]\n"
        f"doffs={doffs}\nbaseline=160.0\nwidth={w}\nheight={h}\nndisp=64\nisint=0\n"
        f"vmin={known.min()}\nvmax={known.max()}\n")
    return gt


@pytest.mark.parametrize("pair, bound", [("middlebury-tsukuba", 16.0),
                                         ("middlebury-cones", 23.0)])
def test_middlebury_folder_is_used_as_it_is(pair, bound, data_dir, tmp_path, capsys):
    """A Middlebury folder through import-capture + reconstruct: no resampling (cameras differ
    by cx only), the range from vmin/vmax, the disparity in the folder's own convention: the
    same bad-pixel rate as `scanlab stereo` on its two images, scored against disp0.pfm."""
    from scanlab.core.io.pfm import read_pfm
    from scanlab.jobs.cli import main
    src = data_dir / pair
    folder = tmp_path / "mb"
    gt = _middlebury_folder(src, folder)
    known = gt[np.isfinite(gt)]
    lo, hi = int(np.floor(known.min())), int(np.ceil(known.max()))
    assert main(["import-capture", str(folder), "--out", str(tmp_path / "cap")]) == 0
    cap = Capture.load(tmp_path / "cap")
    assert cap.rig_params["disparity_range"] == [lo, hi]
    assert main(["reconstruct", str(tmp_path / "cap"), "--method", "ssd",
                 "--out", str(tmp_path / "rec")]) == 0
    metrics = json.loads((tmp_path / "rec" / "metrics.json").read_text())
    assert main(["stereo", str(folder / "im0.png"), str(folder / "im1.png"), "--method", "ssd",
                 "--min-disp", str(lo), "--max-disp", str(hi),
                 "--out", str(tmp_path / "stereo.pfm")]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "rec" / "disparity.pfm"), str(folder / "disp0.pfm"),
                 "--error-image", str(tmp_path / "e.png")]) == 0
    printed = capsys.readouterr().out
    rec = read_pfm(tmp_path / "rec" / "disparity.pfm")
    ref = read_pfm(tmp_path / "stereo.pfm")
    ok = np.isfinite(gt)

    def bad(d):
        return float(np.mean(~(np.abs(d[ok] - gt[ok]) <= 1.0)) * 100)

    # every pixel has its estimate in the folder's frame (no column or row lost to resampling)
    assert np.isfinite(rec).mean() == pytest.approx(np.isfinite(ref).mean(), abs=1e-3)
    assert bad(rec) == pytest.approx(bad(ref), abs=0.05)
    assert f"bad {bad(rec):6.2f} %" in printed
    # against disp0.pfm directly: ssd measured 14.23 % (Tsukuba) and 21.01 % (Cones) bad over
    # all known pixels, the same as `scanlab stereo`; a frame shifted by doffs would be ~100 %
    assert bad(rec) < bound
    assert metrics["stereo"] == {"rectified": False, "min_disparity": lo, "max_disparity": hi}


def test_middlebury_disparity_range_from_calib():
    """vmin/vmax when stated (tight), else 0 .. ndisp - 1; always inside the image width."""
    from scanlab.core.io.exchange import middlebury_disparity_range
    assert middlebury_disparity_range({"ndisp": 64.0}, 400) == (0, 63)
    assert middlebury_disparity_range({"ndisp": 290.0, "vmin": 23.4, "vmax": 220.2}, 700) \
        == (23, 221)
    assert middlebury_disparity_range({"ndisp": 900.0}, 400) == (0, 399)
    assert middlebury_disparity_range({}, 400) is None
