"""Synthetic captures of a stereo array (N parallel cameras on a line), ray cast in numpy.

The scene of the multi-baseline tests is a ball in front of a back wall, both painted with a
repetitive texture (stripes along world x whose period is a few pixels, plus a weak aperiodic
texture), the case where a single baseline's SSD has several minima and the sum over baselines
(SSSD) has one (Okutomi and Kanade, 1993). Rendering reuses :func:`.multiview.render`.
"""

from dataclasses import dataclass

import numpy as np

from scanlab.core.camera import Camera, intrinsics
from scanlab.core.capture import Capture
from scanlab.core.errors import InputError
from .multiview import SpherePit, _sphere, render, store_view

#: World-to-camera rotation of a camera looking along world +Y with +Z up (OpenCV axes).
FORWARD_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass
class StripedScene:
    """A ball of ``radius`` at ``center`` in front of a wall ``y = wall_y`` (facing -Y), both
    with albedo ``0.5 + stripes * sin(2 pi x / period) + texture * (aperiodic noise)``.
    Units: metres."""

    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 0.5
    wall_y: float = 0.9
    wall_half: float = 3.0
    period: float = 0.08
    stripes: float = 0.3
    texture: float = 0.08
    texture_seed: int = 3

    def albedo(self, points):
        """(N, 3) float32 colour of world points (N, 3)."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        noise = SpherePit(texture_seed=self.texture_seed, texture_frequency=23.0).albedo(p)
        a = 0.5 + self.stripes * np.sin(2 * np.pi * p[:, 0] / self.period)
        return np.clip(a[:, None] + self.texture * (noise - 0.5) / 0.4, 0.02, 1.0).astype(
            np.float32)

    def intersect(self, origins, directions):
        """First hit ``t`` (N,) (inf for a miss) and outward normals (N, 3) of rays."""
        o = np.asarray(origins, np.float64)
        d = np.asarray(directions, np.float64)
        hit, a, _ = _sphere(o, d, np.asarray(self.center, float), self.radius)
        t = np.where(hit & (a > 0), a, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            tw = (self.wall_y - o[:, 1]) / d[:, 1]
        pw = o + d * np.where(np.isfinite(tw), tw, 0.0)[:, None]
        on_wall = (np.isfinite(tw) & (tw > 0)
                   & (np.abs(pw[:, 0] - self.center[0]) <= self.wall_half)
                   & (np.abs(pw[:, 2] - self.center[2]) <= self.wall_half))
        wall_first = on_wall & (tw < t)
        t = np.where(wall_first, tw, t)
        p = o + d * np.where(np.isfinite(t), t, 0.0)[:, None]
        n = p - np.asarray(self.center, float)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        n[wall_first] = (0.0, -1.0, 0.0)
        n[~np.isfinite(t)] = 0.0
        return t, n

    def surface_samples(self, n=20000, seed=0):
        """(M, 3) points on the ball and on the wall patch within 1.5 radii of the ball."""
        rng = np.random.default_rng(seed)
        v = rng.normal(size=(n // 2, 3))
        ball = np.asarray(self.center) + self.radius * v / np.linalg.norm(v, axis=1,
                                                                           keepdims=True)
        w = rng.uniform(-1.5, 1.5, size=(n // 2, 2)) * self.radius
        wall = np.stack([self.center[0] + w[:, 0], np.full(len(w), self.wall_y),
                         self.center[2] + w[:, 1]], axis=1)
        return np.concatenate([ball, wall])


def array_cameras(n, baseline, distance, width, height, focal_px, center=(0.0, 0.0, 0.0),
                  prefix="cam_"):
    """``n`` parallel cameras looking along world +Y at ``center`` from ``distance`` in front,
    the first (the reference) leftmost, each next one ``baseline`` metres to its right."""
    if int(n) < 2:
        raise InputError(f"a stereo array needs at least 2 cameras, got {n}")
    K = intrinsics(width, height, focal_px)
    c = np.asarray(center, np.float64)
    cams = []
    for i in range(int(n)):
        eye = c + np.array([i * baseline, -distance, 0.0])
        cams.append(Camera(f"{prefix}{i:02d}", width, height, K, FORWARD_Y.copy(),
                           -FORWARD_Y @ eye))
    return cams


def array_capture(scene=None, n=5, baseline=0.12, distance=3.0, width=160, height=120,
                  focal_px=None, surface_samples=20000, ambient=0.6, noise=0.0, seed=0,
                  rig="stereo_array"):
    """An in-memory :class:`Capture` of ``scene`` seen by a stereo array.

    Parameters
    ----------
    scene : StripedScene, optional
    n : int
        Cameras; ``cam_00`` (leftmost) is the reference, ground truth for every camera.
    baseline : float
        Distance between neighbouring cameras (metres).
    distance : float
        Distance of the camera line in front of the ball's centre (metres).
    width, height : int
        Image size (pixels).
    focal_px : float, optional
        Default: the ball's diameter spans 60 % of the image height.
    noise : float
        Standard deviation of Gaussian image noise added to every image (linear radiance).
    seed : int
        Seed of the noise.

    Returns
    -------
    Capture
        Rig ``stereo_array``; frames ``images/<cam>.exr``; ground-truth depth and mask (the
        ball) per camera; object bounds and surface samples of the ball and the wall patch.
    """
    scene = scene or StripedScene()
    if focal_px is None:
        focal_px = 0.3 * height * distance / scene.radius
    cams = array_cameras(n, baseline, distance, width, height, focal_px, scene.center)
    arrays, frames, gt = {}, [], {}
    ball = SpherePit(center=scene.center, radius=scene.radius)
    rng = np.random.default_rng(seed)
    for cam in cams:
        img, depth, _ = render(scene, cam, ambient=ambient)
        if noise > 0:
            img = (img + rng.normal(0.0, noise, img.shape)).astype(np.float32)
        # the object is the ball; the wall is scenery
        _, dz, _ = render(ball, cam, ambient=ambient)
        mask = np.isfinite(dz) & (np.abs(dz - depth) < 1e-6)
        store_view(arrays, frames, gt, cam.name, img, depth, mask)
    surf = scene.surface_samples(surface_samples)
    arrays["ground_truth/surface.ply"] = surf
    r = scene.radius
    lo = np.asarray(scene.center) - r
    hi = np.asarray(scene.center) + r
    obj = {"name": "striped_ball", "bounds_min": lo.tolist(), "bounds_max": hi.tolist(),
           "surface": "ground_truth/surface.ply"}
    return Capture(rig, cams, frames, ground_truth=gt, object=obj,
                   rig_params={"cameras": int(n), "baseline": float(baseline),
                               "distance": float(distance)},
                   meta={"source": "tests.scenes.stereo_array"}, arrays=arrays)


def pixel_period(scene, camera, depth):
    """Stripe period in pixels of ``camera`` at ``depth`` metres (for choosing baselines)."""
    return float(camera.K[0, 0] * scene.period / depth)


__all__ = ["StripedScene", "array_cameras", "array_capture", "pixel_period"]
