"""Rigs as Blender objects: a root Empty with child cameras and lights in their own collection.

A rig of kind ``K`` is:

- a root Empty with custom properties ``scanlab_rig = K``, ``scanlab_target`` (the scanned
  object), ``scanlab_ground_truth`` (comma-separated camera names that get ground truth; empty
  means the first camera) and one custom property per setting declared for ``K`` in
  ``core/rigs.py`` (validated with those :class:`~scanlab.core.registry.Param`);
- child cameras and lights (custom properties ``scanlab_name`` and ``scanlab_index``), all in
  a collection "ScanLab Rig K" linked to the scene.

Each kind is a module ``addon/rigs/<kind>.py`` with two functions::

    build(root, target, settings)   # create cameras / lights as children of root
    frames(root) -> list of dict    # what capture renders, in order

A frame dict has ``camera`` (a camera object of the rig), ``lights`` (the light objects that are
on; None = all lights of the rig), ``object_matrix`` (a world matrix for the target during this
frame, or None to leave it), ``keys`` (extra keys stored with the frame in capture.json, e.g.
``light``, ``angle``) and optionally ``name`` (the image file stem). A rig that moves one camera
through many poses (orbit) gives such frames ``camera_matrix`` (the camera's world matrix for
this frame) and ``camera_name`` (the pose's camera name in capture.json, e.g. ``view_007``).
A module may also define ``prepare(root, scene, state, settings)``, called once before the
first render, to change scene settings through ``state.set(owner, attr, value)`` (a
:class:`scanlab.addon.capture.SceneState`, restored afterwards), e.g. a black world or no bounces.
Helpers that only show things in the viewport must have ``hide_render = True``.
"""

import importlib
import math
import pkgutil

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ...core import registry
from ...core.errors import InputError, RegistryError

ROOT_PROP = "scanlab_rig"
TARGET_PROP = "scanlab_target"
GT_PROP = "scanlab_ground_truth"
NAME_PROP = "scanlab_name"
INDEX_PROP = "scanlab_index"
DERIVED_PROP = "scanlab_derived"
#: JSON of the last coverage prediction on the rig root (method -> share, hint): the panel's.
COVERAGE_PROP = "scanlab_coverage"

#: Width of the sensor every rig camera uses (mm); core/rigs.py states focal lengths against it.
SENSOR_MM = 36.0


# --- kinds ------------------------------------------------------------------------------------
def builder_kinds():
    """Rig kinds that have a Blender builder module here (sorted)."""
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))


def kinds():
    """Rig kinds that are both declared in the core registry and buildable in Blender."""
    declared = registry.rigs()
    return [k for k in declared if k in builder_kinds()]


def rig_module(kind):
    """The builder module of ``kind``; an unknown kind lists the known ones."""
    if kind not in registry.rigs():
        raise RegistryError(f"unknown rig {kind!r}; known rigs: {', '.join(kinds()) or 'none'}")
    if kind not in builder_kinds():
        raise RegistryError(f"rig {kind!r} has no Blender builder yet; rigs that can be built: "
                            f"{', '.join(kinds()) or 'none'}")
    return importlib.import_module(f"{__name__}.{kind}")


def validate_settings(kind, settings):
    """All settings of ``kind``: defaults updated by ``settings``, each coerced and range-checked.

    Raises
    ------
    RegistryError
        An unknown setting (the message lists the known ones) or a value out of range.
    """
    params = registry.rig(kind)["params"]
    known = {p.name: p for p in params}
    unknown = [k for k in settings if k not in known]
    if unknown:
        raise RegistryError(f"rig {kind} has no setting {', '.join(map(repr, unknown))}; its "
                            f"settings are {', '.join(known)}")
    values = {p.name: p.default for p in params}
    for name, value in settings.items():
        values[name] = known[name].coerce(value, f"rig {kind}")
    return values


# --- rig objects ------------------------------------------------------------------------------
def collection_name(kind):
    return f"ScanLab Rig {kind}"


def is_rig_root(obj):
    return obj is not None and obj.type == "EMPTY" and ROOT_PROP in obj.keys()


def find_rig(scene=None, kind=None):
    """The rig root of ``scene`` (the active object's rig first), or None.

    Parameters
    ----------
    scene : bpy.types.Scene, optional
        Default: the context scene.
    kind : str, optional
        Only a rig of this kind.
    """
    scene = scene or bpy.context.scene
    active = getattr(bpy.context, "active_object", None)
    candidates = []
    obj = active
    while obj is not None:
        candidates.append(obj)
        obj = obj.parent
    candidates += [o for o in scene.objects if is_rig_root(o)]
    for obj in candidates:
        if is_rig_root(obj) and obj.name in scene.objects and \
                (kind is None or obj[ROOT_PROP] == kind):
            return obj
    return None


def rig_kind(root):
    if not is_rig_root(root):
        raise InputError(f"{getattr(root, 'name', root)!r} is not a ScanLab rig (add one with "
                         "scanlab.add_rig)")
    return str(root[ROOT_PROP])


def rig_settings(root):
    """The settings of the rig at ``root`` (custom properties), validated again."""
    kind = rig_kind(root)
    params = registry.rig(kind)["params"]
    values = {p.name: root[p.name] for p in params if p.name in root.keys()}
    return validate_settings(kind, values)


def rig_derived(root):
    """Values the builder derived from the settings (e.g. the automatic baseline), as a dict."""
    d = root.get(DERIVED_PROP)
    return d.to_dict() if hasattr(d, "to_dict") else dict(d or {})


def rig_target(root):
    """The object the rig scans."""
    target = root.get(TARGET_PROP)
    if target is None or not isinstance(target, bpy.types.Object) or \
            target.name not in bpy.data.objects:
        raise InputError(f"rig {root.name!r} has no target object (it was deleted?); add the "
                         "rig again around the object")
    return target


def _ordered(root, type_):
    objs = [o for o in root.children if o.type == type_ and INDEX_PROP in o.keys()]
    return sorted(objs, key=lambda o: o[INDEX_PROP])


def rig_cameras(root):
    """The rig's camera objects in order."""
    return _ordered(root, "CAMERA")


def rig_lights(root):
    """The rig's light objects in order."""
    return _ordered(root, "LIGHT")


def ground_truth_cameras(root, names=None):
    """Names of the cameras that get ground truth (default: the first camera).

    Parameters
    ----------
    names : list of str, optional
        Every camera name of the capture in order (default: the rig's camera objects; a rig
        whose frames move one camera gives each pose its own name, see :func:`frame_camera_name`).
    """
    if names is None:
        names = [c[NAME_PROP] for c in rig_cameras(root)]
    chosen = [s.strip() for s in str(root.get(GT_PROP, "")).split(",") if s.strip()]
    if not chosen:
        return names[:1]
    if chosen == ["all"]:
        return list(names)
    bad = [c for c in chosen if c not in names]
    if bad:
        raise InputError(f"rig {root.name!r}: ground-truth camera(s) {', '.join(bad)} are not "
                         f"among its cameras {', '.join(names)}")
    return chosen


def frame_camera_name(frame):
    """The capture camera name of a frame: ``camera_name`` if the frame moves its camera to
    its own pose, else the camera object's ``scanlab_name``."""
    return frame.get("camera_name") or frame["camera"][NAME_PROP]


def capture_camera_names(root, frames):
    """Camera names of a capture in order: rig cameras that no frame moves, then each pose of
    the moving ones."""
    moved = {f["camera"].name for f in frames if f.get("camera_matrix") is not None}
    names = [c[NAME_PROP] for c in rig_cameras(root) if c.name not in moved]
    for f in frames:
        n = frame_camera_name(f)
        if n not in names:
            names.append(n)
    return names


def _remove_objects(objs):
    """Delete objects and the camera / light / mesh data only they used."""
    for obj in objs:
        if obj.name not in bpy.data.objects:
            continue
        data = obj.data
        bpy.data.objects.remove(obj, do_unlink=True)
        if data is not None and data.users == 0:
            if isinstance(data, bpy.types.Camera):
                bpy.data.cameras.remove(data)
            elif isinstance(data, bpy.types.Light):
                bpy.data.lights.remove(data)
            elif isinstance(data, bpy.types.Mesh):
                bpy.data.meshes.remove(data)


def _remove_collection(coll):
    _remove_objects(list(coll.objects))
    bpy.data.collections.remove(coll)


def remove_rig(root):
    """Delete the rig at ``root``: its objects, their data and its collection."""
    kind = rig_kind(root)
    coll = bpy.data.collections.get(collection_name(kind))
    _remove_objects(list(root.children_recursive) + [root])
    if coll is not None:
        _remove_collection(coll)


def add_rig(kind, target, ground_truth="", scene=None, **settings):
    """Build a rig of ``kind`` around ``target``.

    An existing rig of the same kind in the scene is replaced.

    Parameters
    ----------
    kind : str
        A rig kind declared in ``core/rigs.py`` with a builder here (:func:`kinds`).
    target : bpy.types.Object
        The object to scan; it is not moved.
    ground_truth : str
        Comma-separated camera names that get ground truth in a capture ("" = the first camera,
        "all" = every camera).
    scene : bpy.types.Scene, optional
    **settings
        The rig's settings (``core.registry.rig(kind)["params"]``); the rest take defaults.

    Returns
    -------
    bpy.types.Object
        The rig root (an Empty). The scene's render resolution is set to the rig's, so that
        looking through a rig camera shows what will be captured.
    """
    scene = scene or bpy.context.scene
    module = rig_module(kind)
    if target is None or not isinstance(target, bpy.types.Object):
        raise InputError(f"add_rig needs a target object, got {target!r}")
    if target.type not in ("MESH", "CURVE", "SURFACE", "META", "FONT"):
        raise InputError(f"target {target.name!r} is a {target.type}, not something with a surface")
    values = validate_settings(kind, settings)
    old = find_rig(scene, kind)
    if old is not None:
        remove_rig(old)
    old_coll = bpy.data.collections.get(collection_name(kind))
    if old_coll is not None:
        _remove_collection(old_coll)
    coll = bpy.data.collections.new(collection_name(kind))
    scene.collection.children.link(coll)
    root = bpy.data.objects.new(f"ScanLab {kind}", None)
    coll.objects.link(root)
    root.empty_display_type = "PLAIN_AXES"
    root[ROOT_PROP] = kind
    root[TARGET_PROP] = target
    root[GT_PROP] = str(ground_truth or "")
    for p in registry.rig(kind)["params"]:
        root[p.name] = values[p.name]
        ui = root.id_properties_ui(p.name)
        opts = {"description": p.help}
        if p.type in (int, float):
            if p.min is not None:
                opts["min"] = p.min
            if p.max is not None:
                opts["max"] = p.max
        ui.update(**opts)
    scene.render.resolution_x = values.get("resolution_x", scene.render.resolution_x)
    scene.render.resolution_y = values.get("resolution_y", scene.render.resolution_y)
    scene.render.resolution_percentage = 100
    try:
        module.build(root, target, values)
        ground_truth_cameras(root, capture_camera_names(root, module.frames(root)))
    except BaseException:
        remove_rig(root)
        raise
    bpy.context.view_layer.update()
    return root


def update_rig(root):
    """Rebuild the cameras and lights of ``root`` from its (possibly edited) settings."""
    kind = rig_kind(root)
    target = rig_target(root)
    values = rig_settings(root)
    _remove_objects(list(root.children_recursive))
    rig_module(kind).build(root, target, values)
    bpy.context.view_layer.update()
    return root


# --- helpers for rig modules --------------------------------------------------------------------
def target_bounds(target):
    """World axis-aligned bounds ((3,), (3,)) of the evaluated ``target``."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ev = target.evaluated_get(depsgraph)
    corners = np.array([ev.matrix_world @ Vector(c) for c in ev.bound_box], dtype=np.float64)
    return corners.min(axis=0), corners.max(axis=0)


def target_points(target, max_points=5000):
    """World positions (N, 3) of the evaluated ``target``'s vertices (evenly subsampled to at
    most ``max_points``), for framing that follows the silhouette rather than the box."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ev = target.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        co = np.empty(len(me.vertices) * 3, np.float32)
        me.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    co = co.reshape(-1, 3).astype(np.float64)
    if len(co) == 0:
        lo, hi = target_bounds(target)
        return np.array([lo, hi])
    if len(co) > max_points:
        co = co[np.linspace(0, len(co) - 1, max_points).astype(np.int64)]
    M = np.array(target.matrix_world, dtype=np.float64)
    return co @ M[:3, :3].T + M[:3, 3]


def framing_sphere(target, margin, purpose):
    """Centre (3,) of ``target``'s world bounding box and the radius (metres) about it of its
    vertices scaled by ``margin``: the sphere a rig that circles the object must keep in view.

    ``purpose`` ends the message of the :class:`InputError` raised for a target without extent
    ("object 'X' has no extent to <purpose>")."""
    lo, hi = target_bounds(target)
    centre = (lo + hi) / 2.0
    pts = (target_points(target) - centre) * margin
    radius = float(np.linalg.norm(pts, axis=1).max())
    if radius <= 0:
        raise InputError(f"object {target.name!r} has no extent to {purpose}")
    return centre, radius


def _link_child(root, obj, name, index, local_matrix):
    coll = root.users_collection[0]
    coll.objects.link(obj)
    obj.parent = root
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.matrix_basis = local_matrix
    obj[NAME_PROP] = name
    obj[INDEX_PROP] = index
    return obj


def new_camera(root, name, index, local_matrix, focal_mm, clip_end=1000.0, clip_start=0.01,
               display_size=None):
    """A perspective camera child of ``root`` (sensor 36 mm, horizontal fit); its frustum is
    drawn ``display_size`` long in the viewport (cameras never render)."""
    kind = root[ROOT_PROP]
    data = bpy.data.cameras.new(f"ScanLab {kind} {name}")
    if display_size:
        data.display_size = display_size
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = SENSOR_MM
    data.lens = focal_mm
    data.clip_start, data.clip_end = clip_start, clip_end
    obj = bpy.data.objects.new(f"ScanLab {kind} {name}", data)
    return _link_child(root, obj, name, index, local_matrix)


def new_light(root, name, index, light_type, local_matrix, strength, **attrs):
    """A light child of ``root``; ``attrs`` set on its data (``angle``, ``shadow_soft_size``...)."""
    kind = root[ROOT_PROP]
    data = bpy.data.lights.new(f"ScanLab {kind} {name}", light_type)
    data.energy = strength
    for k, v in attrs.items():
        setattr(data, k, v)
    obj = bpy.data.objects.new(f"ScanLab {kind} {name}", data)
    return _link_child(root, obj, name, index, local_matrix)


def add_key_light(root, distance, direction=(-0.4, -0.5, 1.0), strength=3.0):
    """The rig's key light: a sun from ``direction`` (rig axes, towards the light) at
    ``distance``, 2 degrees wide so shadows stay crisp."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    return new_light(root, "key", 0, "SUN", look_matrix(d * distance, [0.0, 0.0, 0.0]), strength,
                     angle=math.radians(2.0))


def look_matrix(eye, target, up=(0.0, 0.0, 1.0)):
    """A Blender object matrix at ``eye`` whose -Z looks at ``target`` with +Y towards ``up``."""
    eye = np.asarray(eye, float)
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    x = np.cross(f, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(f, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, -f, eye
    return Matrix(m.tolist())


def fit_distance(radius, half_fov, offset_angle=0.0):
    """Distance at which a sphere of ``radius`` fits in a cone of ``half_fov`` (radians) whose
    axis is ``offset_angle`` away from the sphere's centre."""
    room = half_fov - abs(offset_angle)
    if room <= 0.01:
        raise InputError("the object cannot be framed: the camera offset leaves no field of "
                         "view (reduce the baseline or toe-in, or use a shorter focal length)")
    return radius / math.sin(room)


# --- coverage before the work (core/coverage.py) --------------------------------------------------
#: Lights that only light the scene for the cameras (not a method's emitters).
_SCENE_LIGHTS = ("key", "fill")


def _emitter(light, centre, radius, T, name):
    """A light as a coverage viewpoint (in the object's rest frame through ``T``)."""
    from ...core.coverage import viewpoint
    M = np.array(T @ light.matrix_world, dtype=np.float64)
    if light.data.type == "SUN":  # a distant light: far along the direction towards it
        towards = M[:3, 2] / max(np.linalg.norm(M[:3, 2]), 1e-300)
        eye = centre + towards * 100.0 * radius
    else:
        eye = M[:3, 3]
    return viewpoint(name, eye, centre, radius)


def rig_viewpoints(root):
    """The rig's cameras and emitters as the object sees them, for coverage prediction.

    Returns
    -------
    setups : list of (list of Camera, list of Camera)
        One (cameras, emitters) entry per pose of the object (frames with an
        ``object_matrix`` are moved back to the object's rest frame); cameras in capture
        order (the reference first), emitters the rig's own lights (projector, laser, lamp,
        dome lights; not the key and fill lights) as :func:`core.coverage.viewpoint`.
    centre : (3,) float
        Centre of the object's bounding box (metres).
    radius : float
        Radius about it of the object's vertices (metres).
    """
    from ..convert import camera_from_blender
    kind = rig_kind(root)
    target = rig_target(root)
    scene = bpy.context.scene
    centre, radius = framing_sphere(target, 1.0, "predict coverage")
    rest = target.matrix_world.copy()
    lights = [o for o in rig_lights(root) if o.get(NAME_PROP) not in _SCENE_LIGHTS]
    setups = {}
    for fr in rig_module(kind).frames(root):
        om = fr.get("object_matrix")
        key = None if om is None else tuple(round(v, 9) for row in om for v in row)
        T = rest @ om.inverted() if om is not None else Matrix.Identity(4)
        cams, emitters, names = setups.setdefault(key, ([], [], set()))
        name = frame_camera_name(fr)
        if name not in names:
            names.add(name)
            cam = fr["camera"]
            saved = cam.matrix_world.copy()
            try:
                pose = fr.get("camera_matrix")
                cam.matrix_world = T @ (saved if pose is None else pose)
                cams.append(camera_from_blender(cam, scene, name))
            finally:
                cam.matrix_world = saved
        on = lights if fr.get("lights") is None else [o for o in fr["lights"] if o in lights]
        for light in on:
            lname = f"light {light.get(NAME_PROP, light.name)}"
            if lname not in names:
                names.add(lname)
                emitters.append(_emitter(light, centre, radius, T, lname))
    return [(c, e) for c, e, _ in setups.values()], centre, radius


#: Surface samples of a coverage prediction (a share of the surface, not a metric: a few
#: tens of thousands answer to a percent).
COVERAGE_SAMPLES = 20_000


def predict_coverage(root, method_params):
    """Share of the target's surface each method can recover with the rig at ``root``.

    Parameters
    ----------
    root : bpy.types.Object
        A rig root.
    method_params : dict
        Method name -> resolved parameters (or None for the defaults).

    Returns
    -------
    dict
        Method name -> ``share`` (0..1), ``rule``, ``hint`` (:func:`core.coverage.predict`),
        and ``seen`` (share seen by any camera of the rig at all).
    """
    from ...core import coverage
    from ..capture import surface_samples
    kind = rig_kind(root)
    setups, centre, _ = rig_viewpoints(root)
    points, _, normals = surface_samples(rig_target(root), n=COVERAGE_SAMPLES, seed=1)
    spacing = coverage.sample_spacing(points)
    seen = coverage.predict(points, normals, setups, {"min_views": 1, "max_angle_deg": 89.0},
                            centre, kind, spacing)["share"]
    out, by_rule = {}, {}
    for name, params in method_params.items():
        rule = registry.coverage_rule(name, kind, params)
        key = tuple(sorted(rule.items()))
        if key not in by_rule:  # methods with the same rule share one prediction
            by_rule[key] = coverage.predict(points, normals, setups, rule, centre, kind,
                                            spacing)
        out[name] = dict(by_rule[key], seen=seen)
    return out
