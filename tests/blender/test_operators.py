"""Operators headless (EXEC_DEFAULT): add_rig, capture, reconstruct, import_result; clean
register / unregister of the development package."""

import json
import os

import numpy as np
import pytest

import bpy

import scanlab
from scanlab.addon import assets, rigs
from scanlab.addon.scene import reset_scene
from scanlab.core import registry


def registered_names():
    return (sorted(n for n in dir(bpy.types) if n.upper().startswith("SCANLAB")),
            sorted(dir(bpy.ops.scanlab)), hasattr(bpy.types.Scene, "scanlab"))


def _folder_bytes(folder):
    """Relative path -> bytes of every file under ``folder``; a metrics.json without its
    timings (the wall clock of the run)."""
    import json
    out = {}
    for base, _dirs, files in os.walk(folder):
        for name in files:
            path = os.path.join(base, name)
            with open(path, "rb") as f:
                data = f.read()
            if name == "metrics.json":
                metrics = json.loads(data)
                metrics.pop("timings", None)
                metrics.get("fused", {}).pop("timings", None)
                data = json.dumps(metrics, sort_keys=True).encode()
            out[os.path.relpath(path, folder)] = data
    return out


@pytest.fixture(scope="module")
def addon():
    before = registered_names()
    assert before == ([], [], False)
    scanlab.register()
    yield
    scanlab.unregister()
    assert registered_names() == before


def test_register_twice_leaves_nothing():
    before = registered_names()
    for _ in range(2):
        scanlab.register()
        names = registered_names()
        assert {"SCANLAB_OT_add_rig", "SCANLAB_OT_capture", "SCANLAB_OT_reconstruct",
                "SCANLAB_OT_import_result", "SCANLAB_PT_main"} <= set(names[0])
        assert {"add_rig", "capture", "reconstruct", "import_result"} <= set(names[1])
        scanlab.unregister()
        assert registered_names() == before


@pytest.fixture(scope="module")
def scene_with_object(addon):
    reset_scene()
    obj = assets.build_asset("demo")
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj


def test_reconstruct_properties_from_registry(addon):
    props = bpy.ops.scanlab.reconstruct.get_rna_type().properties
    for m in registry.methods():
        bpy.context.scene.scanlab.method = m.name  # a dynamic enum: every method is an item
    ssd = registry.get("ssd") if "ssd" in [m.name for m in registry.methods()] else None
    if ssd is not None:
        assert "window" in props and props["window"].default == ssd.param("window").default
    group = bpy.context.scene.scanlab.params
    for m in registry.methods():
        for p in m.params:
            assert hasattr(group, f"{m.name}__{p.name}")


def test_add_rig(scene_with_object):
    assert bpy.ops.scanlab.add_rig(kind="stereo", settings="resolution_x=96 resolution_y=72 "
                                   "samples=4") == {"FINISHED"}
    root = rigs.find_rig(bpy.context.scene, "stereo")
    assert root["scanlab_target"] == scene_with_object and root["resolution_x"] == 96
    assert bpy.context.view_layer.objects.active == root


def test_add_rig_errors(scene_with_object):
    with pytest.raises(RuntimeError, match="has no setting 'views'"):
        bpy.ops.scanlab.add_rig(kind="stereo", settings="views=3")
    with pytest.raises(RuntimeError, match="no object 'Nope'"):
        bpy.ops.scanlab.add_rig(kind="stereo", target="Nope")


@pytest.fixture(scope="module")
def captured(scene_with_object, tmp_path_factory):
    bpy.ops.scanlab.add_rig(kind="stereo", target=scene_with_object.name,
                            settings="resolution_x=128 resolution_y=96 samples=8")
    folder = str(tmp_path_factory.mktemp("op") / "capture")
    assert bpy.ops.scanlab.capture(directory=folder) == {"FINISHED"}
    return folder


def test_capture(captured):
    assert os.path.isfile(os.path.join(captured, "capture.json"))
    assert bpy.context.scene.scanlab.capture_dir == captured
    # the coverage of every method of the rig, predicted before the capture, recorded in the
    # capture and kept on the rig for the capture panel
    from scanlab.addon import rigs
    meta = json.load(open(os.path.join(captured, "capture.json")))["meta"]
    root = rigs.find_rig(bpy.context.scene)
    kind = rigs.rig_kind(root)
    names = {m.name for m in registry.methods(rig=kind)}
    assert set(meta["coverage"]) == names
    assert set(json.loads(root[rigs.COVERAGE_PROP])) == names
    with pytest.raises(RuntimeError, match="already exists"):
        bpy.ops.scanlab.capture(directory=captured)
    assert bpy.ops.scanlab.capture(directory=captured, overwrite=True) == {"FINISHED"}
    # invoked as from the UI, in the background it blocks and finishes the same way
    assert bpy.ops.scanlab.capture("INVOKE_DEFAULT", directory=captured,
                                   overwrite=True) == {"FINISHED"}


def test_second_long_job_is_refused(captured):
    """While a modal capture or reconstruction runs, another one is refused with a message and
    touches nothing (the running job is simulated: the background Blender has no event loop)."""
    from scanlab.operators import common
    before = os.path.getmtime(os.path.join(captured, "capture.json"))
    assert common.claim_long_job(None, "a capture")
    try:
        with pytest.raises(RuntimeError, match="busy with a capture"):
            bpy.ops.scanlab.capture(directory=captured, overwrite=True)
        with pytest.raises(RuntimeError, match="busy with a capture"):
            bpy.ops.scanlab.reconstruct(method="ssd", result_dir="NONE", import_result=False)
    finally:
        common.release_long_job()
    assert os.path.getmtime(os.path.join(captured, "capture.json")) == before
    assert common.running_job() is None


def test_worker_job_modal_run_finishes_and_cancels(monkeypatch):
    """The modal path of the reconstruct and merge operators (operators.common.WorkerJob),
    driven as Blender's window would (a background Blender has no event loop): the job runs in
    a worker thread while TIMER events report progress; it finishes on the main thread; Esc
    cancels it, and the long-job claim is released either way."""
    import threading
    import types
    from scanlab.core.errors import CancelledError
    from scanlab.operators import common
    monkeypatch.setattr(common, "bpy", types.SimpleNamespace(
        app=types.SimpleNamespace(background=False)))
    calls = []
    wm = types.SimpleNamespace(event_timer_add=lambda *a, **k: "timer",
                               event_timer_remove=lambda t: calls.append("timer removed"),
                               progress_begin=lambda a, b: None,
                               progress_update=lambda v: calls.append(v),
                               progress_end=lambda: calls.append("progress end"),
                               modal_handler_add=lambda op: None)
    context = types.SimpleNamespace(window=object(), window_manager=wm, workspace=None)
    release = threading.Event()

    class Job(common.WorkerJob):
        bl_idname = "scanlab.test_job"

        def __init__(self):
            self.reports = []

        def report(self, kind, text):
            self.reports.append((set(kind).pop(), text))

        def _setup(self, context):
            return {"n": 3}

        def _run(self, job, progress=None, cancelled=None):
            progress(0.5, "half")
            while not release.is_set():
                if cancelled():
                    raise CancelledError("stopped")
                release.wait(0.01)
            return job["n"] * 2

        def _finish(self, context, job, done, seconds):
            self.reports.append(("INFO", f"done {done}"))
            return {"FINISHED"}

        _label = staticmethod(lambda job: "test job")
        _busy = staticmethod(lambda job: "a test job")

    timer = types.SimpleNamespace(type="TIMER")
    op = Job()
    assert op.invoke(context, None) == {"RUNNING_MODAL"}
    assert common.running_job() == "a test job"
    while op._job["fraction"] < 0.5:
        release.wait(0.01)
    assert op.modal(context, timer) == {"RUNNING_MODAL"} and 50 in calls
    release.set()
    op._thread.join()
    assert op.modal(context, timer) == {"FINISHED"} and op.reports == [("INFO", "done 6")]
    assert common.running_job() is None and "progress end" in calls

    release.clear()
    op = Job()
    assert op.invoke(context, None) == {"RUNNING_MODAL"}
    assert op.modal(context, types.SimpleNamespace(type="ESC")) == {"CANCELLED"}
    assert op.reports == [("WARNING", "test job cancelled")] and not op._thread.is_alive()
    assert common.running_job() is None


def test_cancelled_capture_keeps_the_earlier_one(captured):
    """Esc during a capture with Overwrite on (the modal operator closes its step generator
    midway) leaves the earlier capture byte for byte and no partial folder beside it."""
    from scanlab.addon.capture import capture_steps
    kept = _folder_bytes(captured)
    steps = capture_steps(rigs.find_rig(bpy.context.scene, "stereo"), captured, overwrite=True)
    next(steps), next(steps)  # the first frame is rendered into the temporary folder
    assert any(n.startswith(".capture.partial-") for n in os.listdir(os.path.dirname(captured)))
    steps.close()
    assert _folder_bytes(captured) == kept
    assert os.listdir(os.path.dirname(captured)) == [os.path.basename(captured)]


def test_capture_without_rig(addon):
    scene = bpy.data.scenes.new("bare")
    try:
        with bpy.context.temp_override(scene=scene):
            with pytest.raises(RuntimeError, match="no ScanLab rig"):
                bpy.ops.scanlab.capture(directory="/nonexistent/never")
    finally:
        bpy.data.scenes.remove(scene)
    assert not os.path.exists("/nonexistent/never")


def test_reconstruct_and_import(captured, tmp_path):
    s = bpy.context.scene.scanlab
    n = len(s.results)
    out = str(tmp_path / "result")
    assert bpy.ops.scanlab.reconstruct(method="ssd", result_dir=out,
                                       params="median=1") == {"FINISHED"}
    assert len(s.results) == n + 1
    obj = bpy.data.objects[s.results[-1].object_name]
    assert obj.users_collection[0].name == "ScanLab Results" and len(obj.data.polygons) > 100
    assert obj["scanlab_method"] == "ssd" and "accuracy" in obj["scanlab_metrics"]
    out = os.path.join(out, "ssd")  # one sub-folder per method
    assert s.results[-1].folder == out
    assert {"result.ply", "depth.pfm", "disparity.pfm"} <= set(os.listdir(out))
    # the result lies near the true surface: the imported vertices (world coordinates)
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3).astype(np.float64) @ np.array(obj.matrix_world)[:3, :3].T + \
        np.array(obj.matrix_world)[:3, 3]
    from scanlab.core.capture import Capture
    from scanlab.core.metrics import surface_distances
    cap = Capture.load(captured)
    d = surface_distances(co, cap.surface_points()) / cap.diagonal
    # the baseline: the same pixels at one constant depth (the median), a fronto-parallel
    # plane through the object as seen by the left camera
    left = cap.cameras[0]
    x = co @ left.R.T + left.t
    flat = (x * (np.median(x[:, 2]) / x[:, 2])[:, None] - left.t) @ left.R
    d_flat = surface_distances(flat, cap.surface_points()) / cap.diagonal
    # measured (128x96, 8 samples, ssd, median=1), in % of the diagonal, median / 90 %:
    # the result 0.42 / 1.09, the plane 1.54 / 4.54
    q50, q90 = np.quantile(d, [0.5, 0.9])
    f50, f90 = np.quantile(d_flat, [0.5, 0.9])
    assert q50 < 0.006 and q90 < 0.014, (q50, q90)
    assert q50 < 0.5 * f50 and q90 < 0.5 * f90, (q50, q90, f50, f90)
    assert bpy.ops.scanlab.import_result(filepath=os.path.join(out, "result.ply")) == \
        {"FINISHED"}
    assert bpy.ops.scanlab.reconstruct("INVOKE_DEFAULT", method="ssd", result_dir="NONE",
                                       import_result=False) == {"FINISHED"}
    assert bpy.ops.scanlab.import_result(filepath=os.path.join(out, "depth.pfm"),
                                         capture_dir=captured) == {"FINISHED"}


def test_reconstruct_never_loses_an_earlier_result(captured, tmp_path, monkeypatch):
    """Each reconstruction goes atomically into <result_dir>/<method>/: without Overwrite a
    second one goes to <method>_2 and the first stays byte for byte; with Overwrite the folder
    is replaced as a whole; an exception while saving leaves the earlier folder as it was."""
    from scanlab.jobs import runner
    s = bpy.context.scene.scanlab
    out = tmp_path / "results"
    first, second = str(out / "ssd"), str(out / "ssd_2")
    assert bpy.ops.scanlab.reconstruct(method="ssd", result_dir=str(out),
                                       params="median=1") == {"FINISHED"}
    assert s.results[-1].folder == first
    kept = _folder_bytes(first)
    assert {"result.ply", "depth.pfm", "disparity.pfm"} <= set(kept)
    # other parameters, so that writing over the first folder would change its bytes
    assert bpy.ops.scanlab.reconstruct(method="ssd", result_dir=str(out),
                                       params="median=1 window=5") == {"FINISHED"}
    assert s.results[-1].folder == second
    assert _folder_bytes(first) == kept
    new = _folder_bytes(second)
    assert set(new) == set(kept) and new["result.ply"] != kept["result.ply"]

    # the panel's Overwrite (with the panel's folder) replaces the folder, stray files too
    (out / "ssd" / "notes.txt").write_text("an earlier run's file")
    panel = s.result_dir, s.overwrite_result
    s.result_dir, s.overwrite_result = str(out), True
    try:
        assert bpy.ops.scanlab.reconstruct(method="ssd", params="median=1 window=5",
                                           import_result=False) == {"FINISHED"}
    finally:
        s.result_dir, s.overwrite_result = panel
    assert _folder_bytes(first) == new and not (out / "ssd_3").exists()

    # an exception after the first file is written: the earlier folder stays, no partial
    # folder is left, nothing is imported
    def failing_save(result, folder):
        with open(os.path.join(folder, "depth.pfm"), "wb") as f:
            f.write(b"half")
        raise OSError(28, "No space left on device (simulated)")

    monkeypatch.setattr(runner, "save_result", failing_save)
    n = len(s.results)
    for overwrite in (True, False):
        with pytest.raises(RuntimeError, match="cannot save the result into .*No space left"):
            bpy.ops.scanlab.reconstruct(method="ssd", result_dir=str(out), overwrite=overwrite,
                                        params="median=1")
        assert sorted(os.listdir(out)) == ["ssd", "ssd_2"]  # no _3, no hidden partial folder
        assert _folder_bytes(first) == new and _folder_bytes(second) == new
    assert len(s.results) == n


def test_reconstruct_fused_and_textured(captured, tmp_path):
    """fuse=TSDF, texture=True: the imported object is the fused, UV-mapped mesh with an image
    texture, the mesh files are saved, and the figures match a direct core computation."""
    import json
    s = bpy.context.scene.scanlab
    out = str(tmp_path / "fused")
    assert bpy.ops.scanlab.reconstruct(method="ssd", result_dir=out, fuse="TSDF", texture=True,
                                       texture_size=128, fuse_params="resolution=48",
                                       params="median=1") == {"FINISHED"}
    obj = bpy.data.objects[s.results[-1].object_name]
    assert obj.name.startswith("ssd mesh") and len(obj.data.polygons) > 100
    assert len(obj.data.uv_layers) == 1
    images = [n.image for m in obj.data.materials if m
              for n in m.node_tree.nodes if n.type == "TEX_IMAGE"]
    assert images and tuple(images[0].size) == (128, 128)
    assert {"result.ply", "mesh.ply", "mesh.obj", "mesh_texture.png"} <= \
        set(os.listdir(os.path.join(out, "ssd")))
    fused = json.loads(obj["scanlab_fused"])
    # one stereo view: the seen side of the object, on the true surface
    assert fused["surface"]["within_1pct"] > 0.5, fused["surface"]
    assert fused["texture"]["coverage"] > 0.2 and fused["texture"]["psnr_db_mean"] > 18
    with pytest.raises(RuntimeError, match="depth"):
        bpy.ops.scanlab.reconstruct(method="ssd", result_dir="NONE", fuse="TSDF",
                                    fuse_params="depth=6")


def _job_files(folder):
    """The bytes of every file a job wrote, and its metrics.json without the timings."""
    import json
    files = _folder_bytes(folder)
    return files, json.loads(files.pop("metrics.json"))


@pytest.mark.parametrize("fused", [False, True], ids=["plain", "tsdf-textured"])
def test_operator_and_python_api_write_identical_files(captured, tmp_path, fused):
    """The same reconstruction through bpy.ops.scanlab.reconstruct and scanlab.reconstruct
    runs the one job runner: the same files, byte for byte, and the same metrics."""
    fusion = dict(fuse="tsdf", texture=True, texture_size=64,
                  fuse_params={"resolution": 32}) if fused else {}
    api_out = tmp_path / "api"
    summary = scanlab.reconstruct(captured, method="ssd", out=str(api_out),
                                  params={"median": 1}, **fusion)
    op_fusion = dict(fuse="TSDF", texture=True, texture_size=64,
                     fuse_params="resolution=32") if fused else {}
    assert bpy.ops.scanlab.reconstruct(method="ssd", capture_dir=captured,
                                       result_dir=str(tmp_path / "op"), params="median=1",
                                       use_panel_params=False, import_result=False,
                                       **op_fusion) == {"FINISHED"}
    api_files, api_metrics = _job_files(api_out)
    op_files, op_metrics = _job_files(tmp_path / "op" / "ssd")
    assert sorted(op_files) == sorted(api_files)
    assert {"result.ply", "depth.pfm", "disparity.pfm", "depth_error.png"} <= set(api_files)
    if fused:
        assert {"mesh.ply", "mesh.obj", "mesh_texture.png"} <= set(api_files)
        assert "fused" in api_metrics
    assert [n for n in api_files if op_files[n] != api_files[n]] == []
    assert op_metrics == api_metrics
    assert set(summary["files"]) == set(api_files) | {"metrics.json"}


def test_reconstruct_imports_a_depth_map_as_points(captured):
    s = bpy.context.scene.scanlab
    assert bpy.ops.scanlab.reconstruct(method="ssd", result_dir="NONE",
                                       import_as="POINTS") == {"FINISHED"}
    obj = bpy.data.objects[s.results[-1].object_name]
    assert len(obj.data.polygons) == 0 and len(obj.data.vertices) > 100


def test_panel_depth_resolution_is_the_error_model(captured):
    from scanlab.addon.panels import stereo_depth_resolution
    from scanlab.core.capture import Capture
    z, dz = stereo_depth_resolution(rigs.find_rig(bpy.context.scene, "stereo"))
    cap = Capture.load(captured)
    left, right = cap.camera("left"), cap.camera("right")
    b, f = np.linalg.norm(left.center - right.center), left.K[0, 0]
    assert dz == pytest.approx(z * z / (b * f), rel=1e-6)
    d = f * b / z  # one pixel less disparity at that depth moves the point back by about dZ
    assert f * b / (d - 1) - z == pytest.approx(dz, rel=2.0 / d)


def test_reconstruct_errors(captured):
    with pytest.raises(RuntimeError, match="no parameter 'nonsense'"):
        bpy.ops.scanlab.reconstruct(method="ssd", params="nonsense=1", result_dir="NONE")
    with pytest.raises(RuntimeError, match="not a capture folder|does not exist"):
        bpy.ops.scanlab.reconstruct(method="ssd", capture_dir="/nonexistent/capture",
                                    result_dir="NONE")


def test_import_result_errors(addon, tmp_path):
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.scanlab.import_result(filepath=str(tmp_path / "none.npz"))
    (tmp_path / "x.obj").write_text("")
    with pytest.raises(RuntimeError, match="cannot import .obj"):
        bpy.ops.scanlab.import_result(filepath=str(tmp_path / "x.obj"))


def test_undo_push_after_import(addon, tmp_path):
    from scanlab.core.io.ply import write_ply
    write_ply(tmp_path / "p.ply", np.eye(3))
    assert "UNDO" in bpy.ops.scanlab.import_result.bl_options
    assert bpy.ops.scanlab.import_result(filepath=str(tmp_path / "p.ply")) == {"FINISHED"}


def test_undo_after_import(addon, tmp_path):
    """What an operator changes lives in undoable Blender data. Called from Python in the
    background Blender pushes no undo step itself, so push the steps the UI would."""
    from scanlab.core.io.ply import write_ply
    write_ply(tmp_path / "u.ply", np.eye(3))
    s = bpy.context.scene.scanlab
    bpy.ops.ed.undo_push(message="before import")
    n, results = len(bpy.data.objects), len(s.results)
    assert bpy.ops.scanlab.import_result(filepath=str(tmp_path / "u.ply")) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Import Result")
    assert len(bpy.data.objects) == n + 1
    bpy.ops.ed.undo()
    assert len(bpy.data.objects) == n and len(bpy.context.scene.scanlab.results) == results
    bpy.ops.ed.redo()
    assert len(bpy.data.objects) == n + 1


class _FakeLayout:
    """Records what a panel draws (bpy cannot draw without a window)."""

    def __init__(self, log):
        self.log = log

    def __getattr__(self, name):
        def call(*args, **kwargs):
            self.log.append((name, args, kwargs))
            if name in ("row", "column", "box", "split"):
                return _FakeLayout(self.log)
            if name == "operator":
                return type("OpProps", (), {})()
            if name == "prop":  # the property must exist, as Blender would require
                owner, prop = args[0], args[1]
                if prop.startswith('["'):
                    assert prop[2:-2] in owner.keys(), prop
                else:
                    assert hasattr(owner, prop), prop
            return None
        return call


def test_panels_draw(captured):
    from scanlab.addon import panels
    log = []
    for cls in panels.CLASSES:
        if issubclass(cls, bpy.types.Panel):
            fake = type("P", (), {"layout": _FakeLayout(log)})()
            cls.draw(fake, bpy.context)
    ops = [a[0] for name, a, k in log if name == "operator"]
    assert {"scanlab.add_rig", "scanlab.capture", "scanlab.reconstruct",
            "scanlab.import_result", "scanlab.update_rig"} <= set(ops)
    props = [a[1] for name, a, k in log if name == "prop"]
    assert '["baseline"]' in props and "capture_dir" in props and "method" in props
    assert "overwrite_result" in props


def test_export_result(addon, tmp_path):
    from scanlab.core.io.ply import read_ply
    from scanlab.addon import importers
    from scanlab.core import results as R
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    obj = importers.import_result(R.Mesh(verts, np.array([[0, 1, 2]]), colors=np.eye(3)), "exp")
    for fmt in ("PLY", "OBJ", "GLB"):
        path = tmp_path / f"out_{fmt}"
        assert bpy.ops.scanlab.export_result(filepath=str(path), format=fmt,
                                             object=obj.name) == {"FINISHED"}
        ext = {"PLY": ".ply", "OBJ": ".obj", "GLB": ".glb"}[fmt]
        assert os.path.getsize(tmp_path / f"out_{fmt}{ext}") > 0
    data = read_ply(tmp_path / "out_PLY.ply")
    np.testing.assert_allclose(data["points"], verts, atol=1e-6)
    np.testing.assert_allclose(data["colors"], np.eye(3), atol=1 / 255)


def test_rig_presets(addon):
    from scanlab.addon import panels
    presets = sorted(p for p in os.listdir(panels.PRESETS_DIR) if p.endswith(".py"))
    assert len(presets) >= 3
    kinds = rigs.kinds()
    ran = 0
    for name in presets:
        path = os.path.join(panels.PRESETS_DIR, name)
        with open(path) as f:
            kind = f.read().split('kind="', 1)[1].split('"', 1)[0]
        assert kind in kinds, f"preset {name} uses rig {kind!r}, which has no builder"
        reset_scene()
        obj = assets.build_asset("sphere")
        bpy.context.view_layer.objects.active = obj
        assert bpy.ops.script.execute_preset(filepath=path,
                                             menu_idname="SCANLAB_MT_rig_presets") == {"FINISHED"}
        assert rigs.find_rig(bpy.context.scene, kind) is not None, name
        ran += 1
    assert ran == len(presets)
