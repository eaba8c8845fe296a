"""Volumetric multi-view methods on synthetic ray-cast captures (no Blender).

Scenes: a textured unit sphere, and the same sphere with a spherical pit (radius 0.5 at
(0, 0, 1.1): a dish 0.29 deep that no silhouette shows). Cameras: 12 at 40 degrees elevation
and 12 at -25 degrees, distance 4, 160x120 pixels (a pixel is about one voxel at 96^3).
Tolerances are stated with each check; they sit above the figures measured when written.
"""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.errors import CaptureError, InputError, MemoryLimitError
from scanlab.core.metrics import accuracy_completeness
from ..scenes.multiview import SpherePit, synthetic_capture

RINGS = ((12, 40.0), (12, -25.0))


@pytest.fixture(scope="module")
def pit():
    scene = SpherePit(pit_radius=0.5)
    return scene, synthetic_capture(scene, rings=RINGS)


@pytest.fixture(scope="module")
def sphere():
    scene = SpherePit()
    return scene, synthetic_capture(scene, rings=RINGS)


def _run(name, capture, **overrides):
    m = registry.get(name)
    return m.run(capture, m.resolve(overrides))


def _sdf_grid(scene, grid):
    allc = grid.centers(np.ones_like(grid.occupancy))
    return scene.sdf(allc).reshape(grid.occupancy.shape)


@pytest.fixture(scope="module")
def pit_hull(pit):
    return _run("visual_hull", pit[1], resolution=96)


def test_registered():
    names = {m.name for m in registry.methods(family="multiview")}
    assert {"visual_hull", "voxel_coloring", "space_carving"} <= names
    for kind in ("turntable", "ring"):
        params = {p.name: p for p in registry.rig(kind)["params"]}
        assert params["views"].default == 24
        assert "elevation_deg" in params and "distance" in params
    assert "rings" in {p.name for p in registry.rig("ring")["params"]}
    assert registry.get("space_carving").param("threshold").default > 0


def test_visual_hull_contains_the_object(pit, pit_hull):
    scene, cap = pit
    g = pit_hull
    sd = _sdf_grid(scene, g)
    # every voxel whose centre is inside the object, and every voxel the surface passes
    # through (|sdf| <= half a voxel), is kept: none may be missing
    assert not np.any((sd <= 0) & ~g.occupancy)
    assert not np.any((np.abs(sd) <= 0.5 * g.voxel_size) & ~g.occupancy)
    # the pit stays filled: the voxel above the dish bottom at the pit axis is occupied
    i, j, k = np.round((np.array([0.0, 0.0, 0.75]) - g.origin) / g.voxel_size).astype(int)
    assert sd[i, j, k] > 0.1 and g.occupancy[i, j, k]
    # and bounded: nothing farther outside than the filled pit (measured 0.39 m)
    assert sd[g.occupancy].max() < 0.45
    assert g.colors is not None and g.colors[g.extras["surface"]].max() > 0.2


def test_visual_hull_accuracy(pit, pit_hull):
    _, cap = pit
    r = accuracy_completeness(pit_hull.surface_points().points, cap.surface_points(),
                              cap.diagonal)
    # measured: accuracy 0.95 % of the diagonal, completeness 0.935 at 96^3
    assert r["accuracy_rel"] < 0.015
    assert r["completeness"] > 0.85


def _outside_silhouettes(cap, grid):
    """Per camera, the share of the grid's occupied voxel centres that project outside its
    silhouette (the ground-truth mask, at the nearest pixel)."""
    pts = grid.centers()
    out = []
    for cam in cap.cameras:
        uv, _ = cam.project(pts)
        u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
        inside = (u >= 0) & (v >= 0) & (u < cam.width) & (v < cam.height)
        mask = cap.gt(cam.name, "mask")
        inside[inside] = mask[v[inside], u[inside]]
        out.append(1.0 - inside.mean())
    return np.array(out)


def test_visual_hull_classic_is_inside_conservative(pit, pit_hull):
    cap = pit[1]
    g2 = _run("visual_hull", cap, resolution=96, conservative=False, colors=False)
    assert not np.any(g2.occupancy & ~pit_hull.occupancy)
    assert g2.occupancy.sum() < pit_hull.occupancy.sum()
    # the classic hull is the intersection of every camera's cone: its voxel centres project
    # into every silhouette, exactly (measured: none outside any of the 24; with the last
    # view left out, 0.06 % of them fall outside its silhouette)
    outside = _outside_silhouettes(cap, g2)
    assert np.all(outside == 0), outside


@pytest.fixture(scope="module")
def cup():
    """A deeper pit (radius 0.6 at (0, 0, 1): a dish 0.4 deep, 1.15 wide)."""
    scene = SpherePit(pit_radius=0.6, pit_center=(0.0, 0.0, 1.0))
    return scene, synthetic_capture(scene, rings=RINGS)


def test_space_carving_recovers_the_concavity(cup):
    scene, cap = cup
    vh = _run("visual_hull", cap, resolution=96, colors=False)
    g = _run("space_carving", cap, resolution=96)
    # the photo hull is contained in the visual hull
    assert g.occupancy.shape == vh.occupancy.shape
    assert not np.any(g.occupancy & ~vh.occupancy)
    assert g.extras["carved"][-1] == 0  # converged: the last pass carved nothing
    sd = _sdf_grid(scene, g)
    # true-surface voxels never carved: of the voxels whose centre is 0.5 to 2 voxels inside
    # the object, fewer than 1 % are carved (measured 0.00 %); the voxels the surface cuts
    # with their centre less than half a voxel inside are a discretisation matter (~15 %)
    band = (sd <= -0.5 * g.voxel_size) & (sd > -2 * g.voxel_size)
    carved = np.mean(~g.occupancy[band])
    assert carved < 0.01, f"{carved:.2%} of the true-surface voxels were carved"
    # the pit is carved open: the voxel 0.15 m above the dish bottom is gone
    i, j, k = np.round((np.array([0.0, 0.0, 0.55]) - g.origin) / g.voxel_size).astype(int)
    assert vh.occupancy[i, j, k] and not g.occupancy[i, j, k]
    surf = cap.surface_points()
    vh_pts, sc_pts = vh.surface_points().points, g.surface_points().points
    r_vh = accuracy_completeness(vh_pts, surf, cap.diagonal)
    r = accuracy_completeness(sc_pts, surf, cap.diagonal)
    # over the whole object, measured at 96^3 with the defaults (tuned on Cycles renders of
    # the cup: 27 points per voxel, combined check): visual hull 1.10 % / 0.885, space carving
    # 1.12 % / 0.901 in 19 passes. The accuracy is the voxels' (1.6 voxels) for both, the pit
    # being 12 % of the surface: it is bounded near the measured figure only; the completeness
    # must also beat the hull's
    assert r["accuracy_rel"] < 0.013
    assert r["completeness"] > 0.893 and r["completeness"] > r_vh["completeness"] + 0.008
    # in the pit, which the visual hull cannot see: the true dish (2153 of 17537 samples)
    # and the result points above it (within 0.45 of the axis, z > 0.3). Measured: dish
    # completeness hull 0.061, space carving 0.190; accuracy of the points above the dish
    # hull 12.9 %, space carving 3.6 % of the diagonal
    dish = (np.linalg.norm(surf - np.asarray(scene.pit_center), axis=1) < scene.pit_radius) & \
        (np.linalg.norm(surf, axis=1) < 1 - 1e-4)

    def above_dish(p):
        return p[(np.hypot(p[:, 0], p[:, 1]) < 0.45) & (p[:, 2] > 0.3)]

    d_vh = accuracy_completeness(vh_pts, surf[dish], cap.diagonal)["completeness"]
    d_sc = accuracy_completeness(sc_pts, surf[dish], cap.diagonal)["completeness"]
    assert d_sc > 0.15 and d_sc > d_vh + 0.08, (d_sc, d_vh)
    a_vh = accuracy_completeness(above_dish(vh_pts), surf, cap.diagonal)["accuracy_rel"]
    a_sc = accuracy_completeness(above_dish(sc_pts), surf, cap.diagonal)["accuracy_rel"]
    assert a_sc < 0.05 and a_sc < 0.5 * a_vh, (a_sc, a_vh)


def test_voxel_coloring_ring_above():
    scene = SpherePit(pit_radius=0.5)
    cap = synthetic_capture(scene, rings=((16, 45.0),))
    # these renders are noise-free and their texture smooth: a tighter threshold than the
    # default, which is set for Cycles renders at a few samples (tests/blender/test_voxel_cup)
    g = _run("voxel_coloring", cap, resolution=96, threshold=0.07)
    vh = _run("visual_hull", cap, resolution=96, colors=False)
    assert not np.any(g.occupancy & ~vh.occupancy)
    pts = g.centers()
    sd = scene.sdf(pts) / g.voxel_size
    # the coloured voxels hug the surface: measured 5-95 % of their distances -1.1 .. 1.0
    # voxel
    lo, hi = np.quantile(sd, [0.05, 0.95])
    assert lo > -1.6 and hi < 1.6
    surf = cap.surface_points()
    r = accuracy_completeness(pts, surf, cap.diagonal)
    assert r["accuracy_rel"] < 0.015
    # completeness on what the cameras (all 45 degrees up) see: the upper half (measured 0.99)
    r_up = accuracy_completeness(pts, surf[surf[:, 2] > 0], cap.diagonal)
    assert r_up["completeness"] > 0.9
    # colours: compare with the shaded albedo at the nearest true surface point
    from scipy.spatial import cKDTree
    _, idx = cKDTree(surf).query(pts)
    near = surf[idx]
    n = near / np.linalg.norm(near, axis=1, keepdims=True)
    l = np.array([0.3, -0.4, 0.85]) / np.linalg.norm([0.3, -0.4, 0.85])
    truth = scene.albedo(near) * (0.5 + 0.5 * np.maximum(0, n @ l))[:, None]
    err = np.abs(g.colors[g.occupancy] - truth).mean(axis=1)
    outer = np.linalg.norm(near - np.array(scene.pit_center), axis=1) > scene.pit_radius + 0.05
    assert np.median(err[outer]) < 0.05


def test_voxel_coloring_refuses_cameras_all_around(sphere):
    with pytest.raises(InputError, match="convex hull"):
        _run("voxel_coloring", sphere[1], resolution=24)


def test_mesh_of_the_hull(sphere):
    scene, cap = sphere
    g = _run("visual_hull", cap, resolution=48, mesh=True)
    mesh = g.extras["mesh"]
    assert len(mesh.faces) > 1000 and mesh.colors.shape == (len(mesh.vertices), 3)
    d = scene.sdf(mesh.vertices)
    assert np.quantile(np.abs(d), 0.9) < 2 * g.voxel_size
    c = mesh.vertices.mean(axis=0)
    out = np.einsum("ij,ij->i", mesh.normals, mesh.vertices - c)
    assert np.mean(out > 0) > 0.95  # normals point outward


def test_errors(sphere, monkeypatch):
    _, cap = sphere
    from scanlab.core.capture import Capture
    one = Capture("ring", cap.cameras[:1], cap.frames[:1], ground_truth=cap.ground_truth,
                  object=cap.object, arrays=cap._arrays)
    with pytest.raises(InputError, match="at least 2 views"):
        _run("visual_hull", one)
    nobounds = Capture("ring", cap.cameras, cap.frames, ground_truth=cap.ground_truth,
                       arrays=cap._arrays)
    with pytest.raises(CaptureError, match="bounds"):
        _run("visual_hull", nobounds)
    arrays = dict(cap._arrays)
    name = cap.cameras[3].name
    arrays[f"ground_truth/{name}_mask.png"] = np.zeros((120, 160), np.float32)
    empty = Capture("ring", cap.cameras, cap.frames, ground_truth=cap.ground_truth,
                    object=cap.object, arrays=arrays)
    with pytest.raises(InputError, match=f"silhouette of camera '{name}' is empty"):
        _run("visual_hull", empty)
    nomask = Capture("ring", cap.cameras, cap.frames, object=cap.object, arrays=cap._arrays)
    with pytest.raises(CaptureError, match="has no object mask"):
        _run("visual_hull", nomask, silhouette="mask")
    monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", "1")
    with pytest.raises(MemoryLimitError, match="lower the resolution"):
        _run("visual_hull", cap, resolution=512)


def test_background_silhouettes_match_masks(sphere):
    _, cap = sphere
    from scanlab.core.multiview.views import load_views
    from scipy import ndimage
    a = load_views(cap, "mask", need_images=False)
    b = load_views(cap, "background", background_threshold=0.02, need_images=False)
    # they differ only where a pixel is partly covered (the renders are anti-aliased): on
    # the silhouette's boundary
    edge = np.stack([ndimage.binary_dilation(m) & ~ndimage.binary_erosion(m) for m in a.masks])
    differ = a.masks != b.masks
    assert differ.any() and not np.any(differ & ~edge)


def test_panel_grid_estimate_is_what_the_method_refuses(sphere, monkeypatch):
    """The panel's memory figure (grid_estimate) is the allocation the method checks."""
    from scanlab.core.errors import MemoryLimitError
    from scanlab.core.multiview.grid import grid_estimate
    _, cap = sphere
    lo, hi = cap.bounds
    for name in ("visual_hull", "space_carving"):
        dims, _, need = grid_estimate(lo, hi, name, 96)
        monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", str((need - 1) / 1024 ** 2))
        with pytest.raises(MemoryLimitError, match=f"{need / 1024 ** 2:.0f} MB"):
            _run(name, cap, resolution=96)
        monkeypatch.setenv("SCANLAB_MEMORY_LIMIT_MB", str((need + 1) / 1024 ** 2))
        grid = _run(name, cap, resolution=96)
        assert tuple(grid.occupancy.shape) == tuple(dims)
