"""Lights of a photometric capture as arrays, and the image stack they lit.

A light in ``capture.json`` (``capture.lights[i]``, as ``addon/convert.py`` writes it) is::

    {"name": "sun_03", "type": "sun",   "direction": [x, y, z], "strength": 3.0, ...}
    {"name": "pt_03",  "type": "point", "position":  [x, y, z], "strength": 500.0, ...}

- ``direction`` (sun): world-frame unit vector *where the light shines* (the light's local
  -Z, from the light into the scene). The solvers use the opposite, the unit vector from the
  surface *toward* the light, ``l = -direction``; :class:`LightArrays` holds ``l``.
- ``position`` (point): world position of the light (metres).
- ``strength``: for a sun the irradiance on a surface facing it (W/m^2, Blender's sun
  Strength); for a point light the power (W, Blender's point Power), giving the irradiance
  ``strength / (4 pi r^2)`` at distance ``r``. Only ratios between lights matter for normals;
  the absolute scale only sets the albedo. Default 1. ``color`` is ignored (white lights).

A frame of a light-dome capture carries ``"light"``: the index of its light in
``capture.lights`` or the light's name. A frame with ``"ambient": true`` (every dome light
off) is the ambient image (world light, reflections of the surroundings); it is
subtracted from each light's image, as with a dark frame in a real dome.

With a Lambertian surface of albedo ``rho`` the pixel value is
``rho * E / pi * max(0, n . l)`` (../shared/BLENDER-NOTES.md), so a light is handed to the
solvers as its *scaled direction* ``s = E / pi * l``.
"""

import numpy as np

from ..errors import CaptureError, InputError

SUN, POINT = 0, 1


class LightArrays:
    """N lights as arrays (the form the numba kernels take).

    Attributes
    ----------
    kind : (N,) int8
        ``SUN`` (0) or ``POINT`` (1).
    direction : (N, 3) float64
        Unit direction from the scene toward a sun (world; the opposite of capture.json's
        ``direction``); zero for point lights.
    position : (N, 3) float64
        World position of a point light (metres); zero for suns.
    strength : (N,) float64
        Sun irradiance (W/m^2) or point power (W).
    names : list of str
    """

    def __init__(self, kind, direction, position, strength, names=None):
        self.kind = np.asarray(kind, dtype=np.int8)
        self.direction = np.asarray(direction, dtype=np.float64).reshape(-1, 3)
        self.position = np.asarray(position, dtype=np.float64).reshape(-1, 3)
        self.strength = np.asarray(strength, dtype=np.float64).reshape(-1)
        n = len(self.kind)
        if not (len(self.direction) == len(self.position) == len(self.strength) == n):
            raise InputError("lights: kind, direction, position and strength must have one "
                             "entry per light")
        self.names = list(names) if names is not None else [f"light_{i}" for i in range(n)]
        for what, a in (("direction", self.direction), ("position", self.position),
                        ("strength", self.strength)):
            if not np.all(np.isfinite(a)):
                raise InputError(f"lights: {what} contains NaN or inf")
        if np.any(self.strength <= 0):
            raise InputError("lights: every strength must be positive")

    def __len__(self):
        return len(self.kind)

    @property
    def all_sun(self):
        return bool(np.all(self.kind == SUN))

    @classmethod
    def suns(cls, directions, strengths=None):
        """Distant lights from (N, 3) directions toward the lights (normalised here)."""
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        norm = np.linalg.norm(d, axis=1)
        if np.any(~np.isfinite(norm)) or np.any(norm < 1e-12):
            raise InputError("lights: a sun direction is zero, NaN or inf")
        d = d / norm[:, None]
        s = np.ones(len(d)) if strengths is None else np.broadcast_to(
            np.asarray(strengths, dtype=np.float64), (len(d),))
        return cls(np.zeros(len(d), np.int8), d, np.zeros_like(d), s)

    @classmethod
    def points(cls, positions, strengths=None):
        """Point lights at (N, 3) world positions with powers ``strengths`` (W)."""
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        s = np.ones(len(p)) if strengths is None else np.broadcast_to(
            np.asarray(strengths, dtype=np.float64), (len(p),))
        return cls(np.ones(len(p), np.int8), np.zeros_like(p), p, s)

    @classmethod
    def from_dicts(cls, lights, where="lights"):
        """Parse the ``capture.json`` form (see the module docstring)."""
        kinds, dirs, poss, strengths, names = [], [], [], [], []
        for i, d in enumerate(lights):
            w = f"{where}[{i}]"
            if not isinstance(d, dict):
                raise CaptureError(f"{w} must be an object with type, direction/position, strength")
            typ = d.get("type", "sun")
            try:
                s = float(d.get("strength", 1.0))
            except (TypeError, ValueError):
                raise CaptureError(f"{w}.strength must be a number") from None
            if typ == "sun":
                v = _vec3(d.get("direction"), f"{w}.direction")
                n = np.linalg.norm(v)
                if n < 1e-12:
                    raise CaptureError(f"{w}.direction is the zero vector")
                # capture.json: where the light shines; here: toward the light
                kinds.append(SUN), dirs.append(-v / n), poss.append(np.zeros(3))
            elif typ == "point":
                kinds.append(POINT), dirs.append(np.zeros(3))
                poss.append(_vec3(d.get("position"), f"{w}.position"))
            else:
                raise CaptureError(f"{w}.type {typ!r} is not 'sun' or 'point' (photometric "
                                   "methods need distant suns or point lights)")
            strengths.append(s)
            names.append(str(d.get("name", f"light_{i}")))
        try:
            return cls(kinds, dirs, poss, strengths, names)
        except InputError as err:
            raise CaptureError(f"{where}: {err}") from None

    def to_dicts(self):
        """The ``capture.json`` form (sun ``direction`` = where the light shines)."""
        out = []
        for i in range(len(self)):
            if self.kind[i] == SUN:
                out.append({"name": self.names[i], "type": "sun",
                            "direction": (-self.direction[i]).tolist(),
                            "strength": float(self.strength[i])})
            else:
                out.append({"name": self.names[i], "type": "point",
                            "position": self.position[i].tolist(),
                            "strength": float(self.strength[i])})
        return out

    def subset(self, idx):
        idx = np.asarray(idx)
        return LightArrays(self.kind[idx], self.direction[idx], self.position[idx],
                           self.strength[idx], [self.names[i] for i in idx])

def _vec3(v, where):
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise CaptureError(f"{where} must be a list of 3 numbers") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise CaptureError(f"{where} must be a list of 3 finite numbers")
    return a


def check_lights(lights, center=None, what="lights"):
    """Raise :class:`InputError` unless there are >= 3 lights spanning 3 directions.

    Parameters
    ----------
    lights : LightArrays
    center : (3,) array, optional
        A point of the object (metres); point lights are judged by their direction from it
        (default: the world origin).
    """
    n = len(lights)
    if n < 3:
        raise InputError(f"{what}: photometric stereo needs at least 3 lights, got {n}")
    dirs = lights.direction.copy()
    pts = lights.kind == POINT
    if np.any(pts):
        c = np.zeros(3) if center is None else np.asarray(center, dtype=np.float64)
        d = lights.position[pts] - c
        dirs[pts] = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    sv = np.linalg.svd(dirs, compute_uv=False)
    if sv[2] < 1e-3 * sv[0]:
        raise InputError(f"{what}: the {n} light directions are coplanar (singular values "
                         f"{sv[0]:.3g}, {sv[1]:.3g}, {sv[2]:.3g}); photometric stereo needs "
                         "lights at different elevations, not all on one great circle")


def dome_stack(capture, camera=None, gray=True):
    """The images of ``camera`` and the light that lit each.

    Parameters
    ----------
    capture : Capture
        Frames carry ``"light"`` (index into ``capture.lights`` or the light's name).
    camera : str, optional
        Camera name (default: the reference camera, the first).
    gray : bool
        Convert colour images to luminance.

    Returns
    -------
    images : (N, H, W) or (N, H, W, 3) float32
    lights : LightArrays
        The lights of the N frames, in frame order.
    frame_ids : list of int
        Frames of the lights (an ``ambient`` frame, if any, has been subtracted).
    """
    cam = capture.camera(camera)
    all_lights = LightArrays.from_dicts(capture.lights, "capture.lights")
    names = {nm: i for i, nm in enumerate(all_lights.names)}
    idx, frames = [], []
    for fi in capture.frames_of(cam.name):
        key = capture.frames[fi].get("light")
        if key is None:
            continue
        if isinstance(key, str):
            if key not in names:
                raise CaptureError(f"frames[{fi}].light {key!r} names no light in capture.lights")
            key = names[key]
        if not isinstance(key, int) or isinstance(key, bool) or not 0 <= key < len(all_lights):
            raise CaptureError(f"frames[{fi}].light {key!r} is not a light index below "
                               f"{len(all_lights)} or a light name")
        idx.append(key)
        frames.append(fi)
    if len(frames) < 3:
        raise CaptureError(f"camera {cam.name!r} has {len(frames)} frame(s) with a 'light' key; "
                           "photometric stereo needs one image per light for at least 3 lights")
    imgs = [capture.image(fi, gray=gray) for fi in frames]
    ambient = [fi for fi in capture.frames_of(cam.name) if capture.frames[fi].get("ambient")]
    if ambient:
        amb = capture.image(ambient[0], gray=gray)
        if any(im.shape != amb.shape for im in imgs):
            raise InputError("the ambient image and the light-dome images differ in size")
        imgs = [np.maximum(im - amb, 0.0) for im in imgs]
    shapes = {im.shape for im in imgs}
    if len(shapes) != 1:
        raise InputError(f"the light-dome images have different sizes {sorted(shapes)}")
    stack = np.stack(imgs).astype(np.float32, copy=False)
    if not np.all(np.isfinite(stack)):
        raise InputError("the light-dome images contain NaN or inf pixels; re-render or "
                         "clean the images")
    return stack, all_lights.subset(idx), frames


def dome_directions(n=12, elevation_min=20.0, elevation_max=70.0, axis=(0, 0, 1)):
    """(n, 3) unit directions on a hemisphere around ``axis`` (the light dome's lights): rings of elevations between
    the bounds (degrees above the plane perpendicular to ``axis``), azimuths staggered."""
    axis = np.asarray(axis, np.float64)
    axis /= np.linalg.norm(axis)
    tmp = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(axis, tmp)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    rings = max(1, min(3, n // 4))
    elev = np.linspace(elevation_min, elevation_max, rings)
    counts = np.full(rings, n // rings)
    counts[: n - counts.sum()] += 1
    out = []
    for r, (el, c) in enumerate(zip(elev, counts)):
        az = (np.arange(c) + 0.5 * r) * 2 * np.pi / c
        el = np.radians(el)
        for a in az:
            out.append(np.cos(el) * (np.cos(a) * e1 + np.sin(a) * e2) + np.sin(el) * axis)
    return np.array(out)

