"""Synthetic structure-from-motion problems in numpy (tests and benchmarks, no rendering).

Points on a bumpy closed surface around the origin (a stand-in for a textured object), cameras
on an orbit (or turntable / hand-held path) looking at it, and the projections of the points
each camera sees (facing it and inside the image), with Gaussian pixel noise.
"""

from dataclasses import dataclass, field

import numpy as np

from scanlab.core.camera import intrinsics, look_at
from scanlab.core.errors import InputError


@dataclass
class SyntheticScene:
    """A synthetic SfM problem.

    Attributes
    ----------
    K : (3, 3) intrinsics shared by all cameras (pixels; for orthographic: pixels per metre).
    Rs : (F, 3, 3), ts : (F, 3)
        True world-to-camera poses.
    points : (N, 3)
        True points (metres).
    uv : (F, N, 2)
        Noisy observations in pixels, NaN where a point is not seen.
    width, height : int
    model : str
        ``"perspective"`` or ``"orthographic"``.
    diagonal : float
        Bounding-box diagonal of the points (metres).
    orbit_diameter : float
        Diameter of the camera path (metres).
    """

    K: np.ndarray
    Rs: np.ndarray
    ts: np.ndarray
    points: np.ndarray
    uv: np.ndarray
    width: int
    height: int
    model: str = "perspective"
    diagonal: float = 0.0
    orbit_diameter: float = 0.0
    extra: dict = field(default_factory=dict)


def object_points(n, radius=0.5, rng=None):
    """(n, 3) points and (n, 3) outward normals on a bumpy star-shaped surface (metres)."""
    rng = np.random.default_rng(rng)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    th = np.arctan2(d[:, 1], d[:, 0])
    ph = np.arccos(np.clip(d[:, 2], -1, 1))
    r = radius * (1.0 + 0.12 * np.sin(3 * th) * np.sin(2 * ph) + 0.05 * np.cos(5 * ph))
    pts = d * r[:, None] * np.array([1.0, 0.85, 1.2])
    return pts, d


def orbit_poses(frames, distance=3.0, elevation_deg=20.0, path="orbit", jitter=0.0,
                arc_deg=360.0, rng=None):
    """World-to-camera poses of ``frames`` cameras around the origin.

    Parameters
    ----------
    path : str
        ``"orbit"`` (circle at constant elevation), ``"turntable"`` (the same poses: the object
        turns instead, equivalent for the images) or ``"handheld"`` (elevation and distance
        wander, positions jitter by ``jitter`` times the distance).
    arc_deg : float
        Angle the path covers (degrees).

    Returns
    -------
    Rs : (F, 3, 3), ts : (F, 3)
    """
    rng = np.random.default_rng(rng)
    if path not in ("orbit", "turntable", "handheld"):
        raise InputError(f"path must be orbit, turntable or handheld, got {path!r}")
    az = np.radians(np.arange(frames) * arc_deg / frames)
    el = np.full(frames, np.radians(elevation_deg))
    dist = np.full(frames, float(distance))
    if path == "handheld":
        ph = rng.uniform(0, 2 * np.pi, 2)
        el = el + np.radians(8.0) * np.sin(2 * az + ph[0])
        dist = dist * (1 + 0.1 * np.sin(3 * az + ph[1]))
    eyes = np.stack([dist * np.cos(el) * np.cos(az), dist * np.cos(el) * np.sin(az),
                     dist * np.sin(el)], axis=1)
    targets = np.zeros_like(eyes)
    if jitter > 0 or path == "handheld":
        j = jitter if jitter > 0 else 0.02
        eyes = eyes + rng.normal(scale=j * distance, size=eyes.shape)
        targets = targets + rng.normal(scale=j * distance * 0.5, size=eyes.shape)
    Rs, ts = zip(*(look_at(e, c) for e, c in zip(eyes, targets)))
    return np.array(Rs), np.array(ts)


def orbit_scene(frames=60, points=1000, noise_px=0.5, width=640, height=480, focal_px=800.0,
                distance=3.0, elevation_deg=20.0, path="orbit", jitter=0.0,
                orthographic=False, min_cos=0.15, arc_deg=360.0, seed=0):
    """A synthetic orbit problem (see the module docstring).

    Parameters
    ----------
    frames, points : int
    noise_px : float
        Standard deviation of the Gaussian noise added to each image coordinate (pixels).
    focal_px : float
        Focal length (pixels); for ``orthographic`` the scale is chosen so the object fills the
        image as the perspective camera would (pixels per metre = focal / distance).
    min_cos : float
        A point is seen when its normal faces the camera by at least this cosine.

    Returns
    -------
    SyntheticScene
    """
    rng = np.random.default_rng(seed)
    X, nrm = object_points(points, rng=rng)
    Rs, ts = orbit_poses(frames, distance, elevation_deg, path, jitter, arc_deg, rng=rng)
    f = focal_px / distance if orthographic else focal_px
    K = intrinsics(width, height, f)
    Xc = np.einsum("fij,nj->fni", Rs, X) + ts[:, None, :]
    if orthographic:
        xy = Xc[..., :2]
        centers = -np.einsum("fji,fj->fi", Rs, ts)
        view = centers[:, None, :] - X[None]           # towards the camera (axis direction)
        view = np.broadcast_to(-Rs[:, 2][:, None, :], view.shape)
    else:
        xy = Xc[..., :2] / Xc[..., 2:3]
        centers = -np.einsum("fji,fj->fi", Rs, ts)
        view = centers[:, None, :] - X[None]
    uv = xy * K[0, 0] + K[:2, 2]
    cosv = np.einsum("fni,ni->fn", view, nrm) / np.linalg.norm(view, axis=2)
    seen = (cosv > min_cos) & (uv[..., 0] >= 0) & (uv[..., 0] <= width - 1) & \
        (uv[..., 1] >= 0) & (uv[..., 1] <= height - 1)
    if not orthographic:
        seen &= Xc[..., 2] > 0
    uv = uv + rng.normal(scale=noise_px, size=uv.shape)
    uv[~seen] = np.nan
    keep = seen.sum(0) >= 3                                # points seen in three views or more
    X, uv = X[keep], uv[:, keep]
    c = -np.einsum("fji,fj->fi", Rs, ts)
    diam = 2 * float(np.mean(np.linalg.norm(c[:, :2] - c[:, :2].mean(0), axis=1)))
    return SyntheticScene(K, Rs, ts, X, uv, width, height,
                          "orthographic" if orthographic else "perspective",
                          float(np.linalg.norm(X.max(0) - X.min(0))), diam)


def observations(uv):
    """Track matrix -> observation list.

    Parameters
    ----------
    uv : (F, N, 2) array, NaN where missing

    Returns
    -------
    cam_idx : (M,) int64, pt_idx : (M,) int64, obs : (M, 2) float64
        One row per finite observation, sorted by point.
    """
    uv = np.asarray(uv, dtype=np.float64)
    ok = np.all(np.isfinite(uv), axis=2)
    pt, cam = np.nonzero(ok.T)
    return cam.astype(np.int64), pt.astype(np.int64), uv[cam, pt]


def _value_noise(p, lattice, cell):
    """Trilinear value noise: random values on a periodic lattice (cell metres), at p (N, 3)."""
    n = lattice.shape[0]
    q = p / cell
    i0 = np.floor(q).astype(np.int64)
    fr = q - i0
    fr = fr * fr * (3 - 2 * fr)                       # smoothstep
    out = np.zeros(len(p))
    for dx in (0, 1):                                 # the 8 lattice corners (vectorized)
        for dy in (0, 1):
            for dz in (0, 1):
                w = (fr[:, 0] if dx else 1 - fr[:, 0]) * (fr[:, 1] if dy else 1 - fr[:, 1]) * \
                    (fr[:, 2] if dz else 1 - fr[:, 2])
                out += w * lattice[(i0[:, 0] + dx) % n, (i0[:, 1] + dy) % n, (i0[:, 2] + dz) % n]
    return out


def _texture(p, lattice, cell):
    """Albedo in [0.05, 0.95] at world points p (N, 3): two octaves of value noise."""
    v = _value_noise(p, lattice, cell) + 0.5 * _value_noise(p, lattice[::-1], cell / 2.3)
    return np.clip(0.5 + 0.9 * (v - 0.75), 0.05, 0.95)


def render_orbit_capture(frames=60, width=320, height=240, focal_px=520.0, distance=3.0,
                         radius=0.6, elevation_deg=20.0, path="orbit", orthographic=False,
                         known_intrinsics=True, noise=0.002, seed=0):
    """An in-memory ``orbit`` capture of a textured sphere, rendered by ray casting in numpy.

    The sphere (centre at the origin, ``radius`` metres) carries a smooth random albedo; so does
    the background, the inside of a room-sized sphere (``4 distance`` in radius) around both,
    is a faint large-scale pattern (KLT cannot follow fine texture far away across the large
    image motion of an orbit). Images are float32 gray (H, W) in [0, 1] with Gaussian noise of
    standard deviation ``noise``. The cameras hold the true poses.

    Returns
    -------
    core.capture.Capture
    """
    from scanlab.core.camera import Camera
    from scanlab.core.capture import Capture
    rng = np.random.default_rng(seed)
    lattice = rng.random((64, 64, 64))
    cell = radius / 6.0
    room = 4.0 * distance
    Rs, ts = orbit_poses(frames, distance, elevation_deg, path, rng=rng)
    f = focal_px / distance if orthographic else focal_px
    K = intrinsics(width, height, f)
    cams, frs, arrays = [], [], {}
    for i in range(frames):                           # loop over frames; pixels vectorized
        cam = Camera(f"frame{i:03d}", width, height, K, Rs[i], ts[i],
                     "orthographic" if orthographic else "perspective")
        o, d = cam.pixel_rays()
        dn = d / np.linalg.norm(d, axis=1, keepdims=True)
        b = np.sum(o * dn, axis=1)
        c = np.sum(o * o, axis=1) - radius ** 2
        disc = b * b - c
        hit = disc > 0
        s = -b - np.sqrt(np.where(hit, disc, 0.0))
        p = o + s[:, None] * dn
        bg = ~hit
        s_room = -b[bg] + np.sqrt(np.maximum(b[bg] ** 2 - np.sum(o[bg] ** 2, axis=1) +
                                             room ** 2, 0.0))
        img = np.empty(len(o))
        img[bg] = 0.3 + 0.1 * _texture(o[bg] + s_room[:, None] * dn[bg], lattice[:, ::-1],
                                       cell * room)
        img[hit] = _texture(p[hit], lattice, cell)
        img = img + rng.normal(scale=noise, size=img.shape)
        rel = f"images/{i:04d}_{cam.name}.exr"
        arrays[rel] = np.clip(img, 0, 1).reshape(height, width).astype(np.float32)
        cams.append(cam)
        frs.append({"camera": cam.name, "image": rel})
    obj = {"name": "textured_sphere", "bounds_min": [-radius] * 3, "bounds_max": [radius] * 3}
    return Capture("orbit", cams, frs, object=obj, arrays=arrays,
                   rig_params={"frames": frames, "path": path, "orthographic": orthographic,
                               "known_intrinsics": known_intrinsics,
                               "elevation_deg": elevation_deg},
                   meta={"source": "tests.scenes.sfm.render_orbit_capture"})
