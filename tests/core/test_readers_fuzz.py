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
    try:
        reader(path)
    except ScanLabError:
        pass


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
        _loads_or_scanlab_error(reader, p)
        if raw:
            raw[cut % len(raw)] = flip
            p.write_bytes(bytes(raw))
            _loads_or_scanlab_error(reader, p)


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
                             ("lights",), ("projector",), ("meta",)]),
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
    try:
        Capture.load(folder)
    except ScanLabError:
        pass


@FUZZ
@given(data=st.binary(max_size=300))
def test_capture_json_random_bytes(tmp_path, data):
    folder = tmp_path / "cap"
    folder.mkdir(exist_ok=True)
    (folder / "capture.json").write_bytes(data)
    with pytest.raises(ScanLabError):
        Capture.load(folder)
