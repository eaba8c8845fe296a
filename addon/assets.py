"""Built-in assets: textured objects to scan, built procedurally (no binary files needed).

Every asset has a high-frequency, non-repeating texture (fractal noise in object space, in
metres, into a Diffuse BSDF) so that window matching finds a unique match everywhere, and a
Lambertian material so that photometric methods see what they assume. ``demo`` adds a
differently textured ground plane, which the object mask excludes (its ``pass_index`` is 0).
"""

import math

import bpy  # before bmesh: the bpy module makes bmesh importable
import bmesh
import numpy as np

from ..core.errors import InputError
from .materials import node_material, shader_material

#: The zoo: procedural objects unlike the demo, each probing one weakness of the methods
#: (``scanlab scan knot ...``; the defaults bench runs every one). Name -> what it probes.
ZOO = {
    "knot": "thin parts: a trefoil tube 0.08 m thick, knotted on itself (self-occlusion)",
    "deep_cup": "a deep concavity: a cup twice as deep as it is wide",
    "pebble": "a smooth, low-texture surface (faint, coarse albedo variation only)",
    "pretzel": "high genus: three fused rings (genus 3)",
    "gem": "sharp creases: a faceted gem with flat faces",
    "tiny": "a very small object (3 cm) far from the origin (40, 25, 3) m",
    "huge": "a very large object (40 m) far from the origin (-500, 300, 20) m",
    "glossy": "mostly glossy: a bumpy blob, glossy GGX lobe over a dark textured diffuse",
}

#: Names accepted by :func:`build_asset` (and by ``load_object`` / the command line).
ASSETS = ("demo", "sphere", "cup", "suzanne") + tuple(ZOO)

#: ``pass_index`` of the scanned object; the capture's object mask selects it.
OBJECT_PASS_INDEX = 1


def _object_space_diffuse(name, build_color):
    """The material ``name``: a Diffuse BSDF (roughness 0) coloured from object-space position.

    ``build_color(node_tree, vector)`` adds the colour nodes fed by ``vector`` (the Texture
    Coordinate node's Object output, metres) and returns the colour output socket. An existing
    material of that name is reused as it is.
    """
    mat, bsdf, created = shader_material(name, "ShaderNodeBsdfDiffuse", roughness=0.0)
    if not created:
        return mat
    nt = mat.node_tree
    coord = nt.nodes.new("ShaderNodeTexCoord")
    nt.links.new(build_color(nt, coord.outputs["Object"]), bsdf.inputs["Color"])
    return mat


def noise_material(name, scale=20.0, seed=0.0, base=(0.75, 0.55, 0.35), dark=(0.08, 0.06, 0.05),
                   detail=2.0):
    """A Diffuse BSDF whose colour is two octaves of fractal noise in object space.

    Parameters
    ----------
    name : str
        Material name (an existing material of that name is reused).
    scale : float
        Noise frequency in cycles per metre of object space; the finest detail is about
        ``scale * 2**detail``, so keep a feature a few pixels wide at the render size
        (finer detail only adds sampling noise that differs between the two views).
    seed : float
        The noise's 4th coordinate: different seeds give unrelated patterns.
    detail : float
        Octaves of each noise.
    base, dark : (3,) float
        Linear RGB of the light and dark ends of the pattern.
    """
    def two_octaves(nt, vector):
        coarse = nt.nodes.new("ShaderNodeTexNoise")
        fine = nt.nodes.new("ShaderNodeTexNoise")
        for node, s, w in ((coarse, scale, seed), (fine, scale * 4.0, seed + 17.0)):
            node.noise_dimensions = "4D"
            node.inputs["Scale"].default_value = s
            node.inputs["W"].default_value = w
            node.inputs["Detail"].default_value = detail
            node.inputs["Roughness"].default_value = 0.6
            nt.links.new(vector, node.inputs["Vector"])
        mix = nt.nodes.new("ShaderNodeMath")
        mix.operation = "MULTIPLY_ADD"  # coarse * 0.6 + fine * 0.4 (via the addend below)
        mix.inputs[1].default_value = 0.6
        add = nt.nodes.new("ShaderNodeMath")
        add.operation = "MULTIPLY_ADD"
        add.inputs[1].default_value = 0.4
        nt.links.new(fine.outputs["Fac"], add.inputs[0])
        nt.links.new(coarse.outputs["Fac"], mix.inputs[0])
        nt.links.new(add.outputs[0], mix.inputs[2])
        add.inputs[2].default_value = 0.0
        ramp = nt.nodes.new("ShaderNodeValToRGB")
        # The mixed noise concentrates around 0.5: stretch 0.44..0.56 to full contrast.
        ramp.color_ramp.elements[0].position = 0.44
        ramp.color_ramp.elements[0].color = (*dark, 1.0)
        ramp.color_ramp.elements[1].position = 0.56
        ramp.color_ramp.elements[1].color = (*base, 1.0)
        nt.links.new(mix.outputs[0], ramp.inputs["Fac"])
        return ramp.outputs["Color"]

    return _object_space_diffuse(name, two_octaves)


def color_noise_material(name, scale=15.0, seed=3.0, contrast=(0.35, 0.65)):
    """A Diffuse BSDF whose colour is one octave of 3-channel noise in object space.

    Every channel varies on its own, so neighbouring surface points differ in hue, not only
    in brightness: what photo-consistency tests need. ``scale`` (cycles per metre) keeps a
    feature several pixels wide at the small render sizes of the volumetric rigs, so a surface
    point looks the same from every camera; ``contrast`` is the band of the noise (which
    concentrates around 0.5) stretched to albedo 0.05 .. 0.85.
    """
    def stretched_noise(nt, vector):
        noise = nt.nodes.new("ShaderNodeTexNoise")
        noise.noise_dimensions = "4D"
        noise.inputs["Scale"].default_value = scale
        noise.inputs["W"].default_value = seed
        noise.inputs["Detail"].default_value = 1.0
        noise.inputs["Roughness"].default_value = 0.5
        nt.links.new(vector, noise.inputs["Vector"])
        stretch = nt.nodes.new("ShaderNodeMapRange")
        stretch.data_type = "FLOAT_VECTOR"
        stretch.clamp = True
        # the vector sockets share their names with the float ones: select by identifier
        sockets = {i.identifier: i for i in stretch.inputs}
        lo, hi = contrast
        sockets["From_Min_FLOAT3"].default_value = (lo, lo, lo)
        sockets["From_Max_FLOAT3"].default_value = (hi, hi, hi)
        sockets["To_Min_FLOAT3"].default_value = (0.05, 0.05, 0.05)
        sockets["To_Max_FLOAT3"].default_value = (0.85, 0.85, 0.85)
        nt.links.new(noise.outputs["Color"], stretch.inputs["Vector"])
        return stretch.outputs["Vector"]

    return _object_space_diffuse(name, stretched_noise)


def _mesh_object(name, verts, faces, smooth=True):
    """A mesh object from (N, 3) vertices and equal-sized polygons (M, k), via foreach_set."""
    verts = np.asarray(verts, dtype=np.float32)
    faces = np.asarray(faces, dtype=np.int32)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(verts))
    me.vertices.foreach_set("co", verts.ravel())
    k = faces.shape[1]
    me.loops.add(faces.size)
    me.loops.foreach_set("vertex_index", faces.ravel())
    me.polygons.add(len(faces))
    me.polygons.foreach_set("loop_start", np.arange(0, faces.size, k, dtype=np.int32))
    me.update(calc_edges=True)
    me.validate()
    me.shade_smooth() if smooth else me.shade_flat()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _lathe(profile, segments):
    """Surface of revolution about +Z of a (r, z) profile; endpoints with r == 0 become poles.

    Returns vertices (N, 3) and triangles (M, 3) (quads split) with outward winding for a
    profile that runs from the bottom pole outwards and up.
    """
    profile = np.asarray(profile, dtype=np.float64)
    ang = np.arange(segments) * (2 * math.pi / segments)
    ca, sa = np.cos(ang), np.sin(ang)
    first_pole = profile[0, 0] == 0.0
    last_pole = profile[-1, 0] == 0.0
    ring = profile[int(first_pole):len(profile) - int(last_pole)]
    nr = len(ring)
    verts = np.stack([ring[:, 0, None] * ca, ring[:, 0, None] * sa,
                      np.repeat(ring[:, 1, None], segments, 1)], axis=2).reshape(-1, 3)
    idx = np.arange(nr * segments).reshape(nr, segments)
    nxt = np.roll(idx, -1, axis=1)
    a, b, c, d = idx[:-1], nxt[:-1], nxt[1:], idx[1:]
    tris = [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    extra = []
    if first_pole:
        p = len(verts) + len(extra)
        extra.append([0.0, 0.0, profile[0, 1]])
        tris.append(np.stack([np.full(segments, p), nxt[0], idx[0]], -1))
    if last_pole:
        p = len(verts) + len(extra)
        extra.append([0.0, 0.0, profile[-1, 1]])
        tris.append(np.stack([idx[-1], nxt[-1], np.full(segments, p)], -1))
    if extra:
        verts = np.vstack([verts, extra])
    return verts, np.concatenate(tris)


def _cup():
    """A cup (outer radius 0.4 m, height 0.7 m, wall 0.05 m) with a real concavity."""
    r_out, r_in, h, floor = 0.40, 0.35, 0.70, 0.08
    n = 12
    profile = [(0.0, 0.0)]
    profile += [(r_out * (1 - 0.15 * (1 - s)), 0.0) for s in np.linspace(0.3, 1, 4)]
    profile += [(r_out * (1 + 0.1 * s), h * s) for s in np.linspace(0.05, 1, n)]
    profile += [(r_in + 0.5 * (r_out * 1.1 - r_in), h + 0.02)]
    profile += [(r_in * (1 + 0.1 * s), floor + (h - floor) * s) for s in np.linspace(1, 0.05, n)]
    profile += [(r_in * s, floor) for s in np.linspace(0.8, 0.2, 4)]
    profile += [(0.0, floor)]
    verts, faces = _lathe(profile, 64)
    return _mesh_object("Cup", verts, faces)


def _bmesh_object(name, create, smooth=True):
    """A mesh object linked to the scene, its mesh made by ``create(bm)`` (a bmesh.ops call)."""
    bm = bmesh.new()
    create(bm)
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    if smooth:
        me.shade_smooth()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _sphere():
    obj = _bmesh_object("Sphere", lambda bm: bmesh.ops.create_uvsphere(
        bm, u_segments=64, v_segments=32, radius=0.5))
    obj.location = (0.0, 0.0, 0.5)
    return obj


def _suzanne():
    obj = _bmesh_object("Suzanne", bmesh.ops.create_monkey)
    mod = obj.modifiers.new("Subdivision", "SUBSURF")
    mod.levels = mod.render_levels = 2
    # Suzanne faces -Y, towards the default rig; lift her so she rests on z = 0.
    obj.rotation_euler = (math.radians(-10.0), 0.0, 0.0)
    obj.location = (0.0, 0.0, 0.62)
    return obj


def _ground(size=8.0):
    obj = _bmesh_object("Ground", lambda bm: bmesh.ops.create_grid(
        bm, x_segments=1, y_segments=1, size=size / 2), smooth=False)
    obj.data.materials.append(noise_material("ScanLab Ground", scale=8.0, seed=5.0,
                                             base=(0.45, 0.5, 0.55), dark=(0.04, 0.05, 0.06)))
    obj.pass_index = 0
    return obj


# --- the zoo ---------------------------------------------------------------------------------
def _tube(curve, radius, around=16):
    """Vertices and quads of a closed tube of ``radius`` around a closed (N, 3) curve, with
    parallel-transported frames (no twist jumps) closed by spreading the residual twist."""
    c = np.asarray(curve, np.float64)
    n = len(c)
    tang = np.roll(c, -1, 0) - np.roll(c, 1, 0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    normal = np.cross(tang[0], [0.0, 0.0, 1.0])
    if np.linalg.norm(normal) < 1e-6:
        normal = np.cross(tang[0], [0.0, 1.0, 0.0])
    normal /= np.linalg.norm(normal)
    normals = np.empty_like(c)
    for i in range(n):  # n ~ 300: transport along the curve, not a per-pixel loop
        normal = normal - tang[i] * (normal @ tang[i])
        normal /= np.linalg.norm(normal)
        normals[i] = normal
    # residual twist between the last and first frame, spread evenly along the tube
    last = normals[-1] - tang[0] * (normals[-1] @ tang[0])
    last /= np.linalg.norm(last)
    twist = math.atan2(np.cross(last, normals[0]) @ tang[0], last @ normals[0])
    phase = np.linspace(0.0, twist, n, endpoint=False)
    binorm = np.cross(tang, normals)
    ang = np.arange(around) * (2 * math.pi / around)
    a = ang[None, :] + phase[:, None]
    verts = c[:, None, :] + radius * (np.cos(a)[..., None] * normals[:, None, :] +
                                      np.sin(a)[..., None] * binorm[:, None, :])
    idx = np.arange(n * around).reshape(n, around)
    nxt_i, nxt_j = np.roll(idx, -1, 0), np.roll(idx, -1, 1)
    # wound so that the normals point out of the tube
    quads = np.stack([idx, nxt_j, np.roll(nxt_i, -1, 1), nxt_i], -1).reshape(-1, 4)
    return verts.reshape(-1, 3), quads


def _knot():
    t = np.linspace(0.0, 2 * math.pi, 360, endpoint=False)
    curve = np.stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t),
                      -np.sin(3 * t)], 1) * 0.17
    verts, quads = _tube(curve, 0.04, 16)
    obj = _mesh_object("Knot", verts, quads)
    obj.location = (0.0, 0.0, 0.6)
    return obj


def _deep_cup():
    """A cup 0.9 m deep inside and 0.5 m wide: what one ring cannot see into."""
    r_out, r_in, h, floor = 0.26, 0.23, 1.0, 0.1
    n = 16
    profile = [(0.0, 0.0)] + [(r_out * s, 0.0) for s in np.linspace(0.3, 1, 4)]
    profile += [(r_out, h * s) for s in np.linspace(0.05, 1, n)]
    profile += [((r_in + r_out) / 2, h + 0.015)]
    profile += [(r_in, floor + (h - floor) * s) for s in np.linspace(1, 0.05, n)]
    profile += [(r_in * s, floor) for s in np.linspace(0.8, 0.2, 4)] + [(0.0, floor)]
    verts, faces = _lathe(profile, 64)
    return _mesh_object("Deep Cup", verts, faces)


def _blob(name, radius, bumps, seed, segments=(96, 48)):
    """A star-shaped blob: a UV sphere whose radius varies by smooth sines (``bumps`` relative
    amplitude), centred at the origin in object space."""
    u, v = segments
    theta = np.linspace(0.0, math.pi, v + 1)[1:-1]
    phi = np.arange(u) * (2 * math.pi / u)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    rng = np.random.default_rng(seed)
    r = np.ones(th.shape)
    for _ in range(4):
        k = rng.normal(size=3)
        k *= rng.uniform(2.0, 4.0) / np.linalg.norm(k)
        r += bumps / 4 * np.sin(d @ k + rng.uniform(0, 2 * math.pi))
    verts = (d * (radius * r)[..., None]).reshape(-1, 3)
    verts = np.vstack([verts, [[0, 0, radius * r[0].mean()], [0, 0, -radius * r[-1].mean()]]])
    idx = np.arange((v - 1) * u).reshape(v - 1, u)
    nxt = np.roll(idx, -1, 1)
    faces = [np.stack([idx[:-1], idx[1:], nxt[1:]], -1).reshape(-1, 3),
             np.stack([idx[:-1], nxt[1:], nxt[:-1]], -1).reshape(-1, 3),
             np.stack([np.full(u, len(verts) - 2), nxt[0], idx[0]], -1),
             np.stack([np.full(u, len(verts) - 1), idx[-1], nxt[-1]], -1)]
    return _mesh_object(name, verts, np.concatenate(faces))


def _pebble():
    obj = _blob("Pebble", 0.5, 0.08, seed=11)
    obj.scale = (1.0, 0.8, 0.6)
    obj.location = (0.0, 0.0, 0.3)
    return obj


def _pretzel():
    """Three fused tori in a row (genus 3), from an implicit surface by marching cubes."""
    from skimage.measure import marching_cubes
    n = 112
    xs = np.linspace(-1.0, 1.0, n)
    ys = np.linspace(-0.45, 0.45, int(n * 0.45))
    zs = np.linspace(-0.2, 0.2, int(n * 0.2))
    X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
    sdf = None
    for cx in (-0.56, 0.0, 0.56):  # smooth union of three tori (R 0.3, r 0.09)
        d = np.hypot(np.hypot(X - cx, Y) - 0.3, Z) - 0.09
        if sdf is None:
            sdf = d
            continue
        h = np.clip(0.5 + 0.5 * (sdf - d) / 0.05, 0, 1)
        sdf = sdf * (1 - h) + d * h - 0.05 * h * (1 - h)
    step = np.array([xs[1] - xs[0], ys[1] - ys[0], zs[1] - zs[0]])
    verts, faces, _, _ = marching_cubes(sdf, 0.0, spacing=tuple(step))
    verts += [xs[0], ys[0], zs[0]]
    obj = _mesh_object("Pretzel", verts, faces)
    obj.rotation_euler = (math.radians(70.0), 0.0, 0.0)  # stands up, facing the rigs
    obj.location = (0.0, 0.0, 0.45)
    return obj


def _gem():
    """A faceted gem: 8 flat sides, table, crown and pavilion meeting in sharp edges."""
    profile = [(0.0, 0.0), (0.5, 0.45), (0.5, 0.55), (0.3, 0.75), (0.0, 0.75)]
    verts, faces = _lathe(profile, 8)
    return _mesh_object("Gem", verts, faces, smooth=False)


def _tiny():
    obj = _blob("Tiny", 0.5, 0.25, seed=5)
    obj.scale = (0.03, 0.03, 0.03)  # object space stays 1 m across: the texture scales with it
    obj.location = (40.0, 25.0, 3.0)
    return obj


def _huge():
    obj = _blob("Huge", 0.5, 0.25, seed=7)
    obj.scale = (40.0, 40.0, 40.0)
    obj.location = (-500.0, 300.0, 20.0)
    return obj


def _glossy():
    obj = _blob("Glossy", 0.5, 0.2, seed=3)
    obj.location = (0.0, 0.0, 0.55)
    return obj


def glossy_noise_material(name, roughness=0.15):
    """Mostly glossy: a GGX Glossy BSDF (white, ``roughness``) added to a dark noise-textured
    Diffuse BSDF (albedo 0.03 .. 0.25), so stereo still finds texture under the highlights."""
    mat, created = node_material(name)
    if not created:
        return mat
    nt = mat.node_tree
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    diffuse = nt.nodes.new("ShaderNodeBsdfDiffuse")
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.noise_dimensions = "4D"
    noise.inputs["Scale"].default_value = 20.0
    noise.inputs["W"].default_value = 2.0
    noise.inputs["Detail"].default_value = 2.0
    coord = nt.nodes.new("ShaderNodeTexCoord")
    nt.links.new(coord.outputs["Object"], noise.inputs["Vector"])
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].position = 0.42
    ramp.color_ramp.elements[0].color = (0.03, 0.025, 0.02, 1.0)
    ramp.color_ramp.elements[1].position = 0.58
    ramp.color_ramp.elements[1].color = (0.25, 0.2, 0.15, 1.0)
    nt.links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
    nt.links.new(ramp.outputs["Color"], diffuse.inputs["Color"])
    gloss = nt.nodes.new("ShaderNodeBsdfGlossy")
    gloss.distribution = "GGX"  # reciprocal (Helmholtz)
    gloss.inputs["Color"].default_value = (0.7, 0.7, 0.7, 1.0)
    gloss.inputs["Roughness"].default_value = roughness
    add = nt.nodes.new("ShaderNodeAddShader")
    nt.links.new(diffuse.outputs[0], add.inputs[0])
    nt.links.new(gloss.outputs[0], add.inputs[1])
    nt.links.new(add.outputs[0], out.inputs["Surface"])
    return mat


def build_asset(name):
    """Build the built-in asset ``name`` into the current scene.

    Parameters
    ----------
    name : str
        One of :data:`ASSETS`: ``demo`` (subdivided Suzanne on a textured ground plane),
        ``sphere`` (radius 0.5 m), ``cup`` (with a concavity, for carving; a multi-hue
        noise texture), ``suzanne``, or one of the zoo (:data:`ZOO`: what each probes).

    Returns
    -------
    bpy.types.Object
        The object to scan (``pass_index`` = :data:`OBJECT_PASS_INDEX`).
    """
    builders = {"demo": _suzanne, "sphere": _sphere, "cup": _cup, "suzanne": _suzanne,
                "knot": _knot, "deep_cup": _deep_cup, "pebble": _pebble, "pretzel": _pretzel,
                "gem": _gem, "tiny": _tiny, "huge": _huge, "glossy": _glossy}
    if name not in builders:
        raise InputError(f"unknown asset {name!r}; assets are {', '.join(ASSETS)}")
    obj = builders[name]()
    if name in ("cup", "deep_cup"):  # photo-consistency needs hue variation the pixels resolve
        obj.data.materials.append(color_noise_material("ScanLab Colour Noise"))
    elif name == "pebble":  # faint and coarse: what window matching has little to hold on to
        obj.data.materials.append(noise_material("ScanLab Faint", scale=3.0, seed=4.0,
                                                 base=(0.6, 0.58, 0.55),
                                                 dark=(0.54, 0.52, 0.5), detail=0.0))
    elif name == "glossy":
        obj.data.materials.append(glossy_noise_material("ScanLab Glossy"))
    else:
        obj.data.materials.append(noise_material("ScanLab Texture", scale=20.0, seed=1.0))
    obj.pass_index = OBJECT_PASS_INDEX
    if name == "demo":
        _ground()
    bpy.context.view_layer.update()
    return obj
