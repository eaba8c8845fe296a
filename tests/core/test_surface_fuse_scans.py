"""``scan --fuse / --texture`` in core: several scans of a textured sphere fused, unwrapped,
baked and written, checked against the analytic surface and the captured images."""

import os

import numpy as np
import pytest

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.capture import Capture
from scanlab.core.errors import InputError
from scanlab.core.io.ply import read_ply
from scanlab.core.results import DepthMap, PointCloud
from scanlab.core.surface import colour_views, fuse_scans, write_textured
from ..scenes.surface import render_textured_sphere, sphere_points

R = 0.5
DIAG = 2 * R * np.sqrt(3)
NOISE = 2e-4 * DIAG  # depth noise of the simulated scanner (metres)


def _camera(name, azimuth_deg, elevation_deg):
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    eye = 2.2 * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
    Rm, t = look_at(eye, [0, 0, 0], (0, 0, 1))
    return Camera(name, 160, 120, intrinsics(160, 120, 150), Rm, t)


def _scan(k, azimuth_deg, rng):
    """One 'scan': an in-memory capture (one camera, colour image, ground truth) and the
    depth map a scanner would return (the true depth with noise)."""
    cam = _camera(f"view{k}", azimuth_deg, 25.0 if k % 2 == 0 else -25.0)
    img, mask, depth = render_textured_sphere(cam, R)
    surf, _ = sphere_points(200_000, R, seed=11)
    arrays = {"images/cam.exr": img, "gt/depth.pfm": depth, "gt/mask.png": mask.astype(np.float32),
              "gt/surface.ply": surf}
    cap = Capture("synthetic", [cam], [{"camera": cam.name, "image": "images/cam.exr"}],
                  ground_truth={cam.name: {"depth": "gt/depth.pfm", "mask": "gt/mask.png"}},
                  object={"bounds_min": [-R] * 3, "bounds_max": [R] * 3,
                          "surface": "gt/surface.ply"}, arrays=arrays)
    noisy = np.where(mask, depth + rng.normal(scale=NOISE, size=depth.shape), np.nan)
    return DepthMap(noisy.astype(np.float32), cam, mask=mask), cap


@pytest.fixture(scope="module")
def scans():
    rng = np.random.default_rng(5)
    pairs = [_scan(k, 360.0 * k / 4, rng) for k in range(4)]
    return [p[0] for p in pairs], [p[1] for p in pairs]


@pytest.fixture(scope="module")
def textured(scans):
    # a coarse grid keeps xatlas' charting (its slowest step) short
    results, caps = scans
    return fuse_scans(results, caps, method="poisson", texture=True, texture_size=512, depth=5)


def test_poisson_fusion_is_watertight_and_accurate(scans):
    results, caps = scans
    mesh, tex, m = fuse_scans(results, caps, method="poisson", depth=6)
    assert tex is None and "texture" not in m
    assert m["watertight"] and m["holes"] == 0 and m["views"] == 4
    err = np.abs(np.linalg.norm(mesh.vertices, axis=1) - R)
    # depth 6 (64 cells over 1.1 x the sphere): a cell is 0.9 % of the diagonal
    assert np.quantile(err, 0.9) < 0.004 * DIAG
    assert m["surface"]["accuracy_rel"] < 0.005
    assert m["surface"]["completeness"] > 0.95


def test_baked_texture_matches_the_captures(textured, scans):
    mesh, tex, m = textured
    assert tex.shape == (512, 512, 3)
    assert set(m["texture"]["psnr_db"]) == {f"view_{k:02d}/view{k}" for k in range(4)}
    assert m["texture"]["psnr_db_mean"] > 25.0
    assert m["texture"]["psnr_linear_peak_db_mean"] > 25.0
    assert m["texture"]["coverage"] > 0.9
    # the PSNR in the metrics is the one of an independent re-render
    from scanlab.core.surface import render_textured
    cam = scans[1][0].cameras[0]
    img, mask, _ = render_textured_sphere(cam, R)
    out, covered = render_textured(mesh, tex, cam)
    sel = covered & mask
    mse = np.mean((np.clip(out[sel], 0, 1) - img[sel]) ** 2)
    psnr = 10 * np.log10(img[sel].max() ** 2 / mse)
    assert psnr == pytest.approx(m["texture"]["psnr_linear_peak_db"]["view_00/view0"], abs=0.01)
    assert psnr > 25.0


def test_tsdf_fusion_of_the_scans(scans):
    results, caps = scans
    mesh, tex, m = fuse_scans(results, caps, method="tsdf", resolution=96)
    assert tex is None and "weight" in mesh.attributes
    err = np.abs(np.linalg.norm(mesh.vertices, axis=1) - R)
    assert np.quantile(err, 0.9) < 0.003 * DIAG
    assert m["surface"]["completeness"] > 0.9


def test_written_files_round_trip(textured, tmp_path):
    mesh, tex, _ = textured
    names = write_textured(str(tmp_path), mesh, tex)
    assert names == ["mesh.ply", "mesh_texture.png", "mesh.obj", "mesh.mtl"]
    back = read_ply(str(tmp_path / "mesh.ply"))
    assert np.allclose(back["points"], mesh.vertices, atol=1e-6)
    assert np.array_equal(back["faces"], mesh.faces)
    extra = {k for k in back if k not in ("points", "faces", "normals", "colors")}
    assert {"s", "t"} <= extra or {"s", "t"} <= set(back.get("attributes", {}))
    lines = (tmp_path / "mesh.obj").read_text().splitlines()
    assert sum(ln.startswith("v ") for ln in lines) == len(mesh.vertices)
    assert sum(ln.startswith("vt ") for ln in lines) == len(mesh.vertices)
    faces = [ln for ln in lines if ln.startswith("f ")]
    assert len(faces) == len(mesh.faces)
    a, b = faces[0].split()[1].split("/")
    assert a == b == str(mesh.faces[0, 0] + 1)
    assert "map_Kd mesh_texture.png" in (tmp_path / "mesh.mtl").read_text()
    assert os.path.getsize(tmp_path / "mesh_texture.png") > 1000


def test_points_without_normals_are_fused_and_bad_calls_refused(scans):
    results, caps = scans
    cloud = PointCloud(np.concatenate([r.to_points().points for r in results]))
    mesh, _, m = fuse_scans([cloud], caps[:1], method="poisson", depth=6)
    assert m["watertight"] and m["surface"]["completeness"] > 0.9
    with pytest.raises(InputError, match="one capture per result"):
        fuse_scans(results, caps[:2], method="tsdf")
    with pytest.raises(InputError, match="fusion method"):
        fuse_scans(results, caps, method=None, texture=True)
    with pytest.raises(InputError, match="no triangles"):
        fuse_scans([cloud], caps[:1], method=None, texture=True)


def test_colour_views_picks_the_plain_frame():
    cam = _camera("c", 0.0, 0.0)
    white = np.full((120, 160, 3), 0.8, np.float32)
    stripes = np.zeros((120, 160, 3), np.float32)
    cap = Capture("structured_light", [cam],
                  [{"camera": "c", "image": "a", "pattern": "gray"},
                   {"camera": "c", "image": "b", "pattern": "white"}],
                  arrays={"a": stripes, "b": white})
    cams, imgs = colour_views(cap)
    assert len(cams) == 1 and np.allclose(imgs[0], 0.8)


def test_scan_options_are_checked_before_anything_runs(tmp_path, capsys):
    from scanlab.jobs.cli import main
    from scanlab.jobs.fused_scan import resolve_options
    assert resolve_options("stereo") is None
    opts = resolve_options("stereo", fuse="tsdf", fuse_params={"resolution": "96"})
    assert opts["views"] == 3 and opts["params"] == {"resolution": 96}
    assert resolve_options("ring", fuse="poisson")["views"] == 1
    assert resolve_options("tof", texture=True)["views"] == 1
    for kwargs, msg in (({"fuse": "marching"}, "not one of"), ({"views": 3}, "needs --fuse"),
                        ({"fuse": "tsdf", "views": 0}, "from 1 to 36"),
                        ({"texture": True, "views": 2}, "needs --fuse"),
                        ({"fuse": "tsdf", "fuse_params": {"depth": 7}}, "takes resolution"),
                        ({"fuse": "poisson", "fuse_params": {"depth": "7.5"}}, "depth must be an integer"),
                        ({"fuse": "poisson", "fuse_params": {"depth": 12}}, "above its maximum"),
                        ({"texture": True, "texture_size": 10}, "64")):
        with pytest.raises(InputError, match=msg):
            resolve_options("stereo", **kwargs)
    # on the command line: one line, exit status 2, no output folder (Blender never starts)
    out = tmp_path / "never"
    assert main(["scan", "sphere", "--rig", "tof", "--method", "tof", "--views", "2",
                 "--out", str(out)]) == 2
    assert "needs --fuse" in capsys.readouterr().err and not out.exists()


def test_fusion_parameters_are_the_registry_s(tmp_path, capsys):
    """The fusion methods and their parameters are one list (core.registry steps): the option
    check, scanlab mesh --set and docs/methods.md all take it from there."""
    from scanlab.core import registry
    from scanlab.core.io.ply import write_ply
    from scanlab.core.surface import FUSE_METHODS
    from scanlab.jobs.cli import main, methods_markdown
    from scanlab.jobs.fused_scan import resolve_options
    from scanlab.core.surface.merge import MERGE_PARAMS
    steps = {s.name: s for s in registry.steps("fusion")}
    assert sorted(steps) == sorted(FUSE_METHODS)
    assert registry.step("merge").params == MERGE_PARAMS  # scanlab merge --set
    md = methods_markdown()
    assert "## `scanlab merge`" in md and all(f"| `{p.name}` |" in md for p in MERGE_PARAMS)
    for st in steps.values():
        assert f"### `{st.name}`" in md
        for p in st.params:
            assert f"| `{p.name}` | {p.type.__name__} |" in md
        # every parameter is accepted by the option check, coerced to its type
        for p in st.params:
            value = 9 if p.type is int else 0.01
            assert resolve_options("stereo", fuse=st.name,
                                   fuse_params={p.name: str(value)})["params"][p.name] == value
    pts, nrm = sphere_points(2000, radius=0.5, seed=1)[:2]
    write_ply(tmp_path / "points.ply", pts, normals=nrm)
    out = tmp_path / "mesh.ply"
    # a Poisson parameter given to tsdf: one line naming tsdf's own (it reached the core
    # function as an unexpected keyword before)
    assert main(["mesh", str(tmp_path / "points.ply"), "--method", "tsdf", "--set", "depth=6",
                 "--out", str(out)]) == 2
    assert "mesh --method tsdf takes resolution, voxel_size, truncation" in capsys.readouterr().err
    assert main(["mesh", str(tmp_path / "points.ply"), "--method", "poisson", "--set",
                 "depth=11", "--out", str(out)]) == 2
    assert "depth = 11 is above its maximum 10" in capsys.readouterr().err and not out.exists()


def test_fusion_memory_is_checked_before_more_views(scans, monkeypatch):
    from scanlab.core.errors import MemoryLimitError
    from scanlab.jobs.fused_scan import check_memory, resolve_options
    cap = scans[1][0]
    check_memory(cap, resolve_options("tof", fuse="tsdf"))  # 128^3 fits the default limit
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "16")
    with pytest.raises(MemoryLimitError, match="TSDF volume"):
        check_memory(cap, resolve_options("tof", fuse="tsdf"))  # 138^3 x 20 bytes = 50 MB
    check_memory(cap, resolve_options("tof", fuse="tsdf", fuse_params={"resolution": 64}))
    with pytest.raises(MemoryLimitError, match="Poisson grid"):
        check_memory(cap, resolve_options("tof", fuse="poisson"))
