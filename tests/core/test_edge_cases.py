"""Every registered method on degenerate images: constant images, and images with NaN and inf.

Each run either returns a result or raises a ScanLabError; anything else (an IndexError from a
kernel, a ZeroDivisionError, a numba error) is a defect. The captures are small synthetic ones,
one per rig kind, built once; the test fails for a method whose rigs have no capture here, so
every new rig gets one.
"""

import copy
import functools

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.errors import ScanLabError
from scanlab.core.results import CameraSet, DepthMap, Mesh, NormalMap, PointCloud, VoxelGrid

from .test_stereo_synth import capture as stereo_capture


def _active(name, **kw):
    from scanlab.core.active import synthetic as syn
    cam = syn.default_camera(width=64, height=48, focal=88.0)
    return getattr(syn, name)(camera=cam, **kw)


#: rig kind -> small in-memory capture of that rig.
FACTORIES = {
    "stereo": lambda: stereo_capture(width=64, height=48, focal=80.0),
    "ring": lambda: __import__("scanlab.core.multiview.synthetic", fromlist=["x"])
    .synthetic_capture(rings=((8, 30.0),), width=48, height=36, surface_samples=2000),
    "turntable": lambda: __import__("scanlab.core.multiview.synthetic", fromlist=["x"])
    .synthetic_capture(rings=((8, 30.0),), width=48, height=36, surface_samples=2000,
                       rig="turntable"),
    "light_dome": lambda: __import__("scanlab.core.photometric.synthetic", fromlist=["x"])
    .lambertian_sphere(size=32, n_lights=6),
    "helmholtz": lambda: __import__("scanlab.core.photometric.synthetic", fromlist=["x"])
    .helmholtz_scene(size=32),
    "orbit": lambda: __import__("scanlab.core.sfm.synthetic", fromlist=["x"])
    .render_orbit_capture(frames=8, width=96, height=72, focal_px=160.0),
    "structured_light": lambda: _active("structured_light_capture"),
    "laser_sheet": lambda: _active("laser_capture", steps=8),
    "shadow": lambda: _active("shadow_capture", steps=12),
    "tof": lambda: _active("tof_capture"),
    "spacetime": lambda: __import__("scanlab.core.active.synthetic", fromlist=["x"])
    .spacetime_capture(patterns=4),
    "stereo_array": lambda: __import__("scanlab.core.multiview.array_synthetic",
                                       fromlist=["x"])
    .array_capture(n=3, width=64, height=48, surface_samples=2000),
}


@functools.lru_cache(maxsize=None)
def base_capture(rig):
    return FACTORIES[rig]()


def _image_paths(cap):
    return sorted({fr["image"] for fr in cap.frames if "image" in fr})


def corrupted(cap, how):
    """A copy of ``cap`` whose images are constant, or carry NaN and inf."""
    out = copy.copy(cap)
    out._arrays = dict(cap._arrays)
    out._cache = {}
    for path in _image_paths(cap):
        img = np.array(cap._load(path, path, None), dtype=np.float32, copy=True)
        if how == "constant":
            img[...] = 0.5
        else:
            img[: img.shape[0] // 3, : img.shape[1] // 3] = np.nan
            img[-2:, -2:] = np.inf
            img[0, -1] = -np.inf
        out._arrays[path] = img
    return out


def _cases():
    for m in registry.methods():
        rigs = [r for r in m.rigs if r in FACTORIES] if m.rigs else []
        if not m.rigs:
            continue  # the surface methods take points, not captures (tests/core/test_surface_*)
        for how in ("constant", "nonfinite"):
            yield pytest.param(m.name, rigs[0] if rigs else None, how,
                               id=f"{m.name}-{how}")


@pytest.mark.parametrize("name,rig,how", list(_cases()))
def test_degenerate_images_get_a_result_or_a_scanlab_error(name, rig, how):
    assert rig is not None, f"no synthetic capture for any rig of {name}: add one to FACTORIES"
    method = registry.get(name)
    cap = corrupted(base_capture(rig), how)
    try:
        result = method.run(cap, method.resolve({}))
    except ScanLabError as err:
        assert str(err)  # a message the user can act on
        return
    assert isinstance(result, (CameraSet, DepthMap, Mesh, NormalMap, PointCloud, VoxelGrid)), \
        type(result)
