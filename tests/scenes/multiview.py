"""Synthetic captures for tests and benchmarks: analytic ray casting, no Blender.

The scene is a textured sphere, optionally with a spherical pit cut into it (a concavity that
no silhouette shows, so the visual hull fills it and photo-consistency has to carve it). The
surface is Lambertian with a procedural colour texture that varies with 3D position (sums of
random 3D sinusoids per channel) under a fixed directional light, so every camera sees the
same colour at a surface point (photo-consistency holds exactly, up to pixel sampling).
"""

import math
from dataclasses import dataclass

import numpy as np

from scanlab.core.capture import Capture
from scanlab.core.multiview.layout import cameras_looking_at, ring_eyes


@dataclass
class SpherePit:
    """A sphere of ``radius`` at ``center`` minus a ball of ``pit_radius`` at ``pit_center``
    (no pit when ``pit_radius`` is 0). Units: metres."""

    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 1.0
    pit_center: tuple = (0.0, 0.0, 1.1)
    pit_radius: float = 0.0
    texture_seed: int = 1
    texture_frequency: float = 9.0

    def sdf(self, points):
        """(N,) signed distance bound (metres; negative inside) of world points (N, 3)."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        d = np.linalg.norm(p - np.asarray(self.center), axis=1) - self.radius
        if self.pit_radius > 0:
            d = np.maximum(d, self.pit_radius - np.linalg.norm(p - np.asarray(self.pit_center),
                                                               axis=1))
        return d

    def albedo(self, points):
        """(N, 3) float32 colour in [0.1, 0.9] as a function of 3D position."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        rng = np.random.default_rng(self.texture_seed)
        out = np.empty((len(p), 3), np.float32)
        for ch in range(3):
            s = np.zeros(len(p))
            for _ in range(6):
                dirn = rng.normal(size=3)
                dirn /= np.linalg.norm(dirn)
                f = self.texture_frequency * rng.uniform(0.6, 1.6)
                s += np.sin(p @ dirn * f + rng.uniform(0, 2 * np.pi))
            out[:, ch] = 0.5 + 0.4 * np.tanh(s / math.sqrt(3.0))
        return out

    def intersect(self, origins, directions):
        """First hit of rays ``origins + t directions`` (t > 0).

        Returns
        -------
        t : (N,) float64
            Ray parameter of the hit (inf for a miss).
        normals : (N, 3) float64
            Outward unit normals at the hits (0 for a miss).
        """
        o = np.asarray(origins, np.float64)
        d = np.asarray(directions, np.float64)
        hit1, a1, b1 = _sphere(o, d, np.asarray(self.center, float), self.radius)
        t = np.where(hit1 & (a1 > 0), a1, np.inf)
        from_pit = np.zeros(len(o), bool)
        if self.pit_radius > 0:
            hit2, a2, b2 = _sphere(o, d, np.asarray(self.pit_center, float), self.pit_radius)
            inside_pit = hit1 & hit2 & (a2 < a1) & (a1 < b2)
            through = inside_pit & (b2 < b1)
            t = np.where(inside_pit, np.where(through, b2, np.inf), t)
            from_pit = through
        p = o + d * np.where(np.isfinite(t), t, 0.0)[:, None]
        n = np.where(from_pit[:, None], np.asarray(self.pit_center) - p,
                     p - np.asarray(self.center))
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        n[~np.isfinite(t)] = 0.0
        return t, n

    def surface_samples(self, n=20000, seed=0):
        """(M, 3) points spread evenly over the true surface (about ``n`` of them)."""
        rng = np.random.default_rng(seed)
        a_out = 4 * np.pi * self.radius ** 2
        a_pit = 4 * np.pi * self.pit_radius ** 2
        per_area = n / (a_out + 0.5 * a_pit) if self.pit_radius > 0 else n / a_out

        def ball(c, r, m):
            v = rng.normal(size=(m, 3))
            return np.asarray(c) + r * v / np.linalg.norm(v, axis=1, keepdims=True)

        pts = ball(self.center, self.radius, int(per_area * a_out))
        if self.pit_radius > 0:
            pts = pts[np.linalg.norm(pts - np.asarray(self.pit_center), axis=1) >= self.pit_radius]
            q = ball(self.pit_center, self.pit_radius, int(per_area * a_pit))
            q = q[np.linalg.norm(q - np.asarray(self.center), axis=1) <= self.radius]
            pts = np.concatenate([pts, q])
        return pts


def _sphere(o, d, c, r):
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = np.einsum("ij,ij->i", oc, d)
    cc = np.einsum("ij,ij->i", oc, oc) - r * r
    disc = b * b - a * cc
    hit = disc > 0
    sq = np.sqrt(np.maximum(disc, 0.0))
    return hit, (-b - sq) / a, (-b + sq) / a


def _shade(scene, o, d, light, ambient, background):
    t, n = scene.intersect(o, d)
    hit = np.isfinite(t)
    img = np.full((len(t), 3), background, np.float32)
    p = o[hit] + d[hit] * t[hit, None]
    l = np.asarray(light, np.float64)
    l = l / np.linalg.norm(l)
    shade = ambient + (1.0 - ambient) * np.maximum(0.0, n[hit] @ l)
    img[hit] = scene.albedo(p) * shade[:, None].astype(np.float32)
    return img, t, hit


def render(scene, camera, light=(0.3, -0.4, 0.85), ambient=0.5, background=0.0, supersample=2):
    """Ray-cast one view.

    Parameters
    ----------
    supersample : int
        Rays per pixel along each axis, averaged (a camera integrates over its pixels: without
        it the texture aliases differently in every view). Depth and mask come from the ray
        through the pixel centre.

    Returns
    -------
    image : (H, W, 3) float32
        Linear radiance: albedo * (ambient + (1 - ambient) max(0, n . light)).
    depth : (H, W) float32
        Camera-z depth (metres), NaN on the background.
    mask : (H, W) bool
    """
    o, d = camera.pixel_rays()
    img, t, hit = _shade(scene, o, d, light, ambient, background)
    k = int(supersample)
    if k > 1:
        vv, uu = np.mgrid[0:camera.height, 0:camera.width]
        uv = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)
        img = np.zeros_like(img)
        offsets = (np.arange(k) + 0.5) / k - 0.5
        for dv in offsets:
            for du in offsets:
                so, sd = camera.pixel_rays(uv + (du, dv))
                img += _shade(scene, so, sd, light, ambient, background)[0]
        img /= k * k
    depth = np.where(hit, t, np.nan).astype(np.float32)
    hw = (camera.height, camera.width)
    return img.reshape(hw + (3,)), depth.reshape(hw), hit.reshape(hw)


def store_view(arrays, frames, ground_truth, camera_name, image, depth, mask):
    """Add one camera's rendering to the in-memory contents of a :class:`Capture`.

    Parameters
    ----------
    arrays : dict
        Capture-relative path -> array; gets ``images/<camera>.exr`` and the ground-truth
        depth and mask.
    frames : list of dict
        Gets one frame of ``camera_name``.
    ground_truth : dict
        Gets ``camera_name -> {"depth": path, "mask": path}``.
    camera_name : str
    image : (H, W, 3) float32
        Linear radiance.
    depth : (H, W) float32
        Camera-z depth (metres), NaN on the background.
    mask : (H, W) bool
        The object's pixels.
    """
    rel = f"images/{camera_name}.exr"
    depth_rel = f"ground_truth/{camera_name}_depth.pfm"
    mask_rel = f"ground_truth/{camera_name}_mask.png"
    arrays[rel] = image
    arrays[depth_rel] = depth
    arrays[mask_rel] = mask.astype(np.float32)
    frames.append({"camera": camera_name, "image": rel})
    ground_truth[camera_name] = {"depth": depth_rel, "mask": mask_rel}


def synthetic_capture(scene=None, rings=((24, 30.0),), width=160, height=120, distance=4.0,
                      focal_px=None, surface_samples=20000, rig="ring", **shading):
    """An in-memory :class:`Capture` of ``scene`` seen by rings of inward-looking cameras.

    Parameters
    ----------
    scene : SpherePit, optional
        Default: a unit sphere with a pit of radius 0.5 at (0, 0, 1.1) (a dish 0.29 deep).
    rings : sequence of (views, elevation_deg)
        One ring of ``views`` cameras per entry, alternate rings staggered by half a step.
    width, height : int
        Image size (pixels).
    distance : float
        Camera distance to the object centre (metres).
    focal_px : float, optional
        Focal length (pixels); default frames the sphere with a 15 % margin.
    surface_samples : int
        Number of true-surface samples stored as ground truth.
    **shading
        ``light``, ``ambient``, ``background`` of :func:`render`.

    Returns
    -------
    Capture
        Cameras, frames (``images/<cam>.exr``), ground-truth depth and mask per camera,
        object bounds and surface samples, all held in memory.
    """
    if scene is None:
        scene = SpherePit(pit_radius=0.5)
    if focal_px is None:
        half = math.asin(min(0.95, 1.15 * scene.radius / distance))
        focal_px = 0.5 * min(width, height) / math.tan(half)
    eyes = np.concatenate([ring_eyes(n, el, distance, scene.center,
                                     azimuth0_deg=(180.0 / n) * (i % 2))
                           for i, (n, el) in enumerate(rings)])
    cams = cameras_looking_at(eyes, scene.center, width, height, focal_px)
    arrays, frames, gt = {}, [], {}
    for cam in cams:
        store_view(arrays, frames, gt, cam.name, *render(scene, cam, **shading))
    surf = scene.surface_samples(surface_samples)
    arrays["ground_truth/surface.ply"] = surf
    obj = {"name": "sphere_pit" if scene.pit_radius > 0 else "sphere",
           "bounds_min": surf.min(axis=0).tolist(), "bounds_max": surf.max(axis=0).tolist(),
           "surface": "ground_truth/surface.ply"}
    return Capture(rig, cams, frames, ground_truth=gt, object=obj,
                   rig_params={"views": int(rings[0][0]), "elevation_deg": float(rings[0][1]),
                               "distance": float(distance)},
                   meta={"source": "tests.scenes.multiview"}, arrays=arrays)
