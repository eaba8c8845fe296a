"""Patch-based MVS (``pmvs``) on a synthetic ray-cast capture (no Blender).

Scene: the unit sphere with a fine 3D colour texture (``texture_frequency=30``: wavelengths
of 6 to 16 pixels), seen by 24 cameras on two rings (12 at 40 degrees, 12 at -25 degrees
elevation, distance 4) at 128x96 pixels, so a pixel is about 2.2 cm on the surface. The
true surface is known analytically (|X| = 1), so accuracy is measured as the radial error of
every patch centre, and completeness against 100 000 samples of the true surface.
Tolerances are stated with each check; they sit above the figures measured when written.
"""

import time

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.camera import Camera
from scanlab.core.errors import CancelledError, InputError
from scanlab.core.io.ply import read_ply
from scanlab.core.metrics import accuracy_completeness
from scanlab.core.multiview import pmvs as pmvs_module
from ..scenes.multiview import SpherePit, synthetic_capture
from scanlab.core.multiview.views import load_views

RINGS = ((12, 40.0), (12, -25.0))
LIGHT = np.array([0.3, -0.4, 0.85]) / np.linalg.norm([0.3, -0.4, 0.85])
AMBIENT = 0.5


@pytest.fixture(scope="module")
def sphere():
    scene = SpherePit(texture_frequency=30.0)
    return scene, synthetic_capture(scene, rings=RINGS, width=128, height=96,
                                    surface_samples=100000)


@pytest.fixture(scope="module")
def run(sphere):
    _, cap = sphere
    m = registry.get("pmvs")
    messages = []
    t0 = time.perf_counter()
    res = m.run(cap, m.resolve({}), progress=lambda f, msg: messages.append((f, msg)))
    return res, messages, time.perf_counter() - t0  # the wall time seen from outside


def test_registered():
    m = registry.get("pmvs")
    assert m.family == "multiview" and m.result == "points"
    assert set(m.rigs) == {"ring", "turntable"}
    p = {q.name: q.default for q in m.params}
    # the paper's settings: gamma = 3, mu = 7 (PMVS2's wsize), beta = 2, 3 iterations
    assert (p["min_views"], p["window"], p["cell"], p["iterations"]) == (3, 7, 2, 3)


@pytest.fixture(scope="module")
def hull(sphere):
    """The trivial baseline: the visual hull at 160^3 (a voxel 0.4 % of the diagonal), which
    on this convex object is the true surface up to its voxels."""
    _, cap = sphere
    m = registry.get("visual_hull")
    return m.run(cap, m.resolve({"resolution": 160, "colors": False})).surface_points().points


def test_patches_lie_on_the_true_surface(sphere, run, hull):
    _, cap = sphere
    res = run[0]
    assert len(res) > 3000
    radial = np.abs(np.linalg.norm(res.points, axis=1) - 1.0) / cap.diagonal
    radial_vh = np.abs(np.linalg.norm(hull, axis=1) - 1.0) / cap.diagonal
    # distance to the true surface, 90 % / 99 % of the points, in % of the diagonal.
    # measured: pmvs 0.089 / 0.137; visual hull 0.42 / -
    q90, q99 = np.quantile(radial, [0.9, 0.99])
    assert q90 < 0.0015 and q99 < 0.0025, (q90, q99)
    assert q90 < 0.35 * np.quantile(radial_vh, 0.9)
    surf = cap.surface_points()
    r = accuracy_completeness(res.points, surf, cap.diagonal)
    r_vh = accuracy_completeness(hull, surf, cap.diagonal)
    # against the 100 000 surface samples (their spacing bounds it from below).
    # measured: pmvs 0.288 % / 0.960, visual hull 0.47 % / 0.992
    assert r["accuracy_rel"] < 0.0035 and r["accuracy_rel"] < 0.8 * r_vh["accuracy_rel"], \
        (r, r_vh)
    # completeness: the hull of a convex object is complete by construction, so the bound is
    # the measured figure's (the poles are seen more than 60 degrees off their normal); the
    # baseline is the matching alone, without expansion (iterations=0): 0.275
    assert r["completeness"] > 0.93, r


def test_normals_and_colours(run):
    res = run[0]
    true_n = res.points / np.linalg.norm(res.points, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.sum(res.normals * true_n, axis=1), -1, 1)))
    # measured: median 0.6 deg, 90 % 1.5 deg
    assert np.median(ang) < 2.0 and np.quantile(ang, 0.9) < 5.0
    assert np.allclose(np.linalg.norm(res.normals, axis=1), 1.0, atol=1e-6)
    # colour: the reference image at the patch centre, i.e. albedo times Lambert shading up
    # to the sub-pixel offset of the centre and pixel sampling (measured median 0.01)
    scene = SpherePit(texture_frequency=30.0)
    shade = AMBIENT + (1 - AMBIENT) * np.maximum(0.0, true_n @ LIGHT)
    expect = scene.albedo(res.points) * shade[:, None]
    assert np.median(np.abs(res.colors - expect)) < 0.03
    assert res.attributes["score"].min() >= 0.7 - 1e-6  # ncc_threshold
    assert res.attributes["views"].min() >= 3  # min_views, the reference included


def test_progress_stages_and_stats(run):
    res, messages, wall = run
    fractions = [f for f, _ in messages]
    assert all(0.0 <= f <= 1.0 for f in fractions)
    assert all(b >= a - 1e-9 for a, b in zip(fractions, fractions[1:]))
    text = " | ".join(m for _, m in messages)
    for stage in ("matching", "expansion 1/3", "expansion 3/3", "filtering 1/3",
                  "filtering 3/3"):
        assert stage in text, stage
    st = res.extras["stats"]
    assert st["patches"] == len(res) and len(st["iterations"]) == 3
    # the rate is that of the run as timed from outside (the method's clock starts after the
    # views are loaded: measured 0.97 of the wall time)
    assert 0.5 * wall < st["seconds"] <= wall
    assert st["patches_per_second"] * wall == pytest.approx(len(res), rel=0.5)
    assert st["seed_patches"] < st["patches"]  # the expansion did the bulk of the work


def test_ply_keeps_normals_colours_scores(run, tmp_path):
    res = run[0]
    path = tmp_path / "pmvs.ply"
    res.save(path)
    d = read_ply(path)
    assert np.allclose(d["normals"], res.normals, atol=1e-6)
    assert np.allclose(d["colors"], np.clip(res.colors, 0, 1), atol=1 / 255 + 1e-6)
    assert "score" in d.get("attributes", d)


def test_filters_remove_outliers(sphere, run):
    """Copies of real patches pushed 10 pixel footprints off the surface (in front of it and
    behind it) keep their visibility rows and a high score; the filters must remove them and
    keep the surface."""
    _, cap = sphere
    res = run[0]
    m = registry.get("pmvs")
    params = m.resolve({})
    views = load_views(cap, need_images=True)
    patches = pmvs_module._Patches(views.n)
    ref = res.attributes["reference"].astype(np.int64)
    foot = pmvs_module._footprint(views, res.points, ref)
    vis = _vis_rows(views, res)
    patches.add(res.points, res.normals, ref, vis, res.attributes["score"].astype(float),
                res.colors.astype(float), foot)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(res), 200, replace=False)
    sign = np.where(np.arange(200) % 2 == 0, 1.0, -1.0)[:, None]
    fake = res.points[pick] + sign * 10 * foot[pick, None] * res.normals[pick]
    patches.add(fake, res.normals[pick], ref[pick], vis[pick],
                np.full(200, 0.95), res.colors[pick].astype(float),
                pmvs_module._footprint(views, fake, ref[pick]))
    n_true = len(res)
    pmvs_module._filter(views, params, patches)
    r = np.linalg.norm(patches.centers, axis=1)
    outliers_left = np.sum(np.abs(r - 1.0) > 5 * pmvs_module._footprint(views, patches.centers,
                                                                          patches.ref))
    assert outliers_left <= 10  # of 200 (measured 0)
    assert len(patches) - outliers_left >= 0.97 * n_true  # measured 0.99


def _facing(views, res):
    """(N, n) cosine between each patch's normal and the direction to each camera."""
    d = views.centers[None] - res.points[:, None]
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    return np.einsum("pcj,pj->pc", d, res.normals)


def _vis_rows(views, res):
    """V*(p) recomputed from the geometry: cameras within 60 degrees of the normal."""
    return np.where(_facing(views, res) >= 0.5, 2, 0).astype(np.uint8)


def test_cancel_stops_between_stages(sphere):
    _, cap = sphere
    m = registry.get("pmvs")
    with pytest.raises(CancelledError):
        m.run(cap, m.resolve({}), cancelled=lambda: True)
    seen = []

    with pytest.raises(CancelledError):  # Esc while matching the second image
        m.run(cap, m.resolve({}), progress=lambda f, msg: seen.append(msg),
              cancelled=lambda: any("image 2/" in s for s in seen))
    assert not any("expansion" in s for s in seen)


def test_bad_input(sphere):
    scene, cap = sphere
    m = registry.get("pmvs")
    with pytest.raises(InputError, match="odd"):
        m.run(cap, m.resolve({"window": 6}))
    ortho = synthetic_capture(scene, rings=((3, 30.0),), width=64, height=48)
    c = ortho.cameras[0]
    ortho.cameras[0] = Camera(c.name, c.width, c.height, c.K, c.R, c.t, "orthographic")
    with pytest.raises(InputError, match="perspective"):
        m.run(ortho, m.resolve({}))


class _Plain(SpherePit):
    """The sphere without texture: nothing to match."""

    def albedo(self, points):
        return np.full((len(np.asarray(points).reshape(-1, 3)), 3), 0.5, np.float32)


def test_textureless_object_is_refused():
    cap = synthetic_capture(_Plain(), rings=((6, 30.0),), width=96, height=72)
    m = registry.get("pmvs")
    with pytest.raises(InputError, match="textured"):
        m.run(cap, m.resolve({}))


def test_each_patch_owns_its_reference_cell(sphere, run):
    """The bound of the expansion: a patch is made only in an image cell that holds no
    patch yet (a seed only in a cell of its image without one), so no two patches share the
    cell their centre projects to in their reference image, and there are fewer patches
    than cells in the silhouettes."""
    _, cap = sphere
    res = run[0]
    views = load_views(cap, need_images=True)
    ref = res.attributes["reference"].astype(np.int64)
    cam = np.einsum("pij,pj->pi", views.R[ref], res.points) + views.t[ref]
    fx, _, cx, fy, cy = views.intr[ref].T
    u = fx * cam[:, 0] / cam[:, 2] + cx
    v = fy * cam[:, 1] / cam[:, 2] + cy
    cell = registry.get("pmvs").resolve({})["cell"]
    key = np.stack([ref, np.floor((v + 0.5) / cell), np.floor((u + 0.5) / cell)], axis=1)
    assert len(np.unique(key, axis=0)) == len(res)
    st = res.extras["stats"]
    assert max(it["expanded"] for it in st["iterations"]) <= st["silhouette_cells"]
