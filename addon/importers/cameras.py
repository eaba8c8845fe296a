"""Camera sets (structure from motion) -> sparse points, camera objects, the camera paths."""

import os

import bpy
import numpy as np

from .objects import RESULTS_COLLECTION, _object, results_collection, vertex_mesh
from .points import import_points


def _import_cameras(result, name, collection, meta, capture, texture):
    """The sparse points, a camera object per pose parented to them, and the camera paths."""
    obj = import_points(result.points.points, name, result.points.colors,
                        collection=collection, metadata=meta)
    # photographs: each recovered camera shows its photo as background image
    images_dir = result.extras.get("images_dir")
    for cam in result.cameras:
        photo = os.path.join(images_dir, cam.name) if images_dir else None
        import_camera(cam, collection=collection, parent=obj,
                      background=photo if photo and os.path.isfile(photo) else None)
    _camera_set_paths(result, name, obj, collection, capture)
    return obj


def _camera_set_paths(result, name, obj, collection, capture):
    """Beside a CameraSet's points ``obj``: the animated camera and the camera paths.

    The recovered path always; the true path when ``capture`` holds the true poses of the
    same cameras (by name). Their names are stored on ``obj`` (``scanlab_animated_camera``,
    ``scanlab_recovered_path``, ``scanlab_true_path``)."""
    anim = import_animated_camera(result.cameras, f"{name} camera", collection, parent=obj)
    obj["scanlab_animated_camera"] = anim.name
    centres = np.array([c.center for c in result.cameras])
    rec = import_polyline(centres, f"{name} recovered path", collection, parent=obj)
    obj["scanlab_recovered_path"] = rec.name
    if capture is not None and capture.meta.get("true_poses", True):
        names = {c.name for c in capture.cameras}
        if all(c.name in names for c in result.cameras):
            true = np.array([capture.camera(c.name).center for c in result.cameras])
            path = import_polyline(true, f"{name} true path", collection, parent=obj)
            obj["scanlab_true_path"] = path.name


def import_polyline(points, name, collection=RESULTS_COLLECTION, parent=None):
    """An open polyline (a mesh of N vertices and N - 1 edges) through ``points``.

    Parameters
    ----------
    points : (N, 3) float
        World coordinates (metres), in path order.
    """
    me, v = vertex_mesh(name, points, "path points")
    if len(v) > 1:
        me.edges.add(len(v) - 1)
        idx = np.arange(len(v), dtype=np.int32)
        me.edges.foreach_set("vertices", np.stack([idx[:-1], idx[1:]], axis=1).ravel())
    me.update()
    obj = _object(name, me, collection, {"scanlab_result": "path"})
    if parent is not None:
        obj.parent = parent
        obj.matrix_parent_inverse = parent.matrix_world.inverted()
    return obj


def import_animated_camera(cameras, name, collection=RESULTS_COLLECTION, parent=None):
    """One camera object moving through ``cameras``: a pose keyframe per view.

    View i is keyframed at scene frame ``frame_start + i`` (stored as ``scanlab_frame_start``);
    the scene's frame range is extended to cover the views. Lens and shifts are those of the
    first camera. Rotations are quaternions kept on one hemisphere, so that the motion between
    keys is the short way round.
    """
    from mathutils import Quaternion

    from ..convert import camera_to_blender

    scene = bpy.context.scene
    obj = import_camera(cameras[0], collection=collection, parent=parent)
    obj.name = name
    obj.rotation_mode = "QUATERNION"
    start = scene.frame_start
    r = scene.render
    saved = (r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x,
             r.pixel_aspect_y)
    prev = None
    try:
        for i, cam in enumerate(cameras):                 # loop over views
            camera_to_blender(cam, obj, scene)
            q = Quaternion(obj.rotation_quaternion)
            if prev is not None and q.dot(prev) < 0:
                obj.rotation_quaternion = -q
            prev = Quaternion(obj.rotation_quaternion)
            obj.keyframe_insert("location", frame=start + i)
            obj.keyframe_insert("rotation_quaternion", frame=start + i)
        camera_to_blender(cameras[0], obj, scene)         # the lens of the first view
    finally:
        (r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x,
         r.pixel_aspect_y) = saved
    scene.frame_end = max(scene.frame_end, start + len(cameras) - 1)
    obj["scanlab_frame_start"] = start
    obj["scanlab_result"] = "animated_camera"
    return obj


def import_camera(camera, collection=RESULTS_COLLECTION, parent=None, background=None):
    """A Blender camera object that renders ``camera`` (the scene's resolution is kept).

    ``background``: an image file shown behind the camera's view (its photograph)."""
    from ..convert import camera_to_blender

    scene = bpy.context.scene
    r = scene.render
    saved = (r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x,
             r.pixel_aspect_y)
    data = bpy.data.cameras.new(camera.name)
    obj = bpy.data.objects.new(camera.name, data)
    results_collection(collection).objects.link(obj)
    try:
        camera_to_blender(camera, obj, scene)
    finally:
        (r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x,
         r.pixel_aspect_y) = saved
    if background is not None:
        bg = data.background_images.new()
        bg.image = bpy.data.images.load(os.fspath(background), check_existing=True)
        bg.frame_method = "FIT"
        data.show_background_images = True
    if parent is not None:
        mw = obj.matrix_world.copy()
        obj.parent = parent
        obj.matrix_parent_inverse = parent.matrix_world.inverted()
        obj.matrix_world = mw
    return obj
