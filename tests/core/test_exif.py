"""EXIF of photographs: the focal length and orientation structure from motion reads."""

import math
import struct

import numpy as np
import pytest

from scanlab.core.io.exif import focal_px_from_exif, read_exif, upright_transform


def _tiff(entries0, exif_entries):
    """Little-endian TIFF bytes: IFD0 (with a pointer to the Exif IFD) and the Exif IFD.
    ``entries``: (tag, type, value) with type 3 SHORT, 4 LONG or 5 RATIONAL (num, den)."""
    def ifd(entries, start, next_data):
        head = struct.pack("<H", len(entries))
        body, data = b"", b""
        data_at = start + 2 + 12 * len(entries) + 4
        for tag, typ, val in entries:
            if typ == 5:
                body += struct.pack("<HHII", tag, typ, 1, data_at + len(data))
                data += struct.pack("<II", *val)
            elif typ == 3:
                body += struct.pack("<HHIHH", tag, typ, 1, val, 0)
            else:
                body += struct.pack("<HHII", tag, typ, 1, val)
        return head + body + struct.pack("<I", next_data) + data
    exif_ifd_at = 8 + 2 + 12 * (len(entries0) + 1) + 4 + 8 * sum(t == 5 for _, t, _ in entries0)
    first = ifd(list(entries0) + [(0x8769, 4, exif_ifd_at)], 8, 0)
    assert len(first) + 8 == exif_ifd_at
    return b"II*\x00" + struct.pack("<I", 8) + first + ifd(exif_entries, exif_ifd_at, 0)


def _jpeg_with_exif(path, image, tiff):
    import cv2
    ok, buf = cv2.imencode(".jpg", (np.clip(image, 0, 1) * 255).astype(np.uint8))
    assert ok
    data = buf.tobytes()
    app1 = b"Exif\x00\x00" + tiff
    path.write_bytes(data[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + data[2:])


def test_focal_length_and_orientation_from_exif(tmp_path):
    img = np.random.default_rng(0).random((30, 40))
    p = tmp_path / "a.jpg"
    _jpeg_with_exif(p, img, _tiff([(0x0112, 3, 6)], [(0xA405, 3, 28), (0x920A, 5, (399, 100))]))
    e = read_exif(p)
    assert e["orientation"] == 6 and e["focal_35mm"] == 28
    assert e["focal_mm"] == pytest.approx(3.99)
    # 35 mm equivalent, scaled by the diagonal (36 x 24 mm: 43.27 mm)
    assert focal_px_from_exif(e, 40, 30) == pytest.approx(28 / math.hypot(36, 24) * 50.0)
    # without the 35 mm figure: focal length x the sensor's pixels per mm (1000 px per cm),
    # referred to the camera's own 4000 px width when the file was downscaled to 40 px
    q = tmp_path / "b.jpg"
    _jpeg_with_exif(q, img, _tiff([], [(0x920A, 5, (4, 1)), (0xA20E, 5, (1000, 1)),
                                       (0xA210, 3, 3), (0xA002, 4, 4000)]))
    assert focal_px_from_exif(read_exif(q), 40, 30) == pytest.approx(4 * 100 * 40 / 4000)
    # no EXIF, a PNG, a broken segment: no focal length, never an error
    assert read_exif(tmp_path / "missing.jpg") == {}
    r = tmp_path / "c.jpg"
    r.write_bytes(p.read_bytes()[:40])
    assert focal_px_from_exif(read_exif(r), 40, 30) is None


@pytest.mark.parametrize("orientation, k", [(6, -1), (8, 1), (3, 2), (1, 0)])
def test_upright_transform_matches_the_turned_pixels(orientation, k):
    H, W = 5, 7
    stored = np.arange(H * W, dtype=float).reshape(H, W)
    Q, pixel, size, kk = upright_transform(orientation, W, H)
    assert kk == k
    up = np.rot90(stored, k)
    assert (up.shape[1], up.shape[0]) == size
    vv, uu = np.mgrid[0:H, 0:W]
    uv = np.stack([uu.ravel(), vv.ravel()], 1).astype(float)
    u2, v2 = pixel(uv).T.astype(int)
    np.testing.assert_array_equal(up[v2, u2], stored.ravel())
    # Q turns the camera axes the same way: a stored ray through pixel (u, v) with the
    # principal point at the centre becomes the upright ray through the turned pixel
    c = np.array([(W - 1) / 2, (H - 1) / 2])
    c2 = np.array([(size[0] - 1) / 2, (size[1] - 1) / 2])
    ray = np.column_stack([uv - c, np.ones(len(uv))])
    turned = ray @ Q.T
    np.testing.assert_allclose(turned[:, :2] + c2, pixel(uv), atol=1e-9)


def test_image_sequence_takes_the_focal_length_from_exif(tmp_path):
    from scanlab.core.io.exchange import read_image_sequence
    rng = np.random.default_rng(1)
    for i, orient in enumerate((6, 1, 6)):
        _jpeg_with_exif(tmp_path / f"{i}.jpg", rng.random((30, 40)),
                        _tiff([(0x0112, 3, orient)], [(0xA405, 3, 28)]))
    cap = read_image_sequence(tmp_path)
    assert cap.cameras[0].K[0, 0] == pytest.approx(28 / math.hypot(36, 24) * 50.0)
    assert cap.rig_params["focal_source"] == "exif" and cap.rig_params["known_intrinsics"]
    assert cap.meta["exif_orientation"] == [6, 1, 6]
    assert read_image_sequence(tmp_path, focal_px=33.0).rig_params["focal_source"] == "given"
    from scanlab.core.errors import InputError
    from scanlab.core.io.images import write_png
    for i in range(3):
        (tmp_path / f"{i}.jpg").unlink()
        write_png(tmp_path / f"{i}.png", rng.random((30, 40)))
    with pytest.raises(InputError, match="no EXIF focal length"):
        read_image_sequence(tmp_path)
