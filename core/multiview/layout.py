"""Camera layouts of the turntable and ring rigs, without bpy.

The Blender rigs (``addon/rigs/turntable.py``, ``addon/rigs/ring.py``) and the synthetic
captures of the tests place their cameras with these functions, so both agree on where the
``i``-th view is. Azimuth is measured in the world XY plane from +X towards +Y; elevation
above the XY plane; all cameras look at the centre with world +Z up in the image.
"""

import math

import numpy as np

from ..camera import Camera, intrinsics, look_at
from ..errors import InputError


def ring_eyes(views, elevation_deg, distance, center=(0.0, 0.0, 0.0), azimuth0_deg=0.0):
    """(views, 3) camera centres evenly spaced on a horizontal circle around ``center``.

    Parameters
    ----------
    views : int
        Number of cameras.
    elevation_deg : float
        Angle of the cameras above the horizontal plane through ``center`` (degrees).
    distance : float
        Distance of every camera to ``center`` (metres).
    center : (3,) float
    azimuth0_deg : float
        Azimuth of the first camera (degrees).
    """
    if int(views) < 1:
        raise InputError(f"a ring needs at least one view, got {views}")
    if not distance > 0:
        raise InputError(f"camera distance must be positive, got {distance}")
    az = np.radians(azimuth0_deg + 360.0 * np.arange(int(views)) / int(views))
    el = math.radians(elevation_deg)
    c = np.asarray(center, np.float64)
    return c + distance * np.stack([math.cos(el) * np.cos(az), math.cos(el) * np.sin(az),
                                    np.full(len(az), math.sin(el))], axis=1)


def hemisphere_eyes(views, distance, center=(0.0, 0.0, 0.0), min_elevation_deg=10.0,
                    max_elevation_deg=80.0):
    """(views, 3) camera centres spread evenly over a band of the upper hemisphere
    (a Fibonacci spiral between the two elevations, equal area per camera)."""
    n = int(views)
    if n < 1:
        raise InputError(f"a hemisphere needs at least one view, got {views}")
    s0 = math.sin(math.radians(min_elevation_deg))
    s1 = math.sin(math.radians(max_elevation_deg))
    k = np.arange(n) + 0.5
    sz = s0 + (s1 - s0) * k / n
    az = k * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(1.0 - sz ** 2)
    c = np.asarray(center, np.float64)
    return c + distance * np.stack([r * np.cos(az), r * np.sin(az), sz], axis=1)


def turntable_eyes(views, elevation_deg, distance, center=(0.0, 0.0, 0.0), second_ring=False,
                   second_elevation_deg=-20.0):
    """Equivalent camera centres of a turntable: the table turns the object by
    ``360 i / views`` degrees counter-clockwise (seen from above) in front of a fixed camera
    at azimuth 0, which is the same as the camera turning by the opposite angle.

    Returns
    -------
    eyes : (views * rings, 3) float64
    angles : (views * rings,) float64
        Turntable angle of each view (degrees).
    """
    n = int(views)
    angles = 360.0 * np.arange(n) / n
    eyes = [ring_eyes(n, elevation_deg, distance, center)[(-np.arange(n)) % n]]
    ang = [angles]
    if second_ring:
        eyes.append(ring_eyes(n, second_elevation_deg, distance, center)[(-np.arange(n)) % n])
        ang.append(angles)
    return np.concatenate(eyes), np.concatenate(ang)


def framing_distance(radius, focal_px, width, height, margin=1.15):
    """Distance at which a ball of ``radius`` (times ``margin``) just fits the smaller image
    side of a camera with focal length ``focal_px`` (pixels)."""
    half = 0.5 * min(width, height) / float(focal_px)
    return float(radius * margin / math.sin(math.atan(half)))


def cameras_looking_at(eyes, target, width, height, focal_px, prefix="cam"):
    """Perspective :class:`Camera` objects at ``eyes`` looking at ``target`` (world +Z up)."""
    cams = []
    K = intrinsics(width, height, focal_px)
    for i, e in enumerate(np.asarray(eyes, np.float64)):
        R, t = look_at(e, target)
        cams.append(Camera(f"{prefix}{i:03d}", width, height, K, R, t))
    return cams
