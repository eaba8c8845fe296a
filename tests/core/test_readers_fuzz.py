"""Readers never fail with anything but ScanLabError, and never allocate a declared huge size.

Property-based (hypothesis): random and truncated bytes, wrong types in capture.json, huge
sizes declared in PLY / PFM headers.
"""

import json
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from scanlab.core.capture import Capture
from scanlab.core.errors import ScanLabError
from scanlab.core.io.images import read_image
from scanlab.core.io.pfm import read_pfm, write_pfm
from scanlab.core.io.ply import read_ply, write_ply

FUZZ = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


def _loads_or_scanlab_error(reader, path):
    """The reader's result, or None when it raised a ScanLabError."""
    try:
        return reader(path)
    except ScanLabError:
        return None


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    d = tmp_path_factory.mktemp("samples")
    rng = np.random.default_rng(1)
    write_pfm(d / "a.pfm", rng.random((7, 9)).astype(np.float32))
    write_ply(d / "a.ply", rng.random((20, 3)), colors=rng.random((20, 3)),
              faces=[[0, 1, 2], [3, 4, 5]])
    (d / "b.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                             "property float y\nproperty float z\nelement face 1\n"
                             "property list uchar int vertex_indices\nend_header\n"
                             "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    return d


def _assert_same_read(got, want):
    assert got is not None, "a valid file was refused"
    if isinstance(want, dict):
        assert got.keys() == want.keys()
        for k in want:
            _assert_same_read(got[k], want[k])
    elif isinstance(want, np.ndarray):
        np.testing.assert_array_equal(got, want)
    else:
        assert got == want


def test_the_fuzzed_samples_are_valid(samples):
    """The files the fuzz tests cut and corrupt load as written, so a reader that refused
    everything would fail here rather than pass the fuzz tests."""
    rng = np.random.default_rng(1)
    np.testing.assert_array_equal(read_pfm(samples / "a.pfm"),
                                  rng.random((7, 9)).astype(np.float32))
    a = read_ply(samples / "a.ply")
    np.testing.assert_allclose(a["points"], rng.random((20, 3)), atol=1e-6)
    assert np.asarray(a["faces"]).tolist() == [[0, 1, 2], [3, 4, 5]]
    b = read_ply(samples / "b.ply")
    np.testing.assert_array_equal(b["points"], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert np.asarray(b["faces"]).tolist() == [[0, 1, 2]]


@FUZZ
@given(data=st.binary(max_size=400))
def test_random_bytes(tmp_path, data):
    for name, reader in (("x.pfm", read_pfm), ("x.ply", read_ply), ("x.png", read_image),
                         ("x.exr", read_image)):
        p = tmp_path / name
        p.write_bytes(data)
        _loads_or_scanlab_error(reader, p)


@FUZZ
@given(cut=st.integers(min_value=0, max_value=2000), flip=st.integers(min_value=0, max_value=255))
def test_truncated_and_corrupted_files(tmp_path, samples, cut, flip):
    for name, reader in (("a.pfm", read_pfm), ("a.ply", read_ply), ("b.ply", read_ply)):
        raw = bytearray((samples / name).read_bytes())
        p = tmp_path / name
        p.write_bytes(bytes(raw[:cut]))
        got = _loads_or_scanlab_error(reader, p)
        if cut >= len(raw):  # the whole file: it still loads, as it was written
            _assert_same_read(got, reader(samples / name))
        if raw:
            raw[cut % len(raw)] = flip
            p.write_bytes(bytes(raw))
            _loads_or_scanlab_error(reader, p)


def _npy_header(shape, descr="<f4"):
    import io
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False,
                                               "shape": shape})
    return buf.getvalue()


def _ground_truth_array(path):
    """What Capture.gt uses for a .npy / .pfm / image ground-truth file."""
    from scanlab.core.capture import _read_float
    return _read_float(str(path))


@pytest.mark.parametrize("header", [_npy_header((20000, 20000)),
                                    _npy_header((10 ** 6, 10 ** 6), "<f8"),
                                    _npy_header((3,), "|O")], ids=["1.5GB", "7TB", "pickle"])
def test_huge_or_pickled_npy_ground_truth_is_refused_without_allocating(tmp_path, header):
    p = tmp_path / "gt.npy"
    p.write_bytes(header + b"\0" * 64)
    tracemalloc.start()
    with pytest.raises(ScanLabError, match="gt.npy is not a readable .npy array"):
        _ground_truth_array(p)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 50 * 1024 * 1024  # np.load allocated the declared 1.5 GB (20000^2 float32)


@FUZZ
@given(data=st.binary(max_size=300))
def test_npy_ground_truth_random_bytes(tmp_path, data):
    p = tmp_path / "gt.npy"
    p.write_bytes(data)
    _loads_or_scanlab_error(_ground_truth_array, p)
    p.write_bytes(_npy_header((4, 4)) + data)
    got = _loads_or_scanlab_error(_ground_truth_array, p)
    if len(data) == 64:  # exactly the 16 float32 the header declares: a valid array
        np.testing.assert_array_equal(got, np.frombuffer(data, "<f4").reshape(4, 4))


@pytest.mark.parametrize("header, reader, name", [
    (b"Pf\n200000 200000\n-1.0\n", read_pfm, "h.pfm"),
    (b"PF\n99999999 99999999\n-1.0\n", read_pfm, "h.pfm"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\n"
     b"property float y\nproperty float z\nend_header\n", read_ply, "h.ply"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 100000000\nproperty double x\n"
     b"property double y\nproperty double z\nend_header\n", read_ply, "h.ply"),
    (b"ply\nformat ascii 1.0\nelement vertex 100000000\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n1 2 3\n", read_ply, "h.ply"),
])
def test_huge_declared_sizes_are_refused_without_allocating(tmp_path, header, reader, name):
    p = tmp_path / name
    p.write_bytes(header + b"\0" * 64)
    tracemalloc.start()
    with pytest.raises(ScanLabError):
        reader(p)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 50 * 1024 * 1024


def _valid_doc():
    return {"version": 1, "rig": "stereo",
            "cameras": [{"name": "left", "width": 4, "height": 3,
                         "K": [[5, 0, 2], [0, 5, 1], [0, 0, 1]],
                         "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 0]}],
            "frames": [{"camera": "left", "image": "images/0.exr"}],
            "lights": [{"name": "lamp", "type": "point", "position": [0, 0, 2],
                        "direction": [0, 0, -1], "strength": 10.0}],
            "ground_truth": {}, "object": {"bounds_min": [0, 0, 0], "bounds_max": [1, 1, 1]}}


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=12)


@FUZZ
@given(path=st.sampled_from([("version",), ("rig",), ("cameras",), ("cameras", 0),
                             ("cameras", 0, "K"), ("cameras", 0, "R"), ("cameras", 0, "t"),
                             ("cameras", 0, "width"), ("cameras", 0, "name"), ("frames",),
                             ("frames", 0), ("frames", 0, "image"), ("frames", 0, "camera"),
                             ("ground_truth",), ("object",), ("object", "bounds_min"),
                             ("lights",), ("lights", 0), ("lights", 0, "name"),
                             ("lights", 0, "type"), ("lights", 0, "position"),
                             ("lights", 0, "direction"), ("lights", 0, "strength"),
                             ("projector",), ("meta",)]),
       value=_json_values)
def test_capture_json_with_wrong_types(tmp_path, path, value):
    doc = _valid_doc()
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    folder = tmp_path / "cap"
    folder.mkdir(exist_ok=True)
    (folder / "capture.json").write_text(json.dumps(doc))
    _loads_or_scanlab_error(Capture.load, folder)


def test_the_fuzzed_capture_json_is_valid(tmp_path):
    """The document the fuzz test above breaks field by field loads as written."""
    (tmp_path / "capture.json").write_text(json.dumps(_valid_doc()))
    cap = Capture.load(tmp_path)
    assert cap.rig == "stereo" and [c.name for c in cap.cameras] == ["left"]
    np.testing.assert_array_equal(cap.cameras[0].K, [[5, 0, 2], [0, 5, 1], [0, 0, 1]])
    assert cap.lights[0]["strength"] == 10.0 and len(cap.frames) == 1


@pytest.mark.parametrize("field, value", [
    ("position", [0, 0]), ("position", None), ("direction", [0, "up", 1]),
    ("position", [0, 0, float("nan")]), ("strength", "bright"), ("name", 3), ("type", 1),
])
def test_capture_json_light_fields_are_checked(tmp_path, field, value):
    """The shadow lamp, Helmholtz point lights and photometric suns are read from these."""
    from scanlab.core.errors import CaptureError
    doc = _valid_doc()
    doc["lights"][0][field] = value
    (tmp_path / "capture.json").write_text(json.dumps(doc))
    with pytest.raises(CaptureError, match=rf"lights\[0\]\.{field} must be"):
        Capture.load(tmp_path)
    doc["lights"][0] = {"name": "sun", "type": "sun", "direction": [0, 0, -1]}
    (tmp_path / "capture.json").write_text(json.dumps(doc))
    assert Capture.load(tmp_path).lights[0]["name"] == "sun"


@FUZZ
@given(data=st.binary(max_size=300))
def test_capture_json_random_bytes(tmp_path, data):
    folder = tmp_path / "cap"
    folder.mkdir(exist_ok=True)
    (folder / "capture.json").write_bytes(data)
    with pytest.raises(ScanLabError):
        Capture.load(folder)


# --- the other readers: calibration files, COLMAP models, photo folders, batch plans ----------

_TEXT = st.binary(max_size=300) | st.text(max_size=300).map(str.encode)


def _middlebury_calib(**fields):
    base = {"cam0": "[100 0 32; 0 100 24; 0 0 1]", "cam1": "[100 0 36; 0 100 24; 0 0 1]",
            "doffs": "4", "baseline": "160", "width": "64", "height": "48", "ndisp": "32"}
    base.update(fields)
    return "".join(f"{k}={v}\n" for k, v in base.items())


@FUZZ
@given(data=_TEXT)
def test_calibration_and_colmap_text_files_with_random_bytes(tmp_path, data):
    from scanlab.core.io.exchange import read_colmap_cameras, read_middlebury_calib
    from scanlab.core.sfm.colmap import read_colmap_points
    (tmp_path / "calib.txt").write_bytes(data)
    _loads_or_scanlab_error(read_middlebury_calib, tmp_path / "calib.txt")
    for name in ("cameras.txt", "images.txt", "points3D.txt"):
        (tmp_path / name).write_bytes(data)
    _loads_or_scanlab_error(read_colmap_cameras, tmp_path)
    _loads_or_scanlab_error(read_colmap_points, tmp_path)


@pytest.mark.parametrize("field, value", [
    ("cam0", "[e e e; e e e; e e e]"), ("cam1", "[1 0 2; 0 1 2]"),
    ("cam0", "[1 0 nan; 0 1 2; 0 0 1]"),
    ("baseline", "abc"), ("baseline", "-3"), ("doffs", "e"), ("width", "wide"), ("ndisp", "inf"),
])
def test_middlebury_calib_names_the_bad_field(tmp_path, field, value):
    from scanlab.core.errors import FileFormatError
    from scanlab.core.io.exchange import read_middlebury_calib
    path = tmp_path / "calib.txt"
    path.write_text(_middlebury_calib(**{field: value}))
    with pytest.raises(FileFormatError, match=f"calib.txt: .*{field}"):
        read_middlebury_calib(path)
    path.write_text(_middlebury_calib())
    calib = read_middlebury_calib(path)
    assert calib["baseline"] == 160.0 and calib["K1"][0, 2] == 36.0


@pytest.fixture(scope="module")
def colmap_model(tmp_path_factory):
    """A COLMAP text model written by ScanLab: 3 cameras, 4 points, 12 observations."""
    from scanlab.core.camera import Camera, intrinsics, look_at
    from scanlab.core.sfm.colmap import write_colmap_model
    folder = tmp_path_factory.mktemp("colmap") / "sparse"
    cams = [Camera(f"c{i}.png", 40, 30, intrinsics(40, 30, 50.0),
                   *look_at((np.cos(a) * 3, np.sin(a) * 3, 0.5), (0, 0, 0)))
            for i, a in enumerate((0.0, 0.4, 0.8))]
    pts = np.random.default_rng(2).normal(scale=0.2, size=(4, 3))
    ci, pi = np.repeat(np.arange(3), 4), np.tile(np.arange(4), 3)
    uv = np.stack([cams[c].project(pts[p:p + 1])[0][0] for c, p in zip(ci, pi)])
    write_colmap_model(folder, cams, pts, ci, pi, uv)
    return folder, cams, pts


def test_colmap_model_reads_back(colmap_model):
    from scanlab.core.io.exchange import read_colmap_cameras
    from scanlab.core.sfm.colmap import read_colmap_points
    folder, cams, pts = colmap_model
    back = read_colmap_cameras(folder)
    assert [c.name for c in back] == [c.name for c in cams]
    for a, b in zip(back, cams):
        np.testing.assert_allclose(a.K, b.K, atol=1e-9)
        np.testing.assert_allclose(a.R, b.R, atol=1e-9)
        np.testing.assert_allclose(a.t, b.t, atol=1e-9)
    got, lengths = read_colmap_points(folder)
    np.testing.assert_allclose(got, pts, atol=1e-12)
    assert lengths.tolist() == [3, 3, 3, 3]


@FUZZ
@given(name=st.sampled_from(["cameras.txt", "images.txt", "points3D.txt"]),
       cut=st.integers(min_value=0, max_value=3000), flip=st.integers(min_value=0, max_value=255))
def test_truncated_and_corrupted_colmap_models(tmp_path, colmap_model, name, cut, flip):
    import shutil
    from scanlab.core.io.exchange import read_colmap_cameras
    from scanlab.core.sfm.colmap import read_colmap_points
    folder = tmp_path / "sparse"
    shutil.copytree(colmap_model[0], folder, dirs_exist_ok=True)
    raw = bytearray((folder / name).read_bytes())
    raw[cut % len(raw)] = flip
    (folder / name).write_bytes(bytes(raw[:cut]) if cut < len(raw) else bytes(raw))
    _loads_or_scanlab_error(read_colmap_cameras, folder)
    _loads_or_scanlab_error(read_colmap_points, folder)


@pytest.fixture(scope="module")
def photo_folder(tmp_path_factory):
    from scanlab.core.io.images import write_png
    d = tmp_path_factory.mktemp("photos")
    write_png(d / "a.png", np.random.default_rng(0).random((6, 8)))
    return d


def _calibration_doc():
    return {"rig": "ring", "object": "thing", "bounds_min": [0, 0, 0], "bounds_max": [1, 1, 1],
            "cameras": [{"name": "a", "image": "a.png", "K": [[5, 0, 4], [0, 5, 3], [0, 0, 1]],
                         "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 1],
                         "mask": "a.png"}]}


@FUZZ
@given(path=st.sampled_from([("rig",), ("object",), ("cameras",), ("cameras", 0),
                             ("cameras", 0, "name"), ("cameras", 0, "image"), ("cameras", 0, "K"),
                             ("cameras", 0, "R"), ("cameras", 0, "t"), ("cameras", 0, "mask"),
                             ("bounds_min",), ("bounds_max",)]),
       value=_json_values)
def test_calibration_json_with_wrong_types(tmp_path, photo_folder, path, value):
    """import-capture of photos + calibration.json: a capture or a ScanLabError, and no
    partial capture folder either way."""
    import shutil
    from scanlab.core.io.exchange import import_capture
    src = tmp_path / "photos"
    shutil.copytree(photo_folder, src, dirs_exist_ok=True)
    doc = _calibration_doc()
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    (src / "calibration.json").write_text(json.dumps(doc))
    out = tmp_path / "cap"
    shutil.rmtree(out, ignore_errors=True)
    try:
        import_capture(src, out)
    except ScanLabError:
        assert not out.exists()
    else:
        Capture.load(out)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".cap")] == []


def test_the_fuzzed_calibration_json_is_valid(tmp_path, photo_folder):
    """The photos + calibration.json the fuzz test above breaks import as written."""
    import shutil
    from scanlab.core.io.exchange import import_capture
    src = tmp_path / "photos"
    shutil.copytree(photo_folder, src)
    (src / "calibration.json").write_text(json.dumps(_calibration_doc()))
    import_capture(src, tmp_path / "cap")
    cap = Capture.load(tmp_path / "cap")
    assert [c.name for c in cap.cameras] == ["a"] and cap.image(0).shape[:2] == (6, 8)


def test_image_sequence_folder_errors_name_the_file(tmp_path):
    from scanlab.core.errors import CaptureError, FileFormatError
    from scanlab.core.io.exchange import read_image_sequence
    from scanlab.core.io.images import write_png
    rng = np.random.default_rng(0)
    for i in range(3):
        write_png(tmp_path / f"{i}.png", rng.random((12, 16)))
    assert len(read_image_sequence(tmp_path, focal_px=20.0).frames) == 3
    (tmp_path / "1.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(FileFormatError, match="1.png"):
        read_image_sequence(tmp_path, focal_px=20.0)
    write_png(tmp_path / "1.png", rng.random((10, 16)))
    with pytest.raises(CaptureError, match="1.png is 16x10 but 0.png is 16x12"):
        read_image_sequence(tmp_path, focal_px=20.0)
    (tmp_path / "1.png").unlink()
    with pytest.raises(CaptureError, match="holds 2 PNG/JPEG images"):
        read_image_sequence(tmp_path, focal_px=20.0)


def _png_declaring(width, height):
    """A PNG whose header declares width x height RGB pixels; the data is 1 KB of zeros."""
    import struct
    import zlib

    def chunk(kind, data):
        crc = struct.pack(">I", zlib.crc32(kind + data))
        return struct.pack(">I", len(data)) + kind + data + crc
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) +
            chunk(b"IDAT", zlib.compress(b"\0" * 1024)) + chunk(b"IEND", b""))


@pytest.mark.parametrize("width, height", [(20000, 20000), (60000, 60000)])
def test_image_declaring_a_huge_size_is_refused(tmp_path, width, height):
    """OpenCV checks the declared size against our limit (2^28 pixels) before it allocates;
    beyond its own 2^30 it raised cv2.error before."""
    from scanlab.core.errors import FileFormatError
    p = tmp_path / "huge.png"
    p.write_bytes(_png_declaring(width, height))
    with pytest.raises(FileFormatError, match="huge.png: its header declares an image of more"):
        read_image(p)


_toml_scalars = (st.booleans() | st.integers(-5, 10 ** 12) |
                 st.floats(allow_nan=False, allow_infinity=False) |
                 st.text(alphabet="abcxyz09._/*", max_size=6))
_toml_values = st.recursive(
    _toml_scalars, lambda c: st.lists(c, max_size=3) |
    st.dictionaries(st.text("abwindow", min_size=1, max_size=6), c, max_size=2), max_leaves=6)


def _toml(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"


def _write_plan(folder, table, key, value):
    entries = {"objects": {"path": "m.obj"}, "rigs": {"kind": "stereo"},
               "methods": {"name": "ssd"}}
    entries[table][key] = value
    if (table, key) == ("objects", "name"):
        del entries["objects"]["path"]
    (folder / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (folder / "plan.toml").write_text("\n".join(
        f"[[{t}]]\n" + "\n".join(f"{k} = {_toml(v)}" for k, v in e.items())
        for t, e in entries.items()) + "\n")
    return folder / "plan.toml"


@FUZZ
@given(where=st.sampled_from([("objects", "path"), ("objects", "name"), ("objects", "label"),
                              ("objects", "object"), ("rigs", "kind"), ("rigs", "resolution"),
                              ("rigs", "samples"), ("rigs", "label"), ("rigs", "baseline"),
                              ("methods", "name"), ("methods", "grid"), ("methods", "window")]),
       value=_toml_values)
def test_batch_plan_with_wrong_types(tmp_path, where, value):
    from scanlab.jobs.batch import load_plan
    _loads_or_scanlab_error(load_plan, _write_plan(tmp_path, *where, value))


@pytest.mark.parametrize("key, value, message", [
    ("label", False, "label must be a non-empty string"),
    ("label", "", "label must be a non-empty string"),
    ("rigs", False, "rigs must be a list of rig labels"),
    ("rigs", [1], "rigs must be a list of rig labels")])
def test_batch_plan_method_label_and_rigs_types(tmp_path, key, value, message):
    from scanlab.core.errors import InputError
    from scanlab.jobs.batch import load_plan
    with pytest.raises(InputError, match=rf"plan.toml.*methods.*{message}"):
        load_plan(_write_plan(tmp_path, "methods", key, value))


@pytest.mark.parametrize("key, value", [("label", "ssd-small"), ("rigs", ["stereo"]),
                                        ("window", 5)])
def test_the_fuzzed_batch_plan_is_valid(tmp_path, key, value):
    """The plan the fuzz tests break loads, with each key the fuzzers vary set to a valid
    value."""
    from scanlab.jobs.batch import load_plan
    plan = load_plan(_write_plan(tmp_path, "methods", key, value))
    assert plan["captures"] and len(plan["runs"]) == 1, plan


@FUZZ
@given(text=st.text(max_size=300))
def test_batch_plan_random_text(tmp_path, text):
    from scanlab.jobs.batch import load_plan
    (tmp_path / "plan.toml").write_text(text, encoding="utf-8")
    with pytest.raises(ScanLabError):
        load_plan(tmp_path / "plan.toml")


def test_batch_plan_that_is_not_utf8(tmp_path):
    from scanlab.jobs.batch import load_plan
    (tmp_path / "plan.toml").write_bytes(b"\x80[[objects]]\n")
    with pytest.raises(ScanLabError, match="plan.toml"):
        load_plan(tmp_path / "plan.toml")


@FUZZ
@given(data=_TEXT, glb=st.booleans())
def test_gltf_check_with_random_bytes(tmp_path, data, glb):
    """The check run before Blender's glTF importer: passes or raises ScanLabError."""
    import struct
    from scanlab.core.io.gltf import check_gltf
    p = tmp_path / ("x.glb" if glb else "x.gltf")
    p.write_bytes(b"glTF" + struct.pack("<III", 2, 0, len(data)) + b"JSON" + data if glb
                  else data)
    _loads_or_scanlab_error(check_gltf, p)


@FUZZ
@given(doc=st.fixed_dictionaries({"accessors": _json_values, "meshes": _json_values}) |
       st.fixed_dictionaries({"accessors": st.lists(st.fixed_dictionaries(
           {"count": _json_values}), max_size=2),
           "meshes": st.lists(st.fixed_dictionaries({"primitives": st.lists(
               st.fixed_dictionaries({"attributes": st.fixed_dictionaries(
                   {"POSITION": _json_values}), "mode": _json_values}), max_size=2)}),
               max_size=2)}))
def test_gltf_check_with_wrong_types(tmp_path, doc):
    from scanlab.core.io.gltf import check_gltf
    p = tmp_path / "x.gltf"
    p.write_text(json.dumps(doc))
    _loads_or_scanlab_error(check_gltf, p)
