"""Analytic test objects for the surface family: oriented samples, depth maps and images
rendered in numpy (ray-sphere intersection), and dense ground-truth surface samples.

Used by the tests, the benchmark and the demo; every function is deterministic for its seed.
"""

import numpy as np

from scanlab.core.errors import InputError


def fibonacci_directions(n):
    """(n, 3) nearly uniform unit vectors (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _bumpy_radius(d, scale):
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return scale * (1.0 + 0.18 * x * y + 0.12 * np.sin(3.0 * x + 1.0) * z
                    + 0.08 * np.cos(4.0 * y) + 0.1 * z * z * x)


def bumpy_object(n, scale=0.5, center=(0.0, 0.0, 0.0)):
    """Samples of a closed, star-shaped, asymmetric object (no rotational symmetry).

    Parameters
    ----------
    n : int
        Number of samples (directions of a Fibonacci lattice).
    scale : float
        Mean radius (metres).

    Returns
    -------
    points, normals : (n, 3) float64
        Surface points and outward unit normals (world metres).
    """
    d = fibonacci_directions(n)
    pts = d * _bumpy_radius(d, scale)[:, None]
    # normals from the tangent plane of the radial map (finite differences on the sphere)
    a = np.cross(d, np.where(np.abs(d[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]]))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(d, a)
    eps = 1e-5

    def f(u):
        u = u / np.linalg.norm(u, axis=1, keepdims=True)
        return u * _bumpy_radius(u, scale)[:, None]

    ta = (f(d + eps * a) - f(d - eps * a))
    tb = (f(d + eps * b) - f(d - eps * b))
    nrm = np.cross(ta, tb)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[np.einsum("ij,ij->i", nrm, d) < 0] *= -1
    return pts + np.asarray(center, dtype=np.float64), nrm


def scan_of(points, normals, view_dir, min_cos=0.1):
    """Indices of the samples a scanner looking along ``-view_dir`` sees (facing it)."""
    v = np.asarray(view_dir, dtype=np.float64)
    v = v / np.linalg.norm(v)
    return np.flatnonzero(normals @ v > min_cos)


def sphere_points(n, radius=0.5, center=(0.0, 0.0, 0.0), noise=0.0, normal_noise_deg=0.0,
                  seed=0):
    """Noisy oriented samples of a sphere: (n, 3) points, (n, 3) unit normals (metres)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = d * radius + np.asarray(center, dtype=np.float64)
    return _noisy(pts, d, noise, normal_noise_deg, rng)


def torus_points(n, major=0.4, minor=0.15, center=(0.0, 0.0, 0.0), noise=0.0,
                 normal_noise_deg=0.0, seed=0):
    """Area-uniform noisy oriented samples of a torus around the z axis (metres)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0, 2 * np.pi, 4 * n)
    v = rng.uniform(0, 2 * np.pi, 4 * n)
    keep = rng.uniform(0, 1, 4 * n) < (major + minor * np.cos(v)) / (major + minor)
    u, v = u[keep][:n], v[keep][:n]
    if len(u) < n:
        raise InputError("torus_points: rejection sampling fell short")
    nrm = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
    ring = np.stack([major * np.cos(u), major * np.sin(u), np.zeros_like(u)], axis=1)
    pts = ring + minor * nrm + np.asarray(center, dtype=np.float64)
    return _noisy(pts, nrm, noise, normal_noise_deg, rng)


def _noisy(pts, nrm, noise, normal_noise_deg, rng):
    if noise > 0:
        pts = pts + rng.normal(scale=noise, size=pts.shape)
    if normal_noise_deg > 0:
        nrm = nrm + rng.normal(scale=np.radians(normal_noise_deg), size=nrm.shape)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, nrm


def _sphere_hit(camera, center, radius):
    o, d = camera.pixel_rays()
    c = np.asarray(center, dtype=np.float64)
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = 2.0 * np.einsum("ij,ij->i", d, oc)
    cc = np.einsum("ij,ij->i", oc, oc) - radius * radius
    disc = b * b - 4 * a * cc
    hit = disc > 0
    s = np.full(len(a), np.nan)
    s[hit] = (-b[hit] - np.sqrt(disc[hit])) / (2 * a[hit])
    hit &= s > 0
    s[~hit] = np.nan
    X = o + d * s[:, None]
    return s.reshape(camera.height, camera.width), X, hit.reshape(camera.height, camera.width)


def sphere_depth(camera, radius=0.5, center=(0.0, 0.0, 0.0)):
    """(H, W) float32 camera-z depth of a sphere seen by ``camera`` (NaN off the sphere)."""
    depth, _, _ = _sphere_hit(camera, center, radius)
    return depth.astype(np.float32)


def sphere_texture(X, center=(0.0, 0.0, 0.0)):
    """Smooth RGB albedo in [0.1, 0.9] of world points ``X`` (N, 3) on the test sphere."""
    p = np.asarray(X, dtype=np.float64) - np.asarray(center, dtype=np.float64)
    r = np.linalg.norm(p, axis=1, keepdims=True)
    u = p / np.maximum(r, 1e-12)
    c0 = 0.5 + 0.4 * np.sin(6.0 * u[:, 0]) * np.cos(5.0 * u[:, 1])
    c1 = 0.5 + 0.4 * np.cos(7.0 * u[:, 2] + 1.0)
    c2 = 0.5 + 0.4 * np.sin(4.0 * (u[:, 0] + u[:, 1] + u[:, 2]))
    return np.stack([c0, c1, c2], axis=1)


def render_textured_sphere(camera, radius=0.5, center=(0.0, 0.0, 0.0)):
    """An image of the textured sphere (albedo, no shading) and its object mask.

    Returns
    -------
    image : (H, W, 3) float32
        :func:`sphere_texture` at the visible surface point, 0 off the sphere.
    mask : (H, W) bool
    depth : (H, W) float32
    """
    depth, X, hit = _sphere_hit(camera, center, radius)
    img = np.zeros((camera.height * camera.width, 3))
    flat = hit.ravel()
    img[flat] = sphere_texture(X[flat], center)
    return (img.reshape(camera.height, camera.width, 3).astype(np.float32), hit,
            depth.astype(np.float32))


def box_depth(camera, half=(0.3, 0.3, 0.3), center=(0.0, 0.0, 0.0)):
    """(H, W) float32 camera-z depth of an axis-aligned box (slab method, NaN off the box)."""
    o, d = camera.pixel_rays()
    c = np.asarray(center, dtype=np.float64)
    h = np.asarray(half, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (c - h - o) / d
        t2 = (c + h - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmin > 0)
    s = np.where(hit, tmin, np.nan)
    return s.reshape(camera.height, camera.width).astype(np.float32)


def knot_points(n, scale=0.5, tube=0.12, center=(0.0, 0.0, 0.0), seed=0):
    """Oriented samples of a thin tube knotted on itself (a trefoil knot of varying girth).

    Parameters
    ----------
    n : int
        Number of samples.
    scale : float
        Size of the knot (metres; the centre line spans about ``6 * scale / 3``).
    tube : float
        Tube radius as a share of ``scale``.

    Returns
    -------
    points, normals : (n, 3) float64
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2 * np.pi, 4097)

    def curve(t):
        return np.stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t),
                         -np.sin(3 * t)], axis=1) * (scale / 3.0)

    c = curve(t)
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    u = rng.uniform(0.0, arc[-1], n)
    tu = np.interp(u, arc, t)
    x = curve(tu)
    tan = curve(tu + 1e-5) - curve(tu - 1e-5)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    ref = np.where(np.abs(tan[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(tan, ref)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(tan, a)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    nrm = np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b
    # the radius swells and thins along the knot so that none of the trefoil's rotational
    # symmetries (120 deg about z, 180 deg about y) maps the surface onto itself: a scan then
    # has one true pose. Slow variation, so the surface normal stays close to the radial one.
    radius = tube * scale * (1.0 + 0.3 * np.cos(tu) + 0.2 * np.sin(2.0 * tu))
    pts = x + radius[:, None] * nrm + np.asarray(center, dtype=np.float64)
    # the surface normal tilts against the tangent by the slope of the radius along the arc
    speed = np.linalg.norm(curve(tu + 1e-5) - curve(tu - 1e-5), axis=1) / 2e-5
    slope = tube * scale * (-0.3 * np.sin(tu) + 0.4 * np.cos(2.0 * tu)) / speed
    nrm = nrm - slope[:, None] * tan
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, nrm


def visible_scan(points, normals, view_dir, pixel, min_cos=0.15):
    """Indices of the samples an orthographic scanner looking along ``-view_dir`` sees: facing
    it and not hidden behind other samples (a z-buffer of ``pixel``-sized cells, metres)."""
    v = np.asarray(view_dir, dtype=np.float64)
    v = v / np.linalg.norm(v)
    ref = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(v, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(v, e1)
    facing = np.flatnonzero(normals @ v > min_cos)
    p = points[facing]
    cell = np.floor(np.stack([p @ e1, p @ e2], axis=1) / pixel).astype(np.int64)
    cell -= cell.min(axis=0)
    key = cell[:, 0] * (cell[:, 1].max() + 1) + cell[:, 1]
    height = p @ v  # toward the scanner
    top = np.full(key.max() + 1, -np.inf)
    np.maximum.at(top, key, height)
    return facing[height >= top[key] - 2.0 * pixel]


def partial_scans(points, normals, directions, pixel, noise=0.0, seed=0):
    """Partial scans of an oriented sample set from several directions, each resampled
    independently (a random half of the visible samples) with Gaussian noise.

    Returns
    -------
    list of (points, normals) in the world frame
    """
    rng = np.random.default_rng(seed)
    out = []
    for d in directions:
        idx = visible_scan(points, normals, d, pixel)
        idx = idx[rng.uniform(size=len(idx)) < 0.5]
        p = points[idx] + (rng.normal(scale=noise, size=(len(idx), 3)) if noise > 0 else 0.0)
        out.append((p, normals[idx].copy()))
    return out
