"""Photometric methods on numpy-rendered scenes (tests/scenes/photometric.py), no Blender.

Tolerances are stated where they are asserted; the figures come from the issue (7).
"""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.capture import Capture, CaptureWriter
from scanlab.core.errors import CaptureError, InputError, ScanLabError
from scanlab.core.metrics import worst_view_cosine
from ..scenes import photometric as S
from scanlab.core.photometric.calibration import calibrate_lights
from scanlab.core.photometric.helmholtz import helmholtz_stereo, reciprocal_pairs
from scanlab.core.photometric.integrate import (align_depth, frankot_chellappa,
                                                integrate_normals, nested_dissection)
from scanlab.core.photometric.lambertian import angular_error, photometric_stereo
from scanlab.core.photometric.lights import LightArrays, dome_stack


def run(name, capture, **overrides):
    m = registry.get(name)
    return m.run(capture, m.resolve(overrides))


def normal_error(result, capture, region=None):
    cam = capture.camera()
    mask = capture.gt(cam.name, "mask") if region is None else region
    return angular_error(result.normals, capture.gt(cam.name, "normals"), mask)


# --- registry ---------------------------------------------------------------------------

def test_methods_and_rigs_registered():
    names = {m.name: m for m in registry.methods(family="photometric")}
    assert set(names) == {"photometric_stereo", "chrome_sphere", "integrate", "example_based",
                          "helmholtz"}
    assert names["helmholtz"].rigs == ("helmholtz",)
    assert names["integrate"].result == "depth"
    rigs = registry.rigs()
    dome = {p.name: p for p in rigs["light_dome"]["params"]}
    assert dome["lights"].default == 12
    assert dome["light_type"].choices == ("sun", "point")
    assert dome["material"].choices == ("asis", "diffuse", "glossy", "velvet", "metal")
    assert {"orthographic", "reference_spheres", "elevation_min_deg"} <= set(dome)
    assert {p.name for p in rigs["helmholtz"]["params"]} >= {"pairs", "material"}


# --- Lambertian photometric stereo ------------------------------------------------------

def test_lambertian_sphere_12_suns():
    """Mean angular error under 0.5 deg (issue), with 0.2 % noise; albedo within 1 %."""
    cap = S.lambertian_sphere(128, 12, noise=0.002)
    r = run("photometric_stereo", cap)
    err = normal_error(r, cap)
    assert np.nanmean(err) < 0.5
    m = cap.gt("cam", "mask")
    assert np.median(np.abs(r.albedo[m] / 0.7 - 1)) < 0.01
    assert np.all(np.abs(np.linalg.norm(r.normals[m], axis=1) - 1) < 1e-5)
    assert np.all(r.normals[~m] == 0)
    assert r.depth is not None and "mesh" in r.extras and len(r.extras["mesh"].faces) > 0


@pytest.mark.parametrize("model", ["orthographic", "perspective"])
def test_point_lights_need_and_get_the_surface(model):
    """Point lights at 6 radii: the centre-plane guess alone is several degrees off; the
    default re-solves with the integrated surface bring it under 0.5 deg."""
    cap = S.lambertian_sphere(96, 12, model=model, light_type="point")
    once = np.nanmean(normal_error(run("photometric_stereo", cap, point_iterations=0), cap))
    it = np.nanmean(normal_error(run("photometric_stereo", cap), cap))
    assert once > 3.0
    assert it < 0.5


def test_self_shadowing_shadow_trick_and_robust():
    """A bumpy plane with cast shadows (ray-marched) and attached shadows, 0.3 % noise:
    under 3 deg with the shadow trick and with the robust discard; plain least squares at
    least 2x worse and over 3 deg."""
    cap = S.bumpy_plane(112, 12, cast_shadows=True, noise=0.003)
    stack = np.stack(cap.images(gray=True))
    assert (stack[:, cap.gt("cam", "mask")] <= 0).mean() > 0.05  # real shadows
    e = {w: float(np.nanmean(normal_error(run("photometric_stereo", cap, weighting=w,
                                                integration="none"), cap)))
         for w in ("none", "shadow", "robust")}
    assert e["shadow"] < 3.0
    assert e["robust"] < 3.0
    assert e["none"] > 3.0 and e["none"] > 2 * e["shadow"]


def test_colour_albedo():
    cap = S.lambertian_sphere(64, 6)
    I, L, _ = dome_stack(cap, gray=True)
    colour = np.stack([I * 1.0, I * 0.5, I * 0.25], axis=-1)
    n, a, v = photometric_stereo(colour, L, cap.gt("cam", "mask"))
    m = v & cap.gt("cam", "mask")
    np.testing.assert_allclose(np.median(a[m], axis=0), [0.7, 0.35, 0.175], rtol=1e-3)


# --- chrome sphere calibration ----------------------------------------------------------

@pytest.mark.parametrize("model", ["perspective", "orthographic"])
def test_chrome_sphere_directions_within_1_deg(model):
    cap = S.chrome_scene(256, 12, model=model)
    lights, info = calibrate_lights(cap)
    true = LightArrays.from_dicts(cap.meta["true_lights"])
    ang = np.degrees(np.arccos(np.clip(np.sum(lights.direction * true.direction, 1), -1, 1)))
    assert ang.max() < 1.0
    assert info["strengths_calibrated"]
    np.testing.assert_allclose(lights.strength, true.strength, rtol=0.02)


def test_chrome_sphere_replaces_rig_lights():
    """Wrong rig lights (rotated 10 deg) are fixed by lights=chrome_sphere."""
    cap = S.chrome_scene(256, 12, model="perspective")
    good = LightArrays.from_dicts(cap.lights)
    c, s = np.cos(np.radians(10)), np.sin(np.radians(10))
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ \
        np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    bad = LightArrays.suns(good.direction @ rot.T, good.strength)
    cap.lights = bad.to_dicts()
    e_rig = np.nanmean(normal_error(run("photometric_stereo", cap, integration="none"), cap))
    e_cal = np.nanmean(normal_error(run("photometric_stereo", cap,
                                        light_calibration="chrome_sphere",
                                        integration="none"), cap))
    r = run("chrome_sphere", cap, integration="none")
    assert e_rig > 5.0
    assert e_cal < 1.0
    assert np.nanmean(normal_error(r, cap)) < 1.0
    assert r.extras["direction_difference_deg"].min() > 5.0


# --- integration ------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["orthographic", "perspective"])
def test_integrate_sphere_within_half_percent_of_radius(model):
    radius = 1.0
    cam = S.top_down_camera(256, 1.1 * radius, model=model, height=8.0)
    depth, _, normals = S.sphere_gbuffer(cam, (0, 0, 0), radius)
    mask = np.isfinite(depth)
    n = np.where(mask[..., None], normals, 0)
    for method, tol in (("poisson", 0.005), ("frankot_chellappa", 0.02)):
        z = integrate_normals(n, mask, cam, method)
        za = align_depth(z, depth, mask, model == "perspective")
        err = np.abs(za - depth)[mask]
        # Poisson: every pixel within 0.5 % of the radius; FC (biased at the outline): RMS 2 %
        assert (err.max() if method == "poisson" else np.sqrt(np.mean(err ** 2))) < tol * radius


def test_integrate_heightfield_and_method():
    cap = S.bumpy_plane(96, 6, cast_shadows=False)
    gd, m = cap.gt("cam", "depth"), cap.gt("cam", "mask")
    dm = run("integrate", cap, source="ground_truth")
    assert dm.kind == "depth"
    relief = float(np.nanmax(gd[m]) - np.nanmin(gd[m]))
    # shape: RMS within 0.2 % of the relief, every pixel within 1 % (the narrowest bump is
    # 4 px wide); anchored at the top of the bounding box, so unaligned within 1.5 %
    err = np.abs(align_depth(dm.depth, gd, m, False) - gd)[m]
    assert np.sqrt(np.mean(err ** 2)) < 0.002 * relief and err.max() < 0.01 * relief
    assert np.nanmax(np.abs(dm.depth - gd)[m]) < 0.015 * relief
    dm2 = run("integrate", cap, solver="frankot_chellappa")
    assert np.nanmean(np.abs(align_depth(dm2.depth, gd, m, False) - gd)[m]) < 0.02
    assert len(dm.extras["mesh"].faces) > 0


def test_frankot_chellappa_recovers_periodic_surface():
    h, w = 64, 80
    yy, xx = np.mgrid[0:h, 0:w]
    z = np.sin(2 * np.pi * xx / w) * np.cos(4 * np.pi * yy / h)
    p = np.roll(z, -1, axis=1) - z
    q = np.roll(z, -1, axis=0) - z
    np.testing.assert_allclose(frankot_chellappa(p, q), z - z.mean(), atol=1e-9)


def test_nested_dissection_is_a_permutation():
    m = np.zeros((37, 53), bool)
    m[3:30, 5:50] = True
    perm = nested_dissection(m)
    assert np.array_equal(np.sort(perm), np.arange(m.sum()))


# --- example-based ----------------------------------------------------------------------

def test_glossy_example_based_beats_lambertian():
    """Blinn-Phong (ks 0.5, m 30): example_based under 5 deg, photometric_stereo >= 2x worse."""
    cap = S.bumpy_plane(112, 12, cast_shadows=False, brdf="blinn_phong", ks=0.5,
                        shininess=30.0, reference_sphere=True, elevation=(30.0, 65.0))
    e_eb = np.nanmean(normal_error(run("example_based", cap), cap))
    e_ps = np.nanmean(normal_error(run("photometric_stereo", cap), cap))
    assert e_eb < 5.0
    assert e_ps > 2 * e_eb


def test_example_based_rematches_cast_shadows():
    """Cast shadows on a glossy bumpy plane have no counterpart on the sphere: matching those
    pixels again on their lit samples lowers the mean error (about 1.0 -> 0.55 deg)."""
    cap = S.bumpy_plane(112, 12, cast_shadows=True, brdf="blinn_phong", ks=0.5,
                        shininess=30.0, reference_sphere=True)
    plain = np.nanmean(normal_error(run("example_based", cap, rematch_distance=0.0,
                                        integration="none"), cap))
    rematched = np.nanmean(normal_error(run("example_based", cap, integration="none"), cap))
    assert rematched < 0.8 * plain and rematched < 1.0


# --- Helmholtz --------------------------------------------------------------------------

def test_helmholtz_glossy_bumpy_sphere():
    """Textured Blinn-Phong bumpy sphere, 7 reciprocal pairs: on the pixels every camera sees
    at less than 78 deg (n . v > 0.2), mean normal error under 5 deg and mean depth error under
    1 % of the searched depth range; median over the whole mask also within these."""
    cap = S.helmholtz_scene(80, n_pairs=3)
    r = run("helmholtz", cap)
    cam = cap.camera()
    gd, gn, m = cap.gt(cam.name, "depth"), cap.gt(cam.name, "normals"), cap.gt(cam.name, "mask")
    vis = worst_view_cosine(cam.backproject(gd), gn, [c.center for c in cap.cameras])
    seen = m & (vis > 0.2)
    near, far = r.extras["depth_range"]
    err_n = angular_error(r.normals, gn, m)
    err_d = np.abs(r.depth - gd)
    assert seen.sum() > 0.5 * m.sum()
    assert np.nanmean(err_n[seen]) < 5.0
    assert np.nanmean(err_d[seen]) < 0.01 * (far - near)
    assert np.nanmedian(err_n[m]) < 5.0
    assert np.nanmedian(err_d[m]) < 0.01 * (far - near)
    assert len(r.extras["points"]) == int(np.isfinite(r.depth).sum())


def test_helmholtz_needs_three_pairs():
    cap = S.helmholtz_scene(32, n_pairs=3)
    frames, pairs = reciprocal_pairs(cap)
    imgs = {k: cap.image(f, gray=True) for k, f in frames.items()}
    with pytest.raises(InputError, match="at least 3"):
        helmholtz_stereo(cap.cameras, imgs, pairs[:2], cap.gt("ref", "mask"), (4, 7))
    cap.frames = [f for f in cap.frames if f["camera"] in ("ref", "c1")]
    with pytest.raises(CaptureError, match="reciprocal pair"):
        reciprocal_pairs(cap)


# --- bad input --------------------------------------------------------------------------

def test_bad_input_raises_scanlab_errors():
    cap = S.lambertian_sphere(32, 6)
    I, L, _ = dome_stack(cap)
    m = cap.gt("cam", "mask")
    with pytest.raises(InputError, match="at least 3 lights"):
        photometric_stereo(I[:2], L.subset([0, 1]), m)
    flat = LightArrays.suns([[1, 0, 0.0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]])
    with pytest.raises(InputError, match="coplanar"):
        photometric_stereo(I[:4], flat, m)
    with pytest.raises(InputError, match="no object mask"):
        photometric_stereo(I, L, None)
    with pytest.raises(InputError, match="empty"):
        photometric_stereo(I, L, np.zeros_like(m))
    bad = I.copy()
    bad[0, 16, 16] = np.nan
    with pytest.raises(InputError, match="NaN"):
        photometric_stereo(bad, L, m)
    with pytest.raises(InputError, match="does not match"):
        photometric_stereo(I, L, m[:-1])
    with pytest.raises(InputError, match="one light per image"):
        photometric_stereo(I, L.subset([0, 1, 2]), m)
    with pytest.raises(InputError):
        integrate_normals(np.zeros((32, 32, 3)), np.zeros((32, 32), bool), cap.camera())
    # images of different sizes in one capture
    cap.cameras[0] = cap.cameras[0]
    arrays = dict(cap._arrays)
    arrays[cap.frames[1]["image"]] = np.zeros((16, 16), np.float32)
    cap2 = Capture(cap.rig, cap.cameras, cap.frames, cap.lights, ground_truth=cap.ground_truth,
                   arrays=arrays)
    with pytest.raises(ScanLabError, match="16x16"):
        dome_stack(cap2)
    # no mask in the capture
    cap3 = Capture(cap.rig, cap.cameras, cap.frames, cap.lights, arrays=cap._arrays)
    with pytest.raises(InputError, match="mask_threshold"):
        run("photometric_stereo", cap3)
    r = run("photometric_stereo", cap3, mask_threshold=0.01, integration="none")
    assert np.nanmean(angular_error(r.normals, cap.gt("cam", "normals"), m & r.mask)) < 0.5
    # no chrome sphere
    with pytest.raises(CaptureError, match="chrome"):
        run("photometric_stereo", cap, light_calibration="chrome_sphere")
    with pytest.raises(CaptureError, match="reference sphere"):
        run("example_based", cap)


def test_capture_folder_round_trip(tmp_path):
    """Lights and frames written with CaptureWriter and read back give the same normals."""
    mem = S.lambertian_sphere(48, 8)
    cam = mem.camera()
    with CaptureWriter(tmp_path / "dome", rig="light_dome") as w:
        w.add_camera(cam)
        w.lights = list(mem.lights)
        for fr in mem.frames:
            w.add_frame(cam.name, mem.image(mem.frames.index(fr)), light=fr["light"])
        w.add_ground_truth(cam.name, depth=mem.gt("cam", "depth"),
                           normals=mem.gt("cam", "normals"), mask=mem.gt("cam", "mask"))
        w.set_object("sphere", [-1, -1, -1], [1, 1, 1])
    cap = Capture.load(tmp_path / "dome")
    r = run("photometric_stereo", cap)
    assert np.nanmean(normal_error(r, cap)) < 0.05


def test_light_dicts_follow_capture_convention():
    """capture.json (addon/convert.py) stores where a sun shines; the solvers use the way
    toward it."""
    la = LightArrays.from_dicts([{"type": "sun", "direction": [0, 0, -1], "strength": 2.0},
                                 {"type": "point", "position": [1, 2, 3], "strength": 5.0}])
    np.testing.assert_allclose(la.direction[0], [0, 0, 1])
    np.testing.assert_allclose(la.position[1], [1, 2, 3])
    back = LightArrays.from_dicts(la.to_dicts())
    np.testing.assert_allclose(back.direction, la.direction)
    with pytest.raises(CaptureError, match="type"):
        LightArrays.from_dicts([{"type": "area", "direction": [0, 0, -1]}])


def test_ambient_frame_is_subtracted():
    """A world fill light adds the same image to every frame; the ambient frame removes it."""
    cap = S.lambertian_sphere(64, 8)
    m = cap.gt("cam", "mask")
    fill = np.where(m, 0.05, 0.3).astype(np.float32)
    for fr in cap.frames:
        cap._arrays[fr["image"]] = cap._arrays[fr["image"]] + fill
    biased = np.nanmean(normal_error(run("photometric_stereo", cap, integration="none"), cap))
    cap._arrays["images/ambient.exr"] = fill
    cap.frames.append({"camera": "cam", "image": "images/ambient.exr", "ambient": True})
    cap._cache.clear()
    fixed = np.nanmean(normal_error(run("photometric_stereo", cap, integration="none"), cap))
    assert biased > 1.0 and fixed < 0.05


def test_point_light_depth_gauge_from_shading():
    """With point lights the shading fixes the depth's scale: the integrated depth comes out
    metric (within 1 % of the radius, unaligned)."""
    cap = S.lambertian_sphere(96, 12, model="perspective", light_type="point")
    r = run("photometric_stereo", cap)
    gd, m = cap.gt("cam", "depth"), cap.gt("cam", "mask")
    assert np.nanmedian(np.abs(r.depth - gd)[m]) < 0.01


# --- normal maps for texture work ---------------------------------------------------------

def test_tangent_space_and_uv_bake_agree_on_a_camera_facing_plane():
    """A quad facing the camera, UV along image right / up, tangent = image right: baking a
    sphere's normal map onto its UVs gives the image-plane tangent-space map (two independent
    paths, within 1e-6 where the texel centre falls on a pixel centre); facing the camera is
    (0, 0, 1); a mirrored tangent sign mirrors c_y."""
    from scanlab.core.photometric.normal_maps import (bake_to_uvs, camera_plane_frame,
                                                      tangent_space_normals)
    cap = S.lambertian_sphere(32, 3, model="orthographic")
    cam = cap.camera()
    n, mask = cap.gt("cam", "normals"), cap.gt("cam", "mask")
    ts = tangent_space_normals(n, cam, mask)
    T, B, N = camera_plane_frame(cam)
    centre = np.argmax(np.where(mask, n @ N, -2))
    np.testing.assert_allclose(ts.reshape(-1, 3)[centre], [0, 0, 1], atol=0.05)
    assert np.all(ts[~mask] == [0, 0, 1])
    np.testing.assert_allclose(np.linalg.norm(ts, axis=2), 1, atol=1e-6)
    # the quad spans the image exactly; its UV (0, 0) is the bottom-left image corner
    w, h = cam.width, cam.height
    px = np.array([[-0.5, h - 0.5], [w - 0.5, h - 0.5], [w - 0.5, -0.5], [-0.5, -0.5]])
    o, d = cam.pixel_rays(px)
    corners = o + 4.0 * d
    loops = np.array([0, 1, 2, 0, 2, 3])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], float)
    nl = len(loops)
    baked, seen = bake_to_uvs(n, cam, uv, np.arange(nl).reshape(2, 3), corners[loops],
                              np.tile(N, (nl, 1)), np.tile(T, (nl, 1)), np.ones(nl), size=w,
                              mask=mask)
    assert seen.sum() > 0.9 * mask.sum()
    np.testing.assert_allclose(baked[seen], ts[seen], atol=1e-6)
    flipped, _ = bake_to_uvs(n, cam, uv, np.arange(nl).reshape(2, 3), corners[loops],
                             np.tile(N, (nl, 1)), np.tile(T, (nl, 1)), -np.ones(nl), size=w,
                             mask=mask)
    np.testing.assert_allclose(flipped[seen] * [1, -1, 1], ts[seen], atol=1e-6)
    with pytest.raises(InputError, match="triangles"):
        bake_to_uvs(n, cam, uv, np.zeros((0, 3)), corners[loops], np.tile(N, (nl, 1)),
                    np.tile(T, (nl, 1)), np.ones(nl))
