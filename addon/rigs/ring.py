"""Ring rig: ``views`` inward-looking cameras on one or more rings, or over a hemisphere band.

Rings are horizontal circles around the object's bounding-box centre at elevations spaced
evenly from ``elevation_deg`` to ``second_elevation_deg`` (``rings`` of them, alternate rings
staggered by half a step); ``layout = hemisphere`` spreads ``views`` cameras evenly over the
band between the two elevations instead (:mod:`core.multiview.layout`). Every camera looks at
the centre with world +Z up. The distance is ``distance``, or the smallest at which the object
(scaled by ``margin``) fits in every view. A key and a fill light fixed in the world light the
object from opposite sides. Every camera gets ground truth (object masks for the silhouettes)
unless the rig is given its own list.
"""


import numpy as np
from mathutils import Matrix

from . import DERIVED_PROP, GT_PROP, look_matrix, new_camera, rig_cameras
from ...core.multiview.layout import hemisphere_eyes, ring_eyes
from .turntable import _fit, add_lights

NAME_FORMAT = "cam_{:03d}"


def eyes_of(settings, distance):
    """(N, 3) camera centres relative to the object centre."""
    lo, hi = settings["elevation_deg"], settings["second_elevation_deg"]
    n = settings["views"]
    if settings["layout"] == "hemisphere":
        return hemisphere_eyes(n, distance, (0.0, 0.0, 0.0), min(lo, hi), max(lo, hi))
    rings = settings["rings"]
    els = np.linspace(lo, hi, rings) if rings > 1 else [lo]
    return np.concatenate([ring_eyes(n, el, distance, (0.0, 0.0, 0.0),
                                     azimuth0_deg=(180.0 / n) * (r % 2))
                           for r, el in enumerate(els)])


def build(root, target, settings):
    """The cameras of the layout, a key and a fill light."""
    centre, radius, distance = _fit(target, settings)
    root.matrix_world = Matrix.Translation(centre.tolist())
    root.empty_display_size = radius * 0.25
    clip_end = max(100.0, 20.0 * distance)
    for i, eye in enumerate(eyes_of(settings, distance)):
        new_camera(root, NAME_FORMAT.format(i), i, look_matrix(eye, (0.0, 0.0, 0.0)),
                   settings["focal_mm"], clip_end=clip_end,
                   clip_start=min(0.1, distance / 100.0), display_size=0.1 * distance)
    root[DERIVED_PROP] = {"distance": distance, "radius": radius, "centre": centre.tolist()}
    if not str(root.get(GT_PROP, "")).strip():
        root[GT_PROP] = "all"  # the silhouette methods need every view's object mask
    add_lights(root, distance)


def frames(root):
    """One frame per camera, in order."""
    return [{"camera": cam, "lights": None, "object_matrix": None, "keys": {},
             "name": cam["scanlab_name"]} for cam in rig_cameras(root)]
