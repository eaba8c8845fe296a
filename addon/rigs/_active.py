"""Helpers of the active-scanning rigs (structured_light, laser_sheet, shadow, tof, spacetime).

Not a rig kind (the leading underscore keeps it out of :func:`builder_kinds`).

- framing of one camera (or a pair) from the front, as the stereo rig does;
- reference planes (desk, back wall) as rig children whose planes go to
  ``rig_params.reference_planes`` (JSON text: name -> [a, b, c, d]);
- light node trees: an image projector (spot light as a pinhole, BLENDER-NOTES) and a laser
  sheet (point light with a narrow Gaussian of x / z);
- the projector's calibration in the core Camera form, and a dim world for the captures.
"""

import json
import math

import bpy
import numpy as np
from mathutils import Matrix

from .. import compat
from . import NAME_PROP, SENSOR_MM, target_bounds, target_points
from . import stereo as _stereo

ELEVATION_DEG = 20.0
_FLIP = np.diag([1.0, -1.0, -1.0])
WORLD_FACTOR = 0.15  # the room light during active captures, relative to the scene's world


def frame_target(target, settings, margin_factor=1.0):
    """(centre (3,), distance, points) to frame ``target`` from the front with one camera."""
    lo, hi = target_bounds(target)
    centre = (lo + hi) / 2.0
    points = (target_points(target) - centre) * settings["margin"] * margin_factor
    s = dict(settings, baseline=1e-6 * max(1e-3, float(np.abs(points).max())), toe_in_deg=0.0)
    d, _ = _stereo.layout(points, s)
    return centre, d, lo, hi


def view_dir(elevation_deg=ELEVATION_DEG, azimuth_deg=0.0):
    """Unit vector from the object centre towards a viewpoint in front (-Y), ``azimuth_deg``
    turned about +Z (positive: to the right / +X) and ``elevation_deg`` above."""
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(el) * math.sin(az), -math.cos(el) * math.cos(az), math.sin(el)])


def add_plane(root, name, centre_local, normal, size, albedo=0.5):
    """A square plane mesh (rig child) of edge ``size`` through ``centre_local`` (rig frame)
    facing ``normal``; a Diffuse BSDF of ``albedo``."""
    n = np.asarray(normal, float)
    n /= np.linalg.norm(n)
    a = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    h = size / 2.0
    verts = [tuple(c) for c in (-h * a - h * b, h * a - h * b, h * a + h * b, -h * a + h * b)]
    me = bpy.data.meshes.new(f"ScanLab {root['scanlab_rig']} {name}")
    me.from_pydata(verts, [], [(0, 1, 2, 3)])
    me.update()
    if np.dot(np.cross(np.subtract(verts[1], verts[0]), np.subtract(verts[2], verts[0])), n) < 0:
        me.flip_normals()
    mat = bpy.data.materials.new(f"ScanLab {name}")
    nt = compat.node_tree(mat)
    for node in list(nt.nodes):
        nt.nodes.remove(node)
    bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (albedo, albedo, albedo, 1.0)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(bsdf.outputs[0], out.inputs["Surface"])
    me.materials.append(mat)
    obj = bpy.data.objects.new(f"ScanLab {root['scanlab_rig']} {name}", me)
    root.users_collection[0].objects.link(obj)
    obj.parent = root
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.matrix_basis = Matrix.Translation(tuple(centre_local))
    obj[NAME_PROP] = name
    obj.pass_index = 0
    return obj


def reference_planes_json(planes):
    """JSON text of ``{name: [a, b, c, d]}`` world planes (for ``rig_params``)."""
    return json.dumps({k: [float(x) for x in v] for k, v in planes.items()})


def plane_world(point, normal):
    n = np.asarray(normal, float)
    n /= np.linalg.norm(n)
    return [*n.tolist(), float(-n @ np.asarray(point, float))]


def add_desk_and_wall(root, centre, lo, hi, radius, wall=True, wall_distance=1.6):
    """Desk (z = the object's lowest point) and a back wall behind it (+Y), rig children.

    Returns
    -------
    dict of name -> world plane [a, b, c, d].
    """
    size = 40.0 * radius
    z0 = float(lo[2])
    add_plane(root, "desk", (0.0, 0.0, z0 - centre[2]), (0.0, 0.0, 1.0), size)
    planes = {"desk": plane_world((0.0, 0.0, z0), (0.0, 0.0, 1.0))}
    if wall:
        y = float(hi[1]) + wall_distance * radius - centre[1]
        add_plane(root, "wall", (0.0, y, size / 2 + (z0 - centre[2]) - 1e-3), (0.0, -1.0, 0.0),
                  size)
        planes["wall"] = plane_world((0.0, centre[1] + y, 0.0), (0.0, -1.0, 0.0))
    return planes


def cv_pose(matrix_world):
    """(R, t) world-to-device in the OpenCV convention of a Blender object looking down -Z."""
    M = np.array(matrix_world, dtype=np.float64)
    loc = M[:3, 3]
    Rw = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0)
    R = _FLIP @ Rw.T
    return R, -R @ loc


def projector_K(width, height, focal_px):
    return [[float(focal_px), 0.0, (width - 1) / 2.0], [0.0, float(focal_px), (height - 1) / 2.0],
            [0.0, 0.0, 1.0]]


def projector_dict(light_obj, width, height, focal_px):
    """The ``capture.json`` projector (the core Camera form) of a projector light."""
    R, t = cv_pose(light_obj.matrix_world)
    return {"name": "projector", "width": int(width), "height": int(height),
            "K": projector_K(width, height, focal_px), "R": R.tolist(), "t": t.tolist(),
            "model": "perspective", "extra": {"blender_object": light_obj.name}}


def _math(nt, op, a=None, b=None, value=None):
    node = nt.nodes.new("ShaderNodeMath")
    node.operation = op
    for i, x in enumerate((a, b)):
        if x is None:
            continue
        if isinstance(x, (int, float)):
            node.inputs[i].default_value = float(x)
        else:
            nt.links.new(x, node.inputs[i])
    return node.outputs[0]


def _light_tree(light):
    nt = compat.node_tree(light)
    for node in list(nt.nodes):
        nt.nodes.remove(node)
    out = nt.nodes.new("ShaderNodeOutputLight")
    emit = nt.nodes.new("ShaderNodeEmission")
    nt.links.new(emit.outputs[0], out.inputs["Surface"])
    coord = nt.nodes.new("ShaderNodeTexCoord")
    sep = nt.nodes.new("ShaderNodeSeparateXYZ")
    nt.links.new(coord.outputs["Normal"], sep.inputs[0])
    return nt, emit, sep


def projector_light(light_obj, image, focal_px, interpolation="Closest"):
    """Make a spot light a pinhole projector of ``image`` (W x H) with focal ``focal_px``.

    Projector pixel of a direction (x, y, z) in the light's axes (it shines along -Z):
    ``u = f x / -z + cx``, ``v = f y / z + cy``; texture coordinates
    ``U = (u + 0.5) / W``, ``V = 1 - (v + 0.5) / H``; emission strength ``z < 0``.
    """
    light = light_obj.data
    light.spot_size = math.pi
    light.spot_blend = 0.0
    light.shadow_soft_size = 0.0
    W, H = image.size
    nt, emit, sep = _light_tree(light)
    x, y, z = sep.outputs[0], sep.outputs[1], sep.outputs[2]
    negz = _math(nt, "MULTIPLY", z, -1.0)
    U = _math(nt, "DIVIDE", _math(nt, "ADD", _math(nt, "MULTIPLY",
                                                   _math(nt, "DIVIDE", x, negz), focal_px),
                                  (W - 1) / 2.0 + 0.5), float(W))
    vpix = _math(nt, "ADD", _math(nt, "MULTIPLY", _math(nt, "DIVIDE", y, z), focal_px),
                 (H - 1) / 2.0 + 0.5)
    V = _math(nt, "SUBTRACT", 1.0, _math(nt, "DIVIDE", vpix, float(H)))
    comb = nt.nodes.new("ShaderNodeCombineXYZ")
    nt.links.new(U, comb.inputs[0])
    nt.links.new(V, comb.inputs[1])
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.name = "scanlab_pattern"
    tex.image = image
    tex.interpolation = interpolation
    tex.extension = "CLIP"
    nt.links.new(comb.outputs[0], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], emit.inputs["Color"])
    front = _math(nt, "LESS_THAN", z, 0.0)
    nt.links.new(front, emit.inputs["Strength"])
    return tex


def pattern_image(name, width, height):
    """A float, non-colour Blender image for projector patterns."""
    img = bpy.data.images.get(name)
    if img is not None and tuple(img.size) != (width, height):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(name, width, height, alpha=False, float_buffer=True)
    img.colorspace_settings.is_data = True
    return img


def set_pattern(image, pattern):
    """Write a (H, W) [0, 1] pattern (row 0 at the top) into ``image``."""
    H, W = pattern.shape
    rgba = np.ones((H, W, 4), np.float32)
    rgba[:, :, :3] = np.flipud(pattern)[:, :, None]
    image.pixels.foreach_set(rgba.ravel())
    image.update()


def sheet_light(light_obj, sigma_tan):
    """Make a point light a laser sheet: strength ``exp(-(x / -z)^2 / (2 s^2))`` for ``z < 0``
    (the sheet is the light's local x = 0 plane, in front of it)."""
    light = light_obj.data
    light.shadow_soft_size = 0.0
    nt, emit, sep = _light_tree(light)
    x, z = sep.outputs[0], sep.outputs[2]
    q = _math(nt, "DIVIDE", x, _math(nt, "MULTIPLY", z, -1.0))
    g = _math(nt, "EXPONENT", _math(nt, "MULTIPLY", _math(nt, "MULTIPLY", q, q),
                                    -0.5 / float(sigma_tan) ** 2))
    front = _math(nt, "LESS_THAN", z, 0.0)
    nt.links.new(_math(nt, "MULTIPLY", g, front), emit.inputs["Strength"])
    emit.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)


def dim_world(scene, state, factor=WORLD_FACTOR):
    """Dim the world's background (restored by ``state``) so the instrument dominates."""
    world = scene.world
    if world is None or world.node_tree is None:
        return
    for node in world.node_tree.nodes:
        if node.type == "BACKGROUND":
            sock = node.inputs["Strength"]
            state.set(sock, "default_value", sock.default_value * factor)


def direct_only(scene, state):
    """Direct light only (restored by ``state``): the instrument's own light is what the
    method models (its interreflections would draw a second, fainter stripe) and the bounces
    are most of a render's time."""
    cy = scene.cycles
    state.set(cy, "max_bounces", 0)
    state.set(cy, "caustics_reflective", False)
    state.set(cy, "caustics_refractive", False)


def focal_px(settings):
    return settings["focal_mm"] / SENSOR_MM * settings["resolution_x"]


def add_helper(root, parent, name, verts, edges, faces=()):
    """A viewport-only wire mesh (``hide_render``) parented to ``parent`` (in its local axes):
    the projector frustum or the laser sheet, so the instrument is visible and follows it."""
    me = bpy.data.meshes.new(f"ScanLab {root['scanlab_rig']} {name}")
    me.from_pydata([tuple(map(float, v)) for v in verts], list(edges), list(faces))
    me.update()
    obj = bpy.data.objects.new(f"ScanLab {root['scanlab_rig']} {name}", me)
    root.users_collection[0].objects.link(obj)
    obj.parent = parent
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.hide_render = True
    obj.display_type = "WIRE"
    obj.hide_select = True
    obj[NAME_PROP] = name
    return obj


def frustum_helper(root, light_obj, width, height, focal, depth):
    """Projector frustum to ``depth`` metres (light axes: -Z forward, +Y up)."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    corners = []
    for u, v in ((-0.5, -0.5), (width - 0.5, -0.5), (width - 0.5, height - 0.5),
                 (-0.5, height - 0.5)):
        corners.append(((u - cx) / focal * depth, -(v - cy) / focal * depth, -depth))
    verts = [(0.0, 0.0, 0.0)] + corners
    edges = [(0, i) for i in range(1, 5)] + [(1, 2), (2, 3), (3, 4), (4, 1)]
    return add_helper(root, light_obj, "frustum", verts, edges)


def sheet_helper(root, light_obj, half_height, depth):
    """The laser sheet (its local x = 0 plane) as a wire fan to ``depth`` metres."""
    verts = [(0.0, 0.0, 0.0), (0.0, half_height, -depth), (0.0, -half_height, -depth)]
    return add_helper(root, light_obj, "sheet", verts, [(0, 1), (1, 2), (2, 0)], [(0, 1, 2)])
