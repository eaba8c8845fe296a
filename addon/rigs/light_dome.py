"""Light dome: one fixed camera and N lights on a hemisphere facing it, one render per light.

The camera looks at the target's bounding-box centre from the front (-Y) and
:data:`ELEVATION_DEG` above, perspective or orthographic (``orthographic``), at the smallest
distance at which the object's vertices (and the reference spheres), scaled by ``margin``
about the centre, fit the image. The lights lie on rings between ``elevation_min_deg`` and
``elevation_max_deg`` above the plane facing the camera (:func:`core.photometric.lights.
dome_directions`, axis = toward the camera): suns of angle 0 (strength ``light_strength``
W/m^2), or radius-0 point lights at ``light_distance`` whose power gives that irradiance at
the centre (``P = E 4 pi r^2``).

Frames: one per light (``keys = {"light": i}``, only that light on), then an ``ambient`` frame
with every dome light off; the core subtracts it (the world's fill light and its reflections
are not what photometric stereo models). The capture renders direct light only (no bounces,
``light_sampling_threshold`` 0: BLENDER-NOTES), and with ``material`` other than ``asis`` the
target and the reference sphere of its material carry that override
(:func:`addon.materials.apply_material_override`) until the capture ends.

``reference_spheres`` adds, in a row below the object in the image: a chrome sphere
(glossy, roughness :data:`CHROME_ROUGHNESS`, so the sun's highlight is a visible blob), a
diffuse sphere (Diffuse BSDF, albedo 0.8) and a sphere of the target's own material. Their
world centres and radii go to
``rig_params["spheres"]`` (a JSON list) for ``chrome_sphere`` and ``example_based``; their
masks follow from centre and radius, and the object mask (``pass_index``) excludes them.
They sit nearer the camera than the object (so the object never shadows them), and only
camera rays see them (Cycles ray visibility: no shadows cast on the object, no light bounced
onto it).
"""

import json
import math

import bmesh
import bpy
import numpy as np
from mathutils import Matrix

from . import (DERIVED_PROP, INDEX_PROP, NAME_PROP, SENSOR_MM, look_matrix, new_camera,
               new_light, rig_cameras, rig_lights, rig_target, target_bounds, target_points)
from ...core.errors import InputError
from ..materials import apply_material_override, shader_material
from ...core.photometric.lights import dome_directions
from ..convert import fov_half_angles

#: Height of the viewpoint above the target centre, as an angle (degrees).
ELEVATION_DEG = 30.0
#: Reference sphere radius as a fraction of the object's framing radius.
SPHERE_FRACTION = 0.4
#: Roughness of the chrome sphere: a zero-angle sun on a perfect mirror leaves no visible
#: highlight, and a sub-pixel one is missed by the pixel samples; 0.25 spreads it over a few
#: pixels while its centroid stays at the mirror direction.
CHROME_ROUGHNESS = 0.25
SPHERES = (("chrome", "ScanLab Chrome"), ("diffuse", "ScanLab Diffuse 0.8"),
           ("reference", None))


def _axes():
    """Unit vectors (back toward the camera, image right, image up) in rig coordinates."""
    el = math.radians(ELEVATION_DEG)
    back = np.array([0.0, -math.cos(el), math.sin(el)])
    f = -back
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    return back, right, up


def _sphere_centres(radius):
    """(3, 3) rig-frame centres of the reference spheres and their radius.

    The row sits below the object in the image and ``radius + r`` nearer the camera than
    the object's centre: a ray from a sphere toward any dome light (all on the camera's side)
    then moves away from the object and cannot be blocked by it, so the calibration spheres
    are never in the object's shadow.
    """
    back, right, up = _axes()
    r = SPHERE_FRACTION * radius
    return np.array([-up * (radius + 1.3 * r) + right * (k - 1) * 3.2 * r + back * (radius + r)
                     for k in range(3)]), r


def _sphere_points(centres, r, n=64):
    """Points on the spheres' surfaces (for framing)."""
    g = np.random.default_rng(0).standard_normal((n, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return np.concatenate([c + r * g for c in centres])


def _material(name, kind):
    chrome = kind == "chrome"
    mat, bsdf, created = shader_material(
        name, "ShaderNodeBsdfGlossy" if chrome else "ShaderNodeBsdfDiffuse",
        roughness=CHROME_ROUGHNESS if chrome else 0.0)
    if created:
        grey = 1.0 if chrome else 0.8
        bsdf.inputs["Color"].default_value = (grey, grey, grey, 1.0)
    return mat


def _sphere_object(root, name, centre, radius, material):
    kind = root["scanlab_rig"]
    me = bpy.data.meshes.new(f"ScanLab {kind} {name}")
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=96, v_segments=48, radius=radius)
    bm.to_mesh(me)
    bm.free()
    for poly in me.polygons:
        poly.use_smooth = True
    if material is not None:
        me.materials.append(material)
    obj = bpy.data.objects.new(f"ScanLab {kind} {name}", me)
    root.users_collection[0].objects.link(obj)
    obj.parent = root
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.matrix_basis = Matrix.Translation(centre.tolist())
    obj.pass_index = 0  # never part of the object mask
    # never shadows the object (the object cannot shadow it either), and lights nothing
    # else by interreflection: only camera rays see it
    obj.visible_shadow = False
    obj.visible_diffuse = False
    obj.visible_glossy = False
    obj.visible_transmission = False
    obj[NAME_PROP] = name
    return obj


def _fits(points, aim, d, tx, ty):
    back, right, up = _axes()
    v = points - (aim + back * d)
    z = -v @ back
    return bool(np.all(z > 0) and np.all(np.abs(v @ right) <= tx * z) and
                np.all(np.abs(v @ up) <= ty * z))


def layout(points, settings):
    """Framing of the rig-frame points (N, 3), scaled by the margin, with the reference
    spheres when they are on.

    Returns
    -------
    distance : float
        Camera distance from the aim point (metres; smallest that fits, by bisection).
    aim : (3,) float
        Rig-frame point the camera looks at.
    half : (float, float)
        Half width and half height of the framed region seen along the axis (metres), for
        the orthographic scale.
    radius : float
        The object's framing radius (metres).
    """
    pts = points * settings["margin"]
    radius = max(float(np.linalg.norm(pts, axis=1).max()), 1e-3)
    if settings["reference_spheres"]:
        centres, r = _sphere_centres(radius)
        pts = np.concatenate([pts, _sphere_points(centres, r * settings["margin"])])
    back, right, up = _axes()
    x, y = pts @ right, pts @ up
    aim = right * 0.5 * (x.max() + x.min()) + up * 0.5 * (y.max() + y.min())
    half = (0.5 * float(x.max() - x.min()), 0.5 * float(y.max() - y.min()))
    hx, hy = fov_half_angles(settings["focal_mm"], SENSOR_MM,
                             settings["resolution_x"], settings["resolution_y"])
    tx, ty = math.tan(hx), math.tan(hy)
    lo, hi = 0.0, 2.0 * radius
    for _ in range(60):
        if _fits(pts, aim, hi, tx, ty):
            break
        lo, hi = hi, 2.0 * hi
    else:
        raise InputError("light_dome: the object cannot be framed; use a shorter focal length")
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _fits(pts, aim, mid, tx, ty) else (mid, hi)
    return hi, aim, half, radius


def build(root, target, settings):
    """Place the root at the target centre; add the camera, the dome lights and the spheres."""
    if settings["elevation_max_deg"] < settings["elevation_min_deg"]:
        raise InputError("light_dome: elevation_max_deg must not be below elevation_min_deg")
    lo, hi = target_bounds(target)
    centre = (lo + hi) / 2.0
    points = target_points(target) - centre
    d, aim, (half_w, half_h), radius = layout(points, settings)
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = radius * 0.25
    back, right, up = _axes()
    cam = new_camera(root, "cam", 0, look_matrix(aim + back * d, aim), settings["focal_mm"],
                     clip_end=max(100.0, 20.0 * d), clip_start=min(0.1, d / 100.0))
    if settings["orthographic"]:
        w, h = settings["resolution_x"], settings["resolution_y"]
        cam.data.type = "ORTHO"
        cam.data.ortho_scale = 2.0 * max(half_w, half_h * w / h) * 1.02
    dirs = dome_directions(settings["lights"], settings["elevation_min_deg"],
                           settings["elevation_max_deg"], axis=back)
    E = settings["light_strength"]
    dist = settings["light_distance"] or 5.0 * radius
    for i, l in enumerate(dirs):
        m = look_matrix(l * (dist if settings["light_type"] == "point" else d),
                        [0.0, 0.0, 0.0])
        if settings["light_type"] == "sun":
            new_light(root, f"light_{i:02d}", i, "SUN", m, E, angle=0.0)
        else:
            new_light(root, f"light_{i:02d}", i, "POINT", m, E * 4.0 * math.pi * dist ** 2,
                      shadow_soft_size=0.0)
    spheres = []
    if settings["reference_spheres"]:
        centres, r = _sphere_centres(radius)
        for (kind, mat_name), c in zip(SPHERES, centres):
            mat = _material(mat_name, kind) if mat_name else target.active_material
            _sphere_object(root, f"sphere_{kind}", c, r, mat)
            entry = {"kind": kind, "center": (centre + c).tolist(), "radius": float(r)}
            if kind == "diffuse":
                entry["albedo"] = 0.8
            spheres.append(entry)
    # what the builder derived; capture stores these in rig_params over the settings
    root[DERIVED_PROP] = {"distance": d, "light_distance": float(dist),
                          "spheres": json.dumps(spheres)}


def frames(root):
    """One frame per light (only that light on), then the ambient frame (all off)."""
    cam = rig_cameras(root)[0]
    out = [{"camera": cam, "lights": [light], "object_matrix": None,
            "keys": {"light": int(light[INDEX_PROP])}, "name": f"light_{i:02d}"}
           for i, light in enumerate(rig_lights(root))]
    out.append({"camera": cam, "lights": [], "object_matrix": None, "keys": {"ambient": True},
                "name": "ambient"})
    return out


def prepare(root, scene, state, settings):
    """Direct light only, every light sampled; the ``material`` override on the target and on
    the reference sphere of its material (both restored after the capture)."""
    state.set(scene.cycles, "max_bounces", 0)
    state.set(scene.cycles, "light_sampling_threshold", 0.0)
    reference = [o for o in root.children if o.get(NAME_PROP) == "sphere_reference"]
    apply_material_override([rig_target(root)] + reference, settings["material"], state)
