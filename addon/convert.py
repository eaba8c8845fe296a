"""Blender camera / light  <->  core Camera / light dict.

The intrinsics follow Blender's view plane exactly (see BLENDER-NOTES, "Camera intrinsics"):
sensor fit AUTO / HORIZONTAL / VERTICAL, lens shift, resolution percentage, pixel aspect and
orthographic cameras. Extrinsics are in the OpenCV convention: Blender cameras look down their
local -Z with +Y up, so ``R = diag(1, -1, -1) @ R_world^T``.
"""

import math

import numpy as np
from mathutils import Matrix

from ..core.camera import Camera
from ..core.errors import InputError

_FLIP = np.diag([1.0, -1.0, -1.0])


def render_size(scene):
    """(width, height) in pixels of the images ``scene`` renders (percentage applied)."""
    r = scene.render
    # Blender truncates, as in BKE_render_resolution.
    return (r.resolution_x * r.resolution_percentage // 100,
            r.resolution_y * r.resolution_percentage // 100)


def _view_plane(cam_data, scene):
    """Blender's view-plane quantities: (winx, winy, ycor, horizontal_fit, sensor)."""
    r = scene.render
    winx, winy = render_size(scene)
    ycor = r.pixel_aspect_y / r.pixel_aspect_x
    fit = cam_data.sensor_fit
    if fit == "AUTO":
        horizontal = r.pixel_aspect_x * winx >= r.pixel_aspect_y * winy
        sensor = cam_data.sensor_width
    elif fit == "HORIZONTAL":
        horizontal, sensor = True, cam_data.sensor_width
    else:
        horizontal, sensor = False, cam_data.sensor_height
    return winx, winy, ycor, horizontal, sensor


def _world_rotation(matrix_world):
    loc, rot, _scale = matrix_world.decompose()  # Blender ignores camera scale when rendering
    return np.array(loc, dtype=np.float64), np.array(rot.to_matrix(), dtype=np.float64)


def camera_from_blender(cam_obj, scene, name=None):
    """The core :class:`~scanlab.core.camera.Camera` that ``cam_obj`` renders in ``scene``.

    Parameters
    ----------
    cam_obj : bpy.types.Object
        A camera object (perspective or orthographic).
    scene : bpy.types.Scene
        Supplies resolution, percentage and pixel aspect.
    name : str, optional
        Camera name in the capture (default: the object's ``scanlab_name`` property, else its
        name).

    Returns
    -------
    Camera
        ``K`` in pixels with pixel centres at integer coordinates, ``R, t`` world-to-camera.
    """
    if cam_obj is None or cam_obj.type != "CAMERA":
        raise InputError(f"{getattr(cam_obj, 'name', cam_obj)!r} is not a camera object")
    cam = cam_obj.data
    if cam.type not in ("PERSP", "ORTHO"):
        raise InputError(f"camera {cam_obj.name!r} is {cam.type}; only perspective and "
                         "orthographic cameras can be calibrated")
    winx, winy, ycor, horizontal, sensor = _view_plane(cam, scene)
    if winx <= 0 or winy <= 0:
        raise InputError(f"scene {scene.name!r} renders an empty image ({winx}x{winy})")
    view = winx if horizontal else ycor * winy
    if cam.type == "ORTHO":
        fx = view / cam.ortho_scale
    else:
        fx = cam.lens / sensor * view
    fy = fx / ycor
    cx = winx / 2.0 - cam.shift_x * view - 0.5
    cy = winy / 2.0 + cam.shift_y * view / ycor - 0.5
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    loc, Rw = _world_rotation(cam_obj.matrix_world)
    R = _FLIP @ Rw.T
    t = -R @ loc
    if name is None:
        name = cam_obj.get("scanlab_name", cam_obj.name)
    model = "orthographic" if cam.type == "ORTHO" else "perspective"
    extra = {"blender_object": cam_obj.name}
    if cam.type == "PERSP":
        extra.update(clip_start=cam.clip_start, clip_end=cam.clip_end)
    return Camera(name, winx, winy, K, R, t, model, extra)


def camera_to_blender(camera, cam_obj, scene):
    """Set ``cam_obj`` and ``scene`` so that Blender renders exactly ``camera``.

    Sets the lens (horizontal sensor fit, the current sensor width kept), shifts, resolution
    (percentage 100), pixel aspect (for fx != fy) and ``matrix_world``.

    Parameters
    ----------
    camera : Camera
    cam_obj : bpy.types.Object
        A camera object; its data is changed in place.
    scene : bpy.types.Scene

    Raises
    ------
    InputError
        A skewed ``K`` (Blender cannot render skew).
    """
    if cam_obj is None or cam_obj.type != "CAMERA":
        raise InputError(f"{getattr(cam_obj, 'name', cam_obj)!r} is not a camera object")
    K = camera.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if abs(K[0, 1]) > 1e-9 * fx:
        raise InputError(f"camera {camera.name!r} has skew K[0, 1] = {K[0, 1]}; Blender "
                         "cameras cannot render skewed pixels")
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = camera.width, camera.height, 100
    ycor = fx / fy
    # Both pixel aspects must be >= 1 in Blender; only their ratio matters.
    if ycor >= 1.0:
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0, ycor
    else:
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0 / ycor, 1.0
    data = cam_obj.data
    data.sensor_fit = "HORIZONTAL"
    view = float(camera.width)
    if camera.model == "orthographic":
        data.type = "ORTHO"
        data.ortho_scale = view / fx
    else:
        data.type = "PERSP"
        data.lens_unit = "MILLIMETERS"
        data.lens = fx * data.sensor_width / view
    data.shift_x = (camera.width / 2.0 - 0.5 - cx) / view
    data.shift_y = (cy + 0.5 - camera.height / 2.0) * ycor / view
    Rw = camera.R.T @ _FLIP
    m = np.eye(4)
    m[:3, :3] = Rw
    m[:3, 3] = camera.center
    cam_obj.matrix_world = Matrix(m.tolist())


_LIGHT_TYPES = {"POINT": "point", "SUN": "sun", "SPOT": "spot", "AREA": "area"}


def light_to_dict(light_obj):
    """The ``capture.json`` form of a light object.

    Returns
    -------
    dict
        ``name``, ``type`` (point, sun, spot, area), ``position`` (world, metres),
        ``direction`` (unit, world: where the light shines, its local -Z), ``strength``
        (Blender power in W, or irradiance in W/m^2 for a sun), ``color``, and by type
        ``radius`` (point, spot), ``angle`` (sun, radians), ``spot_size`` / ``spot_blend``,
        ``size`` / ``size_y`` / ``shape`` (area).
    """
    if light_obj is None or light_obj.type != "LIGHT":
        raise InputError(f"{getattr(light_obj, 'name', light_obj)!r} is not a light object")
    light = light_obj.data
    loc, Rw = _world_rotation(light_obj.matrix_world)
    direction = -Rw[:, 2]
    d = {"name": light_obj.get("scanlab_name", light_obj.name),
         "type": _LIGHT_TYPES.get(light.type, light.type.lower()),
         "position": loc.tolist(), "direction": (direction / np.linalg.norm(direction)).tolist(),
         "strength": float(light.energy), "color": [float(c) for c in light.color]}
    if light.type in ("POINT", "SPOT"):
        d["radius"] = float(light.shadow_soft_size)
    if light.type == "SUN":
        d["angle"] = float(light.angle)
    if light.type == "SPOT":
        d["spot_size"] = float(light.spot_size)
        d["spot_blend"] = float(light.spot_blend)
    if light.type == "AREA":
        d["shape"] = light.shape.lower()
        d["size"] = float(light.size)
        d["size_y"] = float(light.size_y)
    return d


def fov_half_angles(focal_mm, sensor_mm, width, height):
    """Half field of view (horizontal, vertical) in radians of a horizontally fitted lens."""
    hx = math.atan(sensor_mm / 2.0 / focal_mm)
    hy = math.atan(sensor_mm / 2.0 * height / width / focal_mm)
    return hx, hy
