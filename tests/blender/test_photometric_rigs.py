"""The photometric rigs rendered by Cycles: the ``material`` override of the light dome and the
Helmholtz rig (applied for the capture, the user's material restored), and Helmholtz stereo on
the Helmholtz rig against Blender's ground-truth depth and normals. Tiny renders."""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.metrics import worst_view_cosine
from scanlab.core.photometric.lambertian import angular_error
from scanlab.core.photometric.lights import dome_stack

from .rig_capture import capture


@pytest.fixture(scope="module")
def dome_pair(tmp_path_factory):
    """The same sphere captured by a 4-light dome as ``diffuse`` and ``glossy``, and what the
    scene held before and after (material slots of the target and of a slotless object)."""
    import bpy
    from scanlab.addon import assets, scene
    scene.reset_scene()
    target = assets.build_asset("sphere")
    bare = bpy.data.objects.new("Bare", bpy.data.meshes.new("Bare"))
    bpy.context.scene.collection.objects.link(bare)

    def slots():
        return [[(s.link, s.material.name if s.material else None) for s in o.material_slots]
                for o in (target, bare)]

    before = slots()
    settings = dict(resolution_x=64, resolution_y=64, samples=1, lights=4)
    caps = {m: capture(tmp_path_factory, "light_dome", target, material=m, **settings)
            for m in ("diffuse", "glossy")}
    after_dome = slots()
    # the override of a target without material slots: a slot for the capture only
    from scanlab.addon.materials import apply_material_override
    from scanlab.addon.capture import SceneState
    state = SceneState()
    apply_material_override([bare], "metal", state)
    during = slots()[1]
    errors = state.restore()
    return caps, before, after_dome, during, slots()[1], errors


def _shading_ratio(cap):
    """Per light, image / (E / pi * max(0, n.l)) over lit object pixels: a Lambertian surface
    gives its albedo everywhere (ground-truth normals, the rig's suns)."""
    cam = cap.camera()
    stack, lights, _ = dome_stack(cap, cam.name, gray=True)
    n, mask = cap.gt(cam.name, "normals"), cap.gt(cam.name, "mask")
    out = []
    for img, l, e in zip(stack, lights.direction, lights.strength):
        cos = n @ l
        lit = mask & (cos > 0.3)
        out.append((img[lit] / (e / np.pi * cos[lit]), lit, img))
    return out


def test_diffuse_override_is_lambertian(dome_pair):
    """``material=diffuse`` renders albedo 0.7 Lambertian: the shading ratio within 1 % of 0.7
    on 99 % of lit pixels (the object's own noise texture would vary by a factor of ten)."""
    for ratio, lit, _ in _shading_ratio(dome_pair[0]["diffuse"]):
        assert lit.sum() > 300
        assert np.quantile(np.abs(ratio / 0.7 - 1), 0.99) < 0.01


def test_glossy_override_shows_the_specular_highlight(dome_pair):
    """``material=glossy`` adds a specular lobe: per light, the peak of the shading ratio is
    over 2x its median, and sits where the true normal is within 8 deg of the half vector
    between the light and the camera."""
    cap = dome_pair[0]["glossy"]
    cam = cap.camera()
    n = cap.gt(cam.name, "normals")
    _, lights, _ = dome_stack(cap, cam.name)
    for (ratio, lit, img), l in zip(_shading_ratio(cap), lights.direction):
        assert ratio.max() > 2.0 * np.median(ratio)
        i, j = np.unravel_index(np.argmax(np.where(lit, img, -1)), img.shape)
        view = cam.center - cam.backproject(cap.gt(cam.name, "depth"))[i, j]
        h = l + view / np.linalg.norm(view)
        h /= np.linalg.norm(h)
        assert np.degrees(np.arccos(np.clip(n[i, j] @ h, -1, 1))) < 8.0


def test_override_restores_the_users_materials(dome_pair):
    _, before, after_dome, during, after_bare, errors = dome_pair
    assert before[0] == [("DATA", "ScanLab Texture")]
    assert after_dome == before
    assert during == [("OBJECT", "ScanLab Override metal")]
    assert after_bare == [] and errors == []


def test_shadow_handling_on_a_self_shadowing_object(tmp_path_factory):
    """Diffuse Suzanne (cast shadows in the eyes and under the brows), 12 suns, 128 px: under
    3 deg with the shadow trick (issue 7; measured 0.01 deg: Cycles is exactly Lambertian and
    a shadowed sample exactly 0), plain least squares at least twice as bad (7 deg), the
    robust discard in between."""
    cap = capture(tmp_path_factory, "light_dome", "suzanne", resolution_x=128,
                  resolution_y=128, samples=1, material="diffuse")
    cam = cap.camera()
    truth, mask = cap.gt(cam.name, "normals"), cap.gt(cam.name, "mask")
    err = {w: np.nanmean(angular_error(_run("photometric_stereo", cap, weighting=w).normals,
                                       truth, mask)) for w in ("none", "shadow", "robust")}
    assert err["shadow"] < 3.0
    assert err["none"] > 2.0 * err["shadow"] and err["none"] > 3.0
    assert err["robust"] < err["none"]


@pytest.fixture(scope="module")
def glossy_dome(tmp_path_factory):
    """Suzanne as ``material=glossy`` under the default 12-sun dome, orthographic, with the
    chrome, diffuse and same-material reference spheres, 200 px."""
    return capture(tmp_path_factory, "light_dome", "suzanne", resolution_x=200, resolution_y=200,
                   samples=1, material="glossy", orthographic=True, reference_spheres=True)


def _run(name, cap, **overrides):
    m = registry.get(name)
    return m.run(cap, m.resolve({"integration": "none", **overrides}))


def test_chrome_sphere_finds_the_rigs_lights(glossy_dome):
    """Light directions from the Cycles-rendered chrome sphere (radius about 25 px) within
    1 deg of the rig's suns (issue 7; measured 0.75 deg at most)."""
    r = _run("chrome_sphere", glossy_dome)
    assert len(r.extras["direction_difference_deg"]) == 12
    assert r.extras["direction_difference_deg"].max() < 1.0


def test_example_based_on_a_glossy_object(glossy_dome):
    """Glossy Suzanne: example_based under 5 deg where photometric_stereo is at least twice as
    bad (issue 7; measured 1.2 and 12.9 deg)."""
    cam = glossy_dome.camera()
    truth, mask = glossy_dome.gt(cam.name, "normals"), glossy_dome.gt(cam.name, "mask")
    e_eb = np.nanmean(angular_error(_run("example_based", glossy_dome).normals, truth, mask))
    e_ps = np.nanmean(angular_error(_run("photometric_stereo", glossy_dome).normals, truth,
                                    mask))
    assert e_eb < 5.0
    assert e_ps > 2.0 * e_eb


@pytest.fixture(scope="module")
def helmholtz_capture(tmp_path_factory):
    import bpy
    from scanlab.addon import assets, scene
    scene.reset_scene()
    target = assets.build_asset("sphere")
    world = bpy.context.scene.world
    cap = capture(tmp_path_factory, "helmholtz", target, resolution_x=96, resolution_y=96,
                  samples=1, pairs=3, material="glossy")
    return cap, world, bpy.context.scene.world, target.material_slots[0].material.name


def test_helmholtz_rig_is_reciprocal(helmholtz_capture):
    """6 cameras, a point light at each centre, 7 reciprocal pairs through the reference; the
    scene's world and the target's material are back after the capture."""
    from scanlab.core.photometric.helmholtz import reciprocal_pairs
    cap, world_before, world_after, material = helmholtz_capture
    assert [c.name for c in cap.cameras] == ["ref", "c1", "c2", "c3", "c4", "c5"]
    frames, pairs = reciprocal_pairs(cap)
    assert len(pairs) == 7 and sum(0 in p for p in pairs) == 5
    assert len(cap.frames) == 14
    for light, c in zip(cap.lights, cap.cameras):
        assert light["type"] == "point" and light["radius"] == 0.0
        assert np.allclose(light["position"], c.center, atol=1e-5)
    assert world_after == world_before and material == "ScanLab Texture"


def test_helmholtz_stereo_on_the_glossy_sphere(helmholtz_capture):
    """Helmholtz stereo (default parameters: 256 depths, 3x3 cost window) on the
    Cycles-rendered glossy sphere (96 px) against Blender's ground truth. On the pixels every
    camera sees at under 78 deg (n . v > 0.2): mean normal error under 5 deg and mean depth
    error under 1 % of the searched depth range (measured 2.5 deg and 0.73 %; the range, from
    the bounding box, is 4x the sphere's depth extent); the median over the whole mask within
    the same bounds (measured 1.1 deg and 0.31 %)."""
    cap = helmholtz_capture[0]
    m = registry.get("helmholtz")
    r = m.run(cap, m.resolve({}))
    cam = cap.camera()
    gd, gn, mask = cap.gt(cam.name, "depth"), cap.gt(cam.name, "normals"), \
        cap.gt(cam.name, "mask")
    vis = worst_view_cosine(cam.backproject(gd), gn, [c.center for c in cap.cameras])
    seen = mask & (vis > 0.2)
    near, far = r.extras["depth_range"]
    err_n = angular_error(r.normals, gn, mask)
    err_d = np.abs(r.depth - gd)
    assert seen.sum() > 0.5 * mask.sum() > 1000
    assert np.nanmean(err_n[seen]) < 5.0
    assert np.nanmean(err_d[seen]) < 0.01 * (far - near)
    assert np.nanmedian(err_n[mask]) < 5.0
    assert np.nanmedian(err_d[mask]) < 0.01 * (far - near)


# --- normal maps back in Blender ----------------------------------------------------------

@pytest.fixture(scope="module")
def sphere_normal_map():
    """A NormalMap of a perspective view of a sphere (true normals, depth, albedo 0.7)."""
    from ..scenes import photometric as S
    from scanlab.core.results import NormalMap
    cap = S.lambertian_sphere(48, 3, model="perspective")
    cam = cap.camera()
    mask = cap.gt(cam.name, "mask")
    n = cap.gt(cam.name, "normals")
    return NormalMap(n, cam, albedo=np.where(mask, 0.7, 0.0).astype(np.float32), mask=mask,
                     depth=cap.gt(cam.name, "depth"))


def _render_under_sun(sc, camera, light_dir, path):
    """Render ``sc`` with Cycles from ``camera`` (a core Camera, imported) under a sun of
    strength 3 and angle 0 shining towards the origin from unit direction ``light_dir``: no
    world, no bounces, 1 sample, a 0.01 px pixel filter, so a Lambertian pixel is exactly
    albedo * 3 / pi * max(0, n . l). Returns the red channel (H, W) of the EXR at ``path``."""
    import bpy
    from scanlab.addon import importers, rigs
    from scanlab.addon.capture import read_exr_rgb
    sc.camera = importers.import_camera(camera)
    sc.render.resolution_x, sc.render.resolution_y = camera.width, camera.height
    sc.world = None
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy, sun.data.angle = 3.0, 0.0
    sun.matrix_world = rigs.look_matrix(light_dir * 10, [0.0, 0.0, 0.0])
    sc.collection.objects.link(sun)
    sc.cycles.samples, sc.cycles.max_bounces, sc.cycles.filter_width = 1, 0, 0.01
    sc.cycles.use_denoising = False
    sc.render.image_settings.file_format = "OPEN_EXR"
    sc.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return read_exr_rgb(str(path))[..., 0]


def _pixels(img):
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    return px.reshape(h, w, 4)[::-1, :, :3]


def test_relief_import_carries_the_normal_map_on_its_uvs(sphere_normal_map):
    """The relief mesh: UV of every loop = its vertex's projection in the camera (pixel
    centres, within 1e-4 px); its material reads the world-normal image (exact float
    round trip) through a Normal Map node in object space into the BSDF; albedo image too."""
    import bpy
    from scanlab.addon import importers, scene
    scene.reset_scene()
    nm = sphere_normal_map
    obj = importers.import_result(nm, "relief")
    me = obj.data
    normal = bpy.data.images[obj["normal_image"]]
    assert normal.colorspace_settings.is_data and normal.packed_file is not None
    np.testing.assert_allclose(2 * _pixels(normal)[nm.mask] - 1, nm.normals[nm.mask], atol=1e-6)
    albedo = bpy.data.images[obj["albedo_image"]]
    np.testing.assert_allclose(_pixels(albedo)[nm.mask], 0.7, atol=1e-6)
    loops = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", loops)
    uv = np.empty(2 * len(me.loops), np.float32)
    me.uv_layers[importers.UV_MAP].data.foreach_get("uv", uv)
    uv = uv.reshape(-1, 2)
    co = np.empty(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    px, _ = nm.camera.project(co.reshape(-1, 3).astype(np.float64)[loops])
    cam = nm.camera
    np.testing.assert_allclose(uv[:, 0] * cam.width - 0.5, px[:, 0], atol=1e-3)
    np.testing.assert_allclose((1 - uv[:, 1]) * cam.height - 0.5, px[:, 1], atol=1e-3)
    nt = me.materials[0].node_tree
    nmap = next(n for n in nt.nodes if n.bl_idname == "ShaderNodeNormalMap")
    assert nmap.space == "OBJECT"
    assert nmap.inputs["Color"].links[0].from_node.image == normal
    assert nmap.outputs["Normal"].links[0].to_node.bl_idname == "ShaderNodeBsdfDiffuse"


def test_tangent_plane_renders_like_the_object(sphere_normal_map, tmp_path):
    """The tangent-space map on a camera-facing plane, rendered by Cycles from the result's
    camera under a sun: a pixel is albedo * E / pi * max(0, n . l) of the true normal n,
    within 1 % of the peak where n is within 41 deg of the view (n . v > 0.75; beyond that
    Cycles bends a shading normal tilted far from the plane's, ensure_valid_reflection)."""
    from scanlab.addon import importers, scene
    sc = scene.reset_scene()
    nm = sphere_normal_map
    plane = importers.import_normal_plane(nm, "plane")
    light_dir = np.array([0.3, -0.4, 0.866])
    light_dir /= np.linalg.norm(light_dir)
    img = _render_under_sun(sc, nm.camera, light_dir, tmp_path / "plane.exr")
    expected = 0.7 * 3.0 / np.pi * np.clip(nm.normals @ light_dir, 0, None)
    pts = nm.camera.backproject(nm.depth)
    v = nm.camera.center - pts
    facing = np.sum(v / np.linalg.norm(v, axis=-1, keepdims=True) * nm.normals, -1)
    sel = nm.mask & (facing > 0.75)
    assert sel.sum() > 400 and plane["tangent_normal_image"]
    # measured: 0.5 % of the peak at most; 1.6 % at n . v > 0.5, 3.7 % at n . v > 0.3
    assert np.max(np.abs(img[sel] - expected[sel])) < 0.01 * expected.max()


def test_bake_onto_the_objects_own_uvs_renders_like_the_result(tmp_path):
    """A normal map (a sphere's true normals turned by 12 deg about the camera's x axis, so it
    differs from the mesh's own shading) baked into a UV sphere's UV map in its MikkTSpace
    tangent frame; rendered by Cycles from the result's camera under a sun, each pixel is
    0.8 * E / pi * max(0, n . l) of the turned normal n, within 1 % of the peak where the
    surface faces the camera (n_geo . v > 0.8; measured 0.2 %)."""
    import bmesh
    import bpy
    from scanlab.addon import importers, scene
    from scanlab.core.camera import Camera, intrinsics, look_at
    from ..scenes.photometric import sphere_gbuffer
    from scanlab.core.results import NormalMap
    sc = scene.reset_scene()
    bm = bmesh.new()
    bm.loops.layers.uv.new("UVMap")  # calc_uvs fills an existing layer
    bmesh.ops.create_uvsphere(bm, u_segments=96, v_segments=48, radius=0.5, calc_uvs=True)
    me = bpy.data.meshes.new("ball")
    bm.to_mesh(me)
    bm.free()
    me.shade_smooth()
    ball = bpy.data.objects.new("ball", me)
    sc.collection.objects.link(ball)
    R, t = look_at((0.3, -3.0, 0.4), (0, 0, 0), up=(0, 0, 1))
    cam = Camera("cam", 64, 64, intrinsics(64, 64, 110.0), R, t)
    depth, _, n = sphere_gbuffer(cam, (0, 0, 0), 0.5)
    mask = np.isfinite(depth)
    a = np.radians(12.0)
    x, y, z = cam.R  # rows: camera axes in world
    rot = np.cos(a) * np.eye(3) + np.sin(a) * np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]],
                                                        [-x[1], x[0], 0]]) + \
        (1 - np.cos(a)) * np.outer(x, x)
    turned = np.where(mask[..., None], np.nan_to_num(n) @ rot.T, 0.0)
    nm = NormalMap(turned.astype(np.float32), cam, mask=mask,
                   depth=np.where(mask, depth, np.nan).astype(np.float32))
    image, material, seen = importers.bake_normal_map(nm, ball, size=512)
    assert 0.2 < seen.mean() < 0.5 and image.packed_file is not None
    assert [s.material for s in ball.material_slots] == []  # the object itself is untouched
    ball.data.materials.append(material)
    light = np.array([-0.4, -0.8, 0.45])
    light /= np.linalg.norm(light)
    img = _render_under_sun(sc, cam, light, tmp_path / "ball.exr")
    expected = 0.8 * 3.0 / np.pi * np.clip(turned @ light, 0, None)
    v = cam.center - cam.backproject(np.where(mask, depth, np.nan))
    facing = np.sum(v / np.linalg.norm(v, axis=-1, keepdims=True) * np.nan_to_num(n), -1)
    sel = mask & (facing > 0.8)
    assert sel.sum() > 300
    err = np.abs(img[sel] - expected[sel]) / expected.max()
    assert err.max() < 0.01
