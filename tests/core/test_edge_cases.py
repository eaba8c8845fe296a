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
from scanlab.core.camera import Camera
from scanlab.core.capture import Capture
from scanlab.core.errors import InputError, MemoryLimitError, ScanLabError
from scanlab.core.results import CameraSet, DepthMap, Mesh, NormalMap, PointCloud, VoxelGrid

from .test_stereo_synth import capture as stereo_capture


def _scene(name):
    """A module of tests/scenes (imported when a factory runs)."""
    import importlib
    return importlib.import_module(f"..scenes.{name}", __package__)


def _active(name, **kw):
    from ..scenes import active as syn
    cam = syn.default_camera(width=64, height=48, focal=88.0)
    return getattr(syn, name)(camera=cam, **kw)


#: rig kind -> small in-memory capture of that rig.
FACTORIES = {
    "stereo": lambda: stereo_capture(width=64, height=48, focal=80.0),
    "ring": lambda: _scene("multiview")
    .synthetic_capture(rings=((8, 30.0),), width=48, height=36, surface_samples=2000),
    "turntable": lambda: _scene("multiview")
    .synthetic_capture(rings=((8, 30.0),), width=48, height=36, surface_samples=2000,
                       rig="turntable"),
    "light_dome": lambda: _scene("photometric")
    .lambertian_sphere(size=32, n_lights=6),
    "helmholtz": lambda: _scene("photometric")
    .helmholtz_scene(size=32),
    # 16 frames 22.5 deg apart: enough tracks that the solvers run (8 frames gave one track)
    "orbit": lambda: _scene("sfm")
    .render_orbit_capture(frames=16, width=128, height=96, focal_px=200.0, seed=3),
    "structured_light": lambda: _active("structured_light_capture"),
    "laser_sheet": lambda: _active("laser_capture", steps=8),
    "shadow": lambda: _active("shadow_capture", steps=12),
    "tof": lambda: _active("tof_capture"),
    "spacetime": lambda: _scene("active")
    .spacetime_capture(patterns=4),
    "stereo_array": lambda: _scene("stereo_array")
    .array_capture(n=3, width=64, height=48, surface_samples=2000),
    # the light dome with its reference spheres in view: chrome (light calibration) and one
    # of the object's material (example-based), which the plain dome capture lacks
    "light_dome+chrome": lambda: _scene("photometric").chrome_scene(size=48, n_lights=6),
    "light_dome+reference": lambda: _scene("photometric")
    .bumpy_plane(size=32, n_lights=6, reference_sphere=True),
}

#: methods that read more than their rig's plain capture -> the capture that has it, so that
#: their cases below run the method instead of stopping at "the capture has no chrome sphere"
METHOD_CAPTURES = {"chrome_sphere": "light_dome+chrome", "example_based": "light_dome+reference"}


@functools.lru_cache(maxsize=None)
def base_capture(rig):
    return FACTORIES[rig]()


def capture_key(name):
    """The FACTORIES key of the capture ``name``'s cases run on."""
    if name in METHOD_CAPTURES:
        return METHOD_CAPTURES[name]
    return next((r for r in registry.get(name).rigs if r in FACTORIES), None)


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
        if not m.rigs:
            continue  # the surface methods take points, not captures (tests/core/test_surface_*)
        for how in ("constant", "nonfinite"):
            yield pytest.param(m.name, capture_key(m.name), how, id=f"{m.name}-{how}")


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


def test_the_orbit_capture_reaches_the_solvers():
    """The orbit factory must give the SfM methods tracks to solve, or the degenerate-image
    cases above only ever test the "too few tracks" message."""
    method = registry.get("bundle_adjustment")
    result = method.run(base_capture("orbit"), method.resolve({}))
    assert result.extras["metrics"]["frames_placed"] >= 8


# --- memory: every method that allocates a volume refuses it beyond the limit -----------------

#: Methods that allocate a volume (cost volume, voxel grid, data-cost volume of graph cuts,
#: SSSD, plane sweep, Helmholtz costs, PMVS patch arrays bounded by the image cells) and so
#: check it first. The others stream (box-window stereo, spacetime: row chunks) or hold only
#: image-sized arrays.
VOLUME_METHODS = ("dp", "sgm", "variational", "gc_expansion", "gc_swap", "multibaseline",
                  "plane_sweep", "visual_hull", "voxel_coloring", "space_carving", "helmholtz", "pmvs")
#: Methods that allocate more than the images but check nothing yet (none now; a new method
#: may be listed here while its check is missing, and the README says so).
UNCHECKED = ()




@pytest.mark.parametrize("name", VOLUME_METHODS)
def test_volume_methods_refuse_beyond_the_memory_limit(name, monkeypatch):
    method = registry.get(name)
    cap = base_capture(capture_key(name))
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "0.001")  # 1 KB: every volume is over it
    with pytest.raises(MemoryLimitError) as err:
        method.run(cap, method.resolve({}))
    msg = str(err.value)
    # the size it needs, the limit, and what to change
    assert "needs" in msg and "over the limit of 1.0 KB" in msg and \
        "raise SCANLAB_MEMORY_LIMIT_MB" in msg, msg
    assert any(w in msg for w in ("lower", "smaller", "fewer", "narrower")), msg


def test_every_method_is_classified_for_memory():
    """A new method is either listed as allocating a checked volume, as unchecked, or runs
    under a 1 KB limit (it streams); see test_streaming_methods_need_no_volume."""
    named = set(VOLUME_METHODS) | set(UNCHECKED) | set(STREAMING)
    missing = sorted(m.name for m in registry.methods() if m.rigs and m.name not in named)
    assert not missing, f"classify {missing} in VOLUME_METHODS, UNCHECKED or STREAMING"


@pytest.mark.parametrize("name", VOLUME_METHODS + UNCHECKED)
def test_every_method_runs_on_its_clean_capture(name):
    """Each method gets a result from its capture here as built, without a ScanLabError: a
    capture lacking what a method reads would make the degenerate-image and memory cases
    pass on the method's first check instead of running it. (The streaming methods are
    run to a result in test_streaming_methods_need_no_volume.)"""
    method = registry.get(name)
    result = method.run(base_capture(capture_key(name)), method.resolve({}))
    assert isinstance(result, (CameraSet, DepthMap, Mesh, NormalMap, PointCloud, VoxelGrid)), \
        type(result)


STREAMING = ("ssd", "sad", "ncc", "census", "coarse_to_fine", "gray_code", "phase_shift",
             "laser", "shadow_scan", "tof", "spacetime_stereo", "photometric_stereo",
             "chrome_sphere", "integrate", "example_based", "factorization",
             "bundle_adjustment")


@pytest.mark.parametrize("name", STREAMING)
def test_streaming_methods_need_no_volume(name, monkeypatch):
    method = registry.get(name)
    cap = base_capture(capture_key(name))
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "0.001")
    try:
        result = method.run(cap, method.resolve({}))
    except MemoryLimitError as err:
        pytest.fail(f"{name} checks a volume: move it to VOLUME_METHODS ({err})")
    # its capture gives it a result when unlimited (test_every_method_runs_on_its_clean_capture)
    # so any other error here would be the limit's doing too
    assert isinstance(result, (CameraSet, DepthMap, Mesh, NormalMap, PointCloud, VoxelGrid))


# --- degenerate geometry: zero baseline, a single view, a static camera ------------------------

def _stereo_methods():
    return [m.name for m in registry.methods() if "stereo" in m.rigs]


@pytest.mark.parametrize("name", _stereo_methods())
def test_zero_baseline_stereo_is_refused(name):
    from .test_stereo_synth import capture as stereo_capture
    cap = stereo_capture(width=64, height=48, focal=80.0, baseline=0.0)
    method = registry.get(name)
    with pytest.raises(InputError, match="same centre; a stereo pair needs a baseline"):
        method.run(cap, method.resolve({}))


def _with_cameras_at_the_first(cap):
    """A copy of ``cap`` whose cameras (all but the first) sit at the first camera's centre."""
    out = copy.copy(cap)
    out._cache = {}
    first = cap.cameras[0]
    out.cameras = [first] + [Camera(c.name, c.width, c.height, c.K, c.R,
                                    -c.R @ first.center, c.model) for c in cap.cameras[1:]]
    return out


@pytest.mark.parametrize("name, rig, match", [
    ("gray_code", "structured_light", "zero baseline"),
    ("phase_shift", "structured_light", "zero baseline"),
    ("multibaseline", "stereo_array", "not along its x axis"),
    ("spacetime_stereo", "spacetime", "baseline"),
])
def test_zero_baseline_active_and_array_rigs_are_refused(name, rig, match):
    cap = base_capture(rig)
    if cap.projector is not None and name != "spacetime_stereo":
        cam = cap.cameras[0]
        cap = copy.copy(cap)
        cap._cache = {}
        cap.projector = dict(cap.projector, R=cam.R.tolist(), t=cam.t.tolist())
    else:
        cap = _with_cameras_at_the_first(cap)
    method = registry.get(name)
    with pytest.raises(InputError, match=match):
        method.run(cap, method.resolve({}))


def _single_view(cap):
    cam = cap.cameras[0]
    return Capture(cap.rig, [cam], [f for f in cap.frames if f["camera"] == cam.name],
                   lights=cap.lights, projector=cap.projector,
                   ground_truth={k: v for k, v in cap.ground_truth.items() if k == cam.name},
                   object=cap.object, rig_params=cap.rig_params, meta=cap.meta,
                   arrays=cap._arrays)


def _multi_view_methods():
    for m in registry.methods():
        rig = next((r for r in m.rigs if r in FACTORIES), None)
        if rig is not None and rig not in ("light_dome",) and \
                rig not in ("structured_light", "laser_sheet", "shadow", "tof"):
            yield m.name, rig


@pytest.mark.parametrize("name, rig", list(_multi_view_methods()))
def test_a_single_view_is_refused(name, rig):
    cap = base_capture(rig)
    assert len(cap.cameras) >= 2
    method = registry.get(name)
    with pytest.raises(ScanLabError, match=r"needs|has no camera|reciprocal|looks within"):
        method.run(_single_view(cap), method.resolve({}))


@pytest.mark.parametrize("name", ["factorization", "bundle_adjustment"])
def test_a_static_camera_is_refused(name):
    """Every frame the same image (no motion, so no baseline): degenerate tracks."""
    cap = base_capture("orbit")
    still = copy.copy(cap)
    still._cache = {}
    first = cap.frames[0]["image"]
    still._arrays = {fr["image"]: cap._arrays[first] for fr in cap.frames}
    method = registry.get(name)
    with pytest.raises(InputError):
        method.run(still, method.resolve({}))


def test_a_lone_voxel_still_gets_a_mesh():
    """The blurred occupancy of one voxel stays under the 0.5 level; it is contoured unblurred
    (marching cubes raised ValueError before)."""
    from scanlab.core.multiview.mesh import grid_mesh
    from scanlab.core.results import VoxelGrid
    occ = np.zeros((5, 5, 5), bool)
    occ[2, 3, 1] = True
    mesh = grid_mesh(VoxelGrid(occ, np.array([1.0, 2.0, 3.0]), 0.1))
    centre = np.array([1.0, 2.0, 3.0]) + 0.1 * np.array([2, 3, 1])
    np.testing.assert_allclose(mesh.vertices.min(axis=0), centre - 0.05, atol=1e-9)
    np.testing.assert_allclose(mesh.vertices.max(axis=0), centre + 0.05, atol=1e-9)
