"""Analytic scenes rendered in numpy for the tests of the active methods (no Blender).

A scene is spheres standing on a desk plane (z = 0), optionally in front of a back wall,
ray-cast exactly; each camera pixel is the mean of ``ss x ss`` sub-pixel rays (a box pixel
filter). The capture builders return in-memory :class:`core.capture.Capture` objects with the
same keys the Blender rigs write: projector / laser planes / lamp / reference planes, ground
truth depth and mask of the reference camera, the object bounds and true surface samples.
"""

from dataclasses import dataclass, field

import numpy as np

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.capture import Capture
from scanlab.core.active.geometry import plane_from_point_normal
from scanlab.core.active.patterns import pattern_image, random_sequence, structured_light_sequence

C_LIGHT = 299_792_458.0


@dataclass
class Scene:
    """Spheres (centre (3,), radius) and planes ((4,) with a name), with albedo per object.

    Object ids: spheres 0 .. S-1, then planes S .. S+P-1; -1 is background.
    """

    spheres: list
    planes: list = field(default_factory=list)
    albedo: list = field(default_factory=list)
    texture: float = 0.0  # amplitude of a checker texture on the spheres (0 = uniform)

    @property
    def n_objects(self):
        return len(self.spheres) + len(self.planes)


def sphere_on_desk(radius=0.1, back_wall=None, texture=0.0):
    """A sphere of ``radius`` (metres) standing on the desk z = 0 at the origin; a back wall
    ``y = back_wall`` when given."""
    planes = [("desk", np.array([0.0, 0.0, 1.0, 0.0]))]
    if back_wall is not None:
        planes.append(("back", np.array([0.0, -1.0, 0.0, float(back_wall)])))
    return Scene([(np.array([0.0, 0.0, radius]), radius)], planes,
                 albedo=[0.8] + [0.6] * len(planes), texture=texture)


def raycast(scene, origins, directions, objects=None):
    """Nearest hit of each ray.

    Returns
    -------
    t : (N,) float64 ray parameter (inf where nothing), points (N, 3), normals (N, 3),
    ids : (N,) int64 object id (-1 where nothing).
    """
    o = np.asarray(origins, np.float64)
    d = np.asarray(directions, np.float64)
    n = len(o)
    best = np.full(n, np.inf)
    ids = np.full(n, -1, np.int64)
    for i, (c, r) in enumerate(scene.spheres):
        if objects is not None and i not in objects:
            continue
        oc = o - c
        a = np.einsum("ij,ij->i", d, d)
        b = np.einsum("ij,ij->i", d, oc)
        cc = np.einsum("ij,ij->i", oc, oc) - r * r
        disc = b * b - a * cc
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t1 = (-b - sq) / a
        t2 = (-b + sq) / a
        t = np.where(t1 > 1e-9, t1, np.where(t2 > 1e-9, t2, np.inf))
        t = np.where(ok, t, np.inf)
        hit = t < best
        best[hit], ids[hit] = t[hit], i
    for j, (_, pl) in enumerate(scene.planes):
        k = len(scene.spheres) + j
        if objects is not None and k not in objects:
            continue
        den = d @ pl[:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(o @ pl[:3] + pl[3]) / den
        t = np.where((t > 1e-9) & np.isfinite(t), t, np.inf)
        hit = t < best
        best[hit], ids[hit] = t[hit], k
    pts = o + np.where(np.isfinite(best), best, 0.0)[:, None] * d
    nrm = np.zeros_like(pts)
    for i, (c, r) in enumerate(scene.spheres):
        m = ids == i
        nrm[m] = (pts[m] - c) / r
    for j, (_, pl) in enumerate(scene.planes):
        m = ids == len(scene.spheres) + j
        nrm[m] = pl[:3]
    pts[ids < 0] = np.nan
    return best, pts, nrm, ids


def unoccluded(scene, points, source):
    """(N,) bool: the segment from each point to ``source`` (3,) hits no object."""
    p = np.asarray(points, np.float64)
    d = np.asarray(source, np.float64) - p
    dist = np.linalg.norm(d, axis=1)
    t, _, _, _ = raycast(scene, p + 1e-7 * d, d)
    return ~(t < 1.0 - 1e-6) & np.isfinite(dist)


@dataclass
class View:
    """Sub-pixel ray hits of one camera: (H, W, S) grids of points, normals and ids."""

    camera: Camera
    ss: int
    points: np.ndarray
    normals: np.ndarray
    ids: np.ndarray

    def average(self, values):
        """(H, W[, C]) pixel means of per-sample ``values`` (H, W, S[, C])."""
        return values.mean(axis=2).astype(np.float32)


def view(scene, camera, ss=3):
    """Cast ``ss x ss`` rays per pixel of ``camera``."""
    H, W = camera.height, camera.width
    off = (np.arange(ss) + 0.5) / ss - 0.5
    oy, ox = np.meshgrid(off, off, indexing="ij")
    vv, uu = np.mgrid[0:H, 0:W]
    u = (uu[:, :, None] + ox.ravel()[None, None, :]).ravel()
    v = (vv[:, :, None] + oy.ravel()[None, None, :]).ravel()
    o, d = camera.pixel_rays(np.stack([u, v], axis=1))
    _, pts, nrm, ids = raycast(scene, o, d)
    S = ss * ss
    return View(camera, ss, pts.reshape(H, W, S, 3), nrm.reshape(H, W, S, 3),
                ids.reshape(H, W, S))


def albedo_of(scene, v):
    """(H, W, S) albedo of each sample (a checker on the spheres when ``scene.texture``)."""
    alb = np.zeros(v.ids.shape)
    for k in range(scene.n_objects):
        alb[v.ids == k] = scene.albedo[k] if k < len(scene.albedo) else 0.6
    if scene.texture:
        p = np.nan_to_num(v.points)
        chk = (np.floor(p[..., 0] / 0.02) + np.floor(p[..., 1] / 0.02) +
               np.floor(p[..., 2] / 0.02)) % 2
        sph = (v.ids >= 0) & (v.ids < len(scene.spheres))
        alb[sph] *= 1.0 - scene.texture * chk[sph]
    return alb


def irradiance(scene, v, source, power=1.0):
    """(H, W, S) cosine / r^2 irradiance from a point ``source``, zero where occluded."""
    P = v.points.reshape(-1, 3)
    N = v.normals.reshape(-1, 3)
    L = np.asarray(source, np.float64) - P
    r2 = np.einsum("ij,ij->i", L, L)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", N, L) / np.sqrt(r2)
        e = power * np.maximum(cos, 0.0) / r2
    hit = v.ids.reshape(-1) >= 0
    vis = np.zeros(len(P), bool)
    vis[hit] = unoccluded(scene, P[hit], source)
    e = np.where(hit & vis, np.nan_to_num(e), 0.0)
    return e.reshape(v.ids.shape)


def surface_samples(scene, n=200_000, seed=0):
    """(n, 3) points uniformly on the spheres (the scanned object)."""
    rng = np.random.default_rng(seed)
    out = []
    per = max(1, n // max(1, len(scene.spheres)))
    for c, r in scene.spheres:
        x = rng.normal(size=(per, 3))
        out.append(c + r * x / np.linalg.norm(x, axis=1, keepdims=True))
    return np.concatenate(out)


def sphere_distance(scene, points):
    """(N,) distance (metres) of points to the nearest sphere surface."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    d = np.full(len(P), np.inf)
    for c, r in scene.spheres:
        d = np.minimum(d, np.abs(np.linalg.norm(P - c, axis=1) - r))
    return d


def _object(scene):
    lo = np.min([c - r for c, r in scene.spheres], axis=0)
    hi = np.max([c + r for c, r in scene.spheres], axis=0)
    return lo, hi


def default_camera(name="camera", width=160, height=120, focal=220.0, eye=(0.0, -0.55, 0.35),
                   target=(0.0, 0.0, 0.09)):
    R, t = look_at(eye, target)
    return Camera(name, width, height, intrinsics(width, height, focal), R, t)


def _base_capture(rig, scene, cams, frames, arrays, extra_rig=None, projector=None,
                  lights=None, gt_views=()):
    lo, hi = _object(scene)
    arrays = dict(arrays)
    gt = {}
    for v in gt_views:
        name = v.camera.name
        ids = v.ids[:, :, (v.ss * v.ss) // 2]
        pts = v.points[:, :, (v.ss * v.ss) // 2]
        depth = v.camera.world_to_camera(pts.reshape(-1, 3))[:, 2].reshape(ids.shape)
        depth = np.where(ids >= 0, depth, np.nan).astype(np.float32)
        mask = (v.ids >= 0) & (v.ids < len(scene.spheres))
        mask = mask.all(axis=2)
        arrays[f"ground_truth/{name}_depth.pfm"] = depth
        arrays[f"ground_truth/{name}_mask.png"] = mask.astype(np.float32)
        gt[name] = {"depth": f"ground_truth/{name}_depth.pfm",
                    "mask": f"ground_truth/{name}_mask.png"}
    arrays["ground_truth/surface.ply"] = surface_samples(scene)
    rp = {"reference_planes": {name: pl.tolist() for name, pl in scene.planes}}
    rp.update(extra_rig or {})
    return Capture(rig, cams, frames, lights=lights, projector=projector, ground_truth=gt,
                   object={"name": "sphere", "bounds_min": lo.tolist(), "bounds_max": hi.tolist(),
                           "surface": "ground_truth/surface.ply"},
                   rig_params=rp, meta={"source": "synthetic"}, arrays=arrays)


def _noise(img, rng, sigma):
    if sigma > 0:
        img = img + rng.normal(0.0, sigma, img.shape).astype(np.float32)
    return img.astype(np.float32)


def _sample_pattern(img, uv, interpolation):
    """Pattern values at projector pixel coordinates uv (..., 2): closest or bilinear; 0
    outside the image."""
    h, w = img.shape
    u, v = uv[..., 0], uv[..., 1]
    inside = (u > -0.5) & (u < w - 0.5) & (v > -0.5) & (v < h - 0.5)
    u = np.nan_to_num(u)
    v = np.nan_to_num(v)
    if interpolation == "closest":
        iu = np.clip(np.floor(u + 0.5), 0, w - 1).astype(np.int64)
        iv = np.clip(np.floor(v + 0.5), 0, h - 1).astype(np.int64)
        val = img[iv, iu]
    else:
        u0 = np.clip(np.floor(u), 0, w - 1).astype(np.int64)
        v0 = np.clip(np.floor(v), 0, h - 1).astype(np.int64)
        u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
        fu = np.clip(u - u0, 0, 1)
        fv = np.clip(v - v0, 0, 1)
        val = ((1 - fu) * (1 - fv) * img[v0, u0] + fu * (1 - fv) * img[v0, u1] +
               (1 - fu) * fv * img[v1, u0] + fu * fv * img[v1, u1])
    return np.where(inside, val, 0.0)


def default_projector(width=256, height=192, eye=(0.18, -0.5, 0.3), target=(0.0, 0.0, 0.09),
                      focal=None):
    focal = focal or 1.6 * width
    R, t = look_at(eye, target)
    return Camera("projector", width, height, intrinsics(width, height, focal), R, t)


def _projected(scene, v, projector):
    """Projector pixel (H, W, S, 2) of each sample and its projector irradiance factor."""
    P = v.points.reshape(-1, 3)
    uv, z = projector.project(np.nan_to_num(P))
    e = irradiance(scene, v, projector.center, power=1.0)
    return uv.reshape(v.ids.shape + (2,)), e


def structured_light_capture(scene=None, camera=None, projector=None, axes=("x",),
                             phase_shifts=4, period=16.0, ss=3, noise=0.002, ambient=0.05,
                             gain=0.6, seed=0):
    """A structured-light capture: one camera, a pinhole projector, Gray code + phase shifts.

    Pixel value = albedo * (ambient + gain * E_projector * pattern), E normalised to 1 at the
    object centre; Gaussian noise of ``noise``.
    """
    scene = scene or sphere_on_desk()
    cam = camera or default_camera()
    proj = projector or default_projector()
    v = view(scene, cam, ss)
    alb = albedo_of(scene, v)
    uv, e = _projected(scene, v, proj)
    e = e * np.sum((proj.center - np.mean(_object(scene), axis=0)) ** 2)
    rng = np.random.default_rng(seed)
    frames, arrays = [], {}
    for i, keys in enumerate(structured_light_sequence(proj.width, proj.height, axes,
                                                       phase_shifts, period)):
        pat = pattern_image(keys, proj.width, proj.height)
        interp = "linear" if keys["pattern"] == "phase" else "closest"
        val = _sample_pattern(pat, uv, interp)
        img = v.average(alb * (ambient + gain * e * val))
        rel = f"images/{i:04d}_{cam.name}.exr"
        arrays[rel] = _noise(img, rng, noise)
        frames.append({"camera": cam.name, "image": rel, **keys})
    return _base_capture("structured_light", scene, [cam], frames, arrays,
                         projector=proj.to_dict(), gt_views=[v])


def spacetime_capture(scene=None, patterns=8, block=2, ss=3, noise=0.002, ambient=0.05,
                      gain=0.6, seed=0, baseline=0.12, width=120, height=90, focal=170.0,
                      interpolation="linear"):
    """Two parallel cameras and a projector between them showing ``patterns`` random images;
    the object is uniformly grey (no texture of its own)."""
    scene = scene or sphere_on_desk()
    target = np.array([0.0, 0.0, 0.09])
    eye = np.array([0.0, -0.55, 0.35])
    R, _ = look_at(eye, target)
    right = R[0]
    cams = []
    for name, side in (("left", -0.5), ("right", 0.5)):
        c = eye + side * baseline * right
        K = intrinsics(width, height, focal)
        cams.append(Camera(name, width, height, K, R, -R @ c))
    proj = default_projector(width=160, height=120, eye=tuple(eye + np.array([0, 0, 0.04])),
                             target=tuple(target), focal=1.2 * 160)
    rng = np.random.default_rng(seed)
    views = [view(scene, c, ss) for c in cams]
    norm = np.sum((proj.center - target) ** 2)
    frames, arrays = [], {}
    seq = random_sequence(patterns, block=block, seed=seed)
    lit = []
    for v in views:
        uv, e = _projected(scene, v, proj)
        lit.append((albedo_of(scene, v), uv, e * norm))
    for t, keys in enumerate(seq):
        pat = pattern_image(keys, proj.width, proj.height)
        for v, (alb, uv, e) in zip(views, lit):
            img = v.average(alb * (ambient + gain * e * _sample_pattern(pat, uv, interpolation)))
            rel = f"images/{t:04d}_{v.camera.name}.exr"
            arrays[rel] = _noise(img, rng, noise)
            frames.append({"camera": v.camera.name, "image": rel, **keys})
    return _base_capture("spacetime", scene, cams, frames, arrays, projector=proj.to_dict(),
                         gt_views=[views[0]])


def laser_planes(origin, steps, angle_range_deg=(-20.0, 20.0), axis=(0.0, 0.0, 1.0),
                 base_normal=(1.0, 0.0, 0.0), mode="rotate", travel=0.0):
    """Sheet planes of a sweep: rotations of ``base_normal`` about ``axis`` through ``origin``
    (mode rotate), or the base plane translated by up to ``travel`` metres along its normal.

    Returns
    -------
    list of (4,) planes and list of (3,) laser origins.
    """
    origin = np.asarray(origin, np.float64)
    n0 = np.asarray(base_normal, np.float64)
    n0 /= np.linalg.norm(n0)
    k = np.asarray(axis, np.float64)
    k /= np.linalg.norm(k)
    planes, origins = [], []
    for i in range(steps):
        f = i / max(1, steps - 1)
        if mode == "rotate":
            a = np.radians(angle_range_deg[0] + f * (angle_range_deg[1] - angle_range_deg[0]))
            n = n0 * np.cos(a) + np.cross(k, n0) * np.sin(a) + k * (k @ n0) * (1 - np.cos(a))
            o = origin
        else:
            n = n0
            o = origin + (f - 0.5) * travel * n0
        planes.append(plane_from_point_normal(o, n))
        origins.append(o)
    return planes, origins


def laser_capture(scene=None, camera=None, steps=40, origin=(0.25, -0.45, 0.3),
                  sheet_sigma_deg=0.2, ss=4, noise=0.002, ambient=0.08, peak=1.5, seed=0,
                  angle_range_deg=(-14.0, 14.0)):
    """A laser-sheet sweep: a point laser at ``origin`` whose thin Gaussian sheet rotates about
    the vertical through it; one camera. Frame keys: ``plane`` (4,), ``laser_origin``, ``step``."""
    scene = scene or sphere_on_desk(back_wall=0.15)
    cam = camera or default_camera()
    origin = np.asarray(origin, np.float64)
    aim = np.array([0.0, 0.0, 0.09]) - origin
    aim[2] = 0.0
    aim /= np.linalg.norm(aim)
    base_n = np.cross([0.0, 0.0, 1.0], aim)
    planes, origins = laser_planes(origin, steps, angle_range_deg, (0, 0, 1), base_n)
    v = view(scene, cam, ss)
    alb = albedo_of(scene, v)
    e = irradiance(scene, v, origin)
    e = e * np.sum((origin - np.array([0, 0, 0.09])) ** 2)
    P = np.nan_to_num(v.points)
    rng = np.random.default_rng(seed)
    base = alb * ambient
    frames, arrays = [], {}
    sig = np.radians(sheet_sigma_deg)
    for i, (pl, o) in enumerate(zip(planes, origins)):
        dist = P @ pl[:3] + pl[3]
        r = np.linalg.norm(P - o, axis=-1)
        ang = dist / np.maximum(r, 1e-9)
        sheet = np.exp(-0.5 * (ang / sig) ** 2)
        img = v.average(base + alb * peak * e * sheet)
        rel = f"images/{i:04d}_{cam.name}.exr"
        arrays[rel] = _noise(img, rng, noise)
        frames.append({"camera": cam.name, "image": rel, "step": i, "plane": pl.tolist(),
                       "laser_origin": o.tolist()})
    return _base_capture("laser_sheet", scene, [cam], frames, arrays, gt_views=[v],
                         lights=[{"name": "laser", "type": "point", "position": origin.tolist()}])


def shadow_capture(scene=None, camera=None, steps=100, lamp=(-0.45, -0.1, 0.5),
                   stick_height=0.3, stick_width=0.03, sweep=(-0.4, 0.1), penumbra=0.02,
                   ss=4, noise=0.002, ambient=0.12, seed=0, texture=0.0):
    """Bouguet-Perona shadow scanning: a lamp, a horizontal stick (along y, at
    ``stick_height``, ``stick_width`` wide) moving along x through ``sweep``, its shadow
    sweeping the sphere, the desk and the back wall. The shadow edges are linear ramps
    ``penumbra`` radians wide (seen from the lamp), as a lamp of small radius gives. Frame keys
    ``step`` and ``stick_x`` (ground truth only)."""
    scene = scene or sphere_on_desk(back_wall=0.2, texture=texture)
    if texture:
        scene.texture = texture
    cam = camera or default_camera(eye=(0.0, -0.6, 0.42), target=(0.0, 0.02, 0.07))
    lamp = np.asarray(lamp, np.float64)
    v = view(scene, cam, ss)
    alb = albedo_of(scene, v)
    e = irradiance(scene, v, lamp) * np.sum((lamp - np.array([0, 0, 0.1])) ** 2)
    P = np.nan_to_num(v.points)
    r = np.linalg.norm(P - lamp, axis=-1)
    below = (lamp[2] - P[..., 2]) > (lamp[2] - stick_height)
    rng = np.random.default_rng(seed)
    frames, arrays = [], {}
    for i in range(steps):
        x = sweep[0] + (sweep[1] - sweep[0]) * i / max(1, steps - 1)
        inside = np.ones(P.shape[:-1])
        for edge, other in ((x - stick_width / 2, x + stick_width / 2),
                            (x + stick_width / 2, x - stick_width / 2)):
            a = np.array([edge, 0.0, stick_height])
            n = np.cross([0.0, 1.0, 0.0], a - lamp)
            n /= np.linalg.norm(n)
            inward = np.sign(n @ (np.array([other, 0.0, stick_height]) - lamp))
            ang = inward * (P @ n - n @ lamp) / np.maximum(r, 1e-9)
            inside *= np.clip(0.5 + ang / penumbra, 0.0, 1.0)
        shadow = inside * below
        img = v.average(alb * (ambient + e * (1.0 - shadow)))
        rel = f"images/{i:04d}_{cam.name}.exr"
        arrays[rel] = _noise(img, rng, noise)
        frames.append({"camera": cam.name, "image": rel, "step": i, "stick_x": float(x)})
    return _base_capture("shadow", scene, [cam], frames, arrays, gt_views=[v],
                         lights=[{"name": "lamp", "type": "point", "position": lamp.tolist(),
                                  "radius": 0.0}])


def tof_capture(scene=None, camera=None, ss=2, ambient=0.02, seed=0):
    """A time-of-flight capture: one camera with a co-located emitter; the amplitude image and
    the ground-truth depth (the method's true range)."""
    scene = scene or sphere_on_desk()
    cam = camera or default_camera()
    v = view(scene, cam, ss)
    alb = albedo_of(scene, v)
    e = irradiance(scene, v, cam.center) * np.sum((cam.center - np.array([0, 0, 0.1])) ** 2)
    img = v.average(alb * (ambient + e))
    rel = f"images/0000_{cam.name}.exr"
    return _base_capture("tof", scene, [cam], [{"camera": cam.name, "image": rel}], {rel: img},
                         gt_views=[v], lights=[{"name": "emitter", "type": "point",
                                                "position": cam.center.tolist()}])
