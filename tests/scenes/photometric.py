"""Synthetic photometric captures rendered in numpy (for tests, benchmarks and demos).

Geometry is traced exactly per pixel centre (spheres analytically; a height field over a
top-down orthographic view from its samples), shading follows the same radiometry as the
Cycles light dome (../shared/BLENDER-NOTES.md): a pixel is ``f(l, v) * E * max(0, n . l)``
with ``E`` the irradiance of the light (sun strength, or point power / (4 pi r^2)) and ``f``
the BRDF; a Lambertian surface of albedo ``rho`` has ``f = rho / pi``.

BRDFs (all reciprocal, ``f(l, v) = f(v, l)``):

- ``"lambert"``: ``rho / pi``.
- ``"blinn_phong"``: ``rho / pi + ks (m + 8) / (8 pi) (n . h)^m`` (normalised Blinn-Phong).
- ``"chrome"``: ``ks (m + 8) / (8 pi) (n . h)^m`` with a very high ``m``, a mirror-like
  sphere whose highlight is a small blob (a zero-angle sun on a perfect mirror would be
  invisible, in Cycles too).

Builders return an in-memory :class:`core.capture.Capture` with ground-truth normals, depth
and mask of the reference camera.
"""

import numba
import numpy as np

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.capture import Capture
from scanlab.core.photometric.helmholtz import pair_layout
from scanlab.core.photometric.calibration import sphere_gbuffer  # noqa: F401 - a scene's piece too
from scanlab.core.photometric.lights import POINT, LightArrays, dome_directions  # noqa: F401

# --- geometry ---------------------------------------------------------------------------


def bumps_height(x, y, bumps):
    """Height (metres) and its gradient of a sum of Gaussian bumps.

    Parameters
    ----------
    x, y : arrays of world coordinates (metres)
    bumps : (B, 4) float
        Rows ``(x0, y0, sigma, amplitude)``.

    Returns
    -------
    h, hx, hy : arrays like ``x``
    """
    h = np.zeros_like(x, dtype=np.float64)
    hx = np.zeros_like(h)
    hy = np.zeros_like(h)
    for x0, y0, s, a in np.asarray(bumps, np.float64):
        g = a * np.exp(-((x - x0) ** 2 + (y - y0) ** 2) / (2 * s * s))
        h += g
        hx += -g * (x - x0) / (s * s)
        hy += -g * (y - y0) / (s * s)
    return h, hx, hy


def heightfield_gbuffer(camera, bumps, extent):
    """A height field ``z = h(x, y)`` over ``|x|, |y| <= extent`` seen by a top-down
    orthographic camera (looking along world -Z).

    Returns depth (H, W), points (H, W, 3), normals (H, W, 3) as :func:`sphere_gbuffer`.
    """
    if camera.model != "orthographic" or camera.forward[2] > -0.999:
        raise ValueError("heightfield_gbuffer needs a top-down orthographic camera")
    o, d = camera.pixel_rays()
    x, y = o[:, 0], o[:, 1]
    h, hx, hy = bumps_height(x, y, bumps)
    inside = (np.abs(x) <= extent) & (np.abs(y) <= extent)
    p = np.stack([x, y, h], axis=1)
    n = np.stack([-hx, -hy, np.ones_like(h)], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # camera z of p: the ray o + t d, d = -Z per unit of camera z
    t = (o[:, 2] - h) / -d[:, 2]
    t[~inside] = np.inf
    p[~inside] = np.nan
    n[~inside] = np.nan
    shp = (camera.height, camera.width)
    return t.reshape(shp), p.reshape(shp + (3,)), n.reshape(shp + (3,))


def composite(*gbuffers):
    """Nearest surface of several g-buffers: (depth, points, normals, object index (-1 = none))."""
    depth = np.stack([g[0] for g in gbuffers])
    which = np.argmin(depth, axis=0)
    best = np.take_along_axis(depth, which[None], 0)[0]
    pts = np.stack([g[1] for g in gbuffers])
    nrm = np.stack([g[2] for g in gbuffers])
    sel = which[None, :, :, None]
    p = np.take_along_axis(pts, sel, 0)[0]
    n = np.take_along_axis(nrm, sel, 0)[0]
    obj = np.where(np.isfinite(best), which, -1)
    return best, p, n, obj


@numba.njit(cache=True, nogil=True, parallel=True)
def _march_shadows(H, valid, fx, fy, dirs, out):
    """Cast shadows on a top-down height grid H (h, w) (world z at pixel centres, world x
    along columns, world -y along rows, fx / fy pixels per metre) for sun directions dirs."""
    h, w = H.shape
    hmax = -1e30
    for i in range(h):
        for j in range(w):
            if valid[i, j] and H[i, j] > hmax:
                hmax = H[i, j]
    for k in range(dirs.shape[0]):
        lx, ly, lz = dirs[k, 0], dirs[k, 1], dirs[k, 2]
        dj = lx * fx
        di = -ly * fy
        sp = max(abs(dj), abs(di))
        if sp < 1e-12 or lz <= 0:
            continue
        dt = 0.5 / sp
        for i in numba.prange(h):
            for j in range(w):
                if not valid[i, j]:
                    continue
                z0 = H[i, j]
                t = 2.0 * dt
                while True:
                    fi = i + di * t
                    fj = j + dj * t
                    z = z0 + lz * t
                    if z > hmax or fi < 0 or fj < 0 or fi > h - 1 or fj > w - 1:
                        break
                    i0 = int(fi)
                    j0 = int(fj)
                    i1 = min(i0 + 1, h - 1)
                    j1 = min(j0 + 1, w - 1)
                    a = fi - i0
                    b = fj - j0
                    hz = ((1 - a) * ((1 - b) * H[i0, j0] + b * H[i0, j1]) +
                          a * ((1 - b) * H[i1, j0] + b * H[i1, j1]))
                    if hz > z + 1e-6:
                        out[k, i, j] = True
                        break
                    t += dt


def heightfield_shadows(camera, points, mask, lights):
    """(N, H, W) bool cast shadows of sun lights on a height field seen top-down."""
    H = np.where(mask, points[..., 2], -1e9)
    out = np.zeros((len(lights),) + mask.shape, bool)
    _march_shadows(H, mask, camera.K[0, 0], camera.K[1, 1],
                   np.ascontiguousarray(lights.direction), out)
    return out


# --- shading ----------------------------------------------------------------------------


def view_vectors(camera, points):
    """(H, W, 3) unit vectors from each surface point toward the camera."""
    if camera.model == "orthographic":
        return np.broadcast_to(-camera.forward, points.shape).copy()
    v = camera.center - points
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def shade(points, normals, mask, view, lights, albedo=0.8, brdf="lambert", ks=0.0,
          shininess=50.0, shadows=None):
    """Render one image per light.

    Parameters
    ----------
    points, normals, view : (H, W, 3) float
        World hit points, unit normals and unit vectors toward the camera.
    mask : (H, W) bool
    lights : LightArrays
    albedo : float or (H, W) float
        Diffuse albedo ``rho``.
    brdf : {"lambert", "blinn_phong", "chrome"}
    ks, shininess : float
        Specular weight and exponent ``m``.
    shadows : (N, H, W) bool, optional
        Cast shadows (True = the light is blocked).

    Returns
    -------
    images : (N, H, W) float32
    """
    n_l = len(lights)
    h, w = mask.shape
    out = np.zeros((n_l, h, w), np.float32)
    P = points[mask]
    Nn = normals[mask]
    V = view[mask]
    rho = albedo[mask] if np.ndim(albedo) == 2 else np.full(len(P), float(albedo))
    for k in range(n_l):
        if lights.kind[k] == POINT:
            d = lights.position[k] - P
            r2 = np.einsum("ij,ij->i", d, d)
            L = d / np.sqrt(r2)[:, None]
            E = lights.strength[k] / (4 * np.pi * r2)
        else:
            L = np.broadcast_to(lights.direction[k], P.shape)
            E = np.full(len(P), lights.strength[k])
        cos = np.maximum(np.einsum("ij,ij->i", Nn, L), 0)
        if brdf == "lambert":
            f = rho / np.pi
        elif brdf in ("blinn_phong", "chrome"):
            hv = L + V
            hv /= np.maximum(np.linalg.norm(hv, axis=1, keepdims=True), 1e-12)
            nh = np.maximum(np.einsum("ij,ij->i", Nn, hv), 0)
            spec = ks * (shininess + 8) / (8 * np.pi) * nh ** shininess
            f = spec if brdf == "chrome" else rho / np.pi + spec
        else:
            raise ValueError(f"unknown brdf {brdf!r}")
        val = f * E * cos
        if shadows is not None:
            val = np.where(shadows[k][mask], 0.0, val)
        out[k][mask] = val
    return out


def top_down_camera(size, half_width, name="cam", height=5.0, model="orthographic",
                    focal_px=None):
    """A camera above the origin looking down world -Z (image up = world +Y)."""
    R, t = look_at((0, 0, height), (0, 0, 0), up=(0, 1, 0))
    if model == "orthographic":
        f = (size / 2.0) / half_width
    else:
        f = focal_px if focal_px is not None else (size / 2.0) * height / half_width
    return Camera(name, size, size, intrinsics(size, size, f), R, t, model=model)


def add_noise(images, sigma, seed=0):
    """Images plus Gaussian noise of ``sigma`` times the stack's maximum, clipped at 0."""
    if sigma <= 0:
        return images
    rng = np.random.default_rng(seed)
    noisy = images + rng.normal(0, sigma * float(images.max()), images.shape)
    return np.maximum(noisy, 0).astype(np.float32)


def _capture(rig, cam, images, lights, depth, normals, mask, spheres=(), extra_masks=None,
             bounds=None, rig_params=None, truth_lights=None):
    arrays, frames = {}, []
    for k, img in enumerate(images):
        rel = f"images/{k:04d}_{cam.name}.exr"
        arrays[rel] = img
        frames.append({"camera": cam.name, "image": rel, "light": k})
    gt = {}
    for kind, a in (("depth", np.where(mask, depth, np.nan).astype(np.float32)),
                    ("normals", np.where(mask[..., None], normals, 0).astype(np.float32)),
                    ("mask", mask)):
        rel = f"ground_truth/{cam.name}_{kind}"
        arrays[rel] = a
        gt[kind] = rel
    rp = dict(rig_params or {})
    sph = []
    for s in spheres:
        s = dict(s)
        if extra_masks and s.get("kind") in extra_masks:
            rel = f"ground_truth/{cam.name}_sphere_{s['kind']}_mask"
            arrays[rel] = extra_masks[s["kind"]]
            s["mask"] = rel
        sph.append(s)
    if sph:
        rp["spheres"] = sph
    obj = {"name": "synthetic"}
    if bounds is not None:
        obj["bounds_min"] = [float(v) for v in bounds[0]]
        obj["bounds_max"] = [float(v) for v in bounds[1]]
    meta = {"source": "tests.scenes.photometric"}
    if truth_lights is not None:
        meta["true_lights"] = truth_lights.to_dicts()
    return Capture(rig, [cam], frames, lights=lights.to_dicts(), ground_truth={cam.name: gt},
                   object=obj, rig_params=rp, meta=meta, arrays=arrays)


def lambertian_sphere(size=128, n_lights=12, model="orthographic", light_type="sun",
                      albedo=0.7, radius=1.0, elevation=(25.0, 70.0), noise=0.0):
    """A Lambertian sphere of ``radius`` at the origin under ``n_lights`` lights (attached
    shadows only). Point lights sit at 6 radii from the centre, power set for E ~ 3 W/m^2."""
    cam = top_down_camera(size, 1.1 * radius, model=model, height=8.0 * radius)
    depth, pts, nrm = sphere_gbuffer(cam, (0, 0, 0), radius)
    mask = np.isfinite(depth)
    dirs = dome_directions(n_lights, *elevation, axis=(0, 0, 1))
    if light_type == "sun":
        lights = LightArrays.suns(dirs, 3.0)
    else:
        dist = 6.0 * radius
        lights = LightArrays.points(dirs * dist, 3.0 * 4 * np.pi * dist ** 2)
    imgs = add_noise(shade(pts, nrm, mask, view_vectors(cam, pts), lights, albedo), noise)
    return _capture("light_dome", cam, imgs, lights, depth, nrm, mask,
                    bounds=((-radius,) * 3, (radius,) * 3))


DEFAULT_BUMPS = np.array([
    [-0.45, 0.40, 0.16, 0.35], [0.35, 0.45, 0.12, 0.30], [0.40, -0.35, 0.18, 0.40],
    [-0.40, -0.45, 0.10, 0.22], [0.00, 0.00, 0.20, 0.30], [-0.05, 0.62, 0.08, 0.15],
    [0.70, 0.05, 0.09, 0.18], [-0.72, -0.02, 0.11, 0.20],
])


def bumpy_plane(size=128, n_lights=12, cast_shadows=True, albedo=0.6, brdf="lambert",
                ks=0.0, shininess=50.0, elevation=(20.0, 60.0), bumps=None,
                reference_sphere=False, seed=0, noise=0.0):
    """A plane with Gaussian bumps (self-shadowing when lit at low elevation) seen top-down
    by an orthographic camera, under ``n_lights`` suns.

    With ``reference_sphere`` the frame is widened and a sphere of the same material sits
    beside the height field (``rig_params["spheres"]`` kind ``"reference"``), as for
    example-based photometric stereo. ``albedo`` may vary (a mild texture, seeded).
    """
    bumps = DEFAULT_BUMPS if bumps is None else bumps
    extent = 1.0
    if reference_sphere:
        cam0 = top_down_camera(size, 1.0)
        f = cam0.K[0, 0]
        width = int(round(size * 1.75))
        K = intrinsics(width, size, f, cx=(size - 1) / 2.0, cy=(size - 1) / 2.0)
        cam = Camera("cam", width, size, K, cam0.R, cam0.t, model="orthographic")
        sc = np.array([1.72, 0.0, 0.0])
        sr = 0.7
        g1 = heightfield_gbuffer(cam, bumps, extent)
        g2 = sphere_gbuffer(cam, sc, sr)
        depth, pts, nrm, obj = composite(g1, g2)
    else:
        cam = top_down_camera(size, 1.0)
        depth, pts, nrm = heightfield_gbuffer(cam, bumps, extent)
        obj = np.where(np.isfinite(depth), 0, -1)
    mask = obj == 0
    lights = LightArrays.suns(dome_directions(n_lights, *elevation), 3.0)
    shadows = heightfield_shadows(cam, np.where(mask[..., None], pts, 0), mask, lights) \
        if cast_shadows else None
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    rho = albedo * (1 + 0.25 * np.sin(xx / 7.0 + rng.uniform(0, 6)) *
                    np.cos(yy / 9.0 + rng.uniform(0, 6)))
    geo = obj >= 0
    imgs = shade(pts, nrm, geo, view_vectors(cam, pts), lights, rho, brdf, ks, shininess,
                 None if shadows is None else shadows & mask[None])
    imgs = add_noise(imgs, noise, seed)
    spheres, masks = (), None
    if reference_sphere:
        spheres = ({"kind": "reference", "center": sc.tolist(), "radius": sr},)
        masks = {"reference": obj == 1}
    hmax = float(np.nanmax(np.where(mask, pts[..., 2], np.nan)))
    return _capture("light_dome", cam, imgs, lights, depth, nrm, mask, spheres, masks,
                    bounds=((-extent, -extent, 0.0), (extent, extent, hmax)))


def chrome_scene(size=256, n_lights=12, model="perspective", elevation=(20.0, 70.0),
                 shininess=500.0,
                 strengths=None, seed=1):
    """A chrome sphere and a diffuse reference sphere (albedo 0.8) beside a Lambertian
    sphere object, under ``n_lights`` suns of differing strengths, seen by a camera above.

    ``rig_params["spheres"]`` lists both reference spheres with their masks; the true lights
    are in ``meta["true_lights"]`` and the capture's ``lights`` are the same (a calibration
    test compares against them).
    """
    rng = np.random.default_rng(seed)
    cam = top_down_camera(size, 2.2, model=model, height=12.0)
    chrome_c, diff_c, obj_c = np.array([-1.3, 0.9, 0]), np.array([1.3, 0.9, 0]), \
        np.array([0.0, -0.9, 0])
    r_ref, r_obj = 0.6, 0.9
    depth, pts, nrm, obj = composite(sphere_gbuffer(cam, obj_c, r_obj),
                                     sphere_gbuffer(cam, chrome_c, r_ref),
                                     sphere_gbuffer(cam, diff_c, r_ref))
    dirs = dome_directions(n_lights, *elevation)
    E = rng.uniform(2.0, 4.0, n_lights) if strengths is None else np.asarray(strengths)
    lights = LightArrays.suns(dirs, E)
    view = view_vectors(cam, pts)
    geo = obj >= 0
    diffuse = shade(pts, nrm, geo & (obj != 1), view, lights, 0.8)
    chrome = shade(pts, nrm, obj == 1, view, lights, 0.0, "chrome", ks=1.0, shininess=shininess)
    imgs = diffuse + chrome
    spheres = ({"kind": "chrome", "center": chrome_c.tolist(), "radius": r_ref},
               {"kind": "diffuse", "center": diff_c.tolist(), "radius": r_ref, "albedo": 0.8})
    masks = {"chrome": obj == 1, "diffuse": obj == 2}
    return _capture("light_dome", cam, imgs, lights, depth, nrm, obj == 0, spheres, masks,
                    bounds=(obj_c - r_obj, obj_c + r_obj), truth_lights=lights)


# --- Helmholtz --------------------------------------------------------------------------


def texture_albedo(points, base=0.55, amp=0.35, freq=9.0):
    """A solid (3D) albedo texture, consistent across views."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return base + amp * np.sin(freq * x + 0.3) * np.sin(freq * 1.3 * y + 1.1) * \
        np.cos(freq * 0.7 * z + 0.4)


def helmholtz_scene(size=96, n_pairs=3, radius=1.0, distance=6.0, spread_deg=18.0,
                    ks=0.5, shininess=30.0, bumps=True):
    """Reciprocal pairs around a textured glossy (Blinn-Phong) bumpy sphere.

    ``2 * n_pairs`` perspective cameras sit on a cone of half-angle ``spread_deg`` around the
    +Z axis at ``distance`` from the origin, each with a radius-0 point light at its centre;
    pair ``p`` is cameras ``2p`` and ``2p + 1``; frame ``(camera a, light b)`` is camera
    ``a``'s image lit by the light at camera ``b``'s centre. The reference camera (the first
    in ``cameras``) looks straight down and has ground truth.
    """
    f = size / 2.0 / (1.25 * radius / distance)
    cams = []
    names = []
    R0, t0 = look_at((0, 0, distance), (0, 0, 0), up=(0, 1, 0))
    cams.append(Camera("ref", size, size, intrinsics(size, size, f), R0, t0))
    names.append("ref")
    n_cams = 2 * n_pairs
    for i in range(1, n_cams):
        az = 2 * np.pi * (i - 1) / (n_cams - 1)
        el = np.radians(90.0 - spread_deg)
        eye = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        R, t = look_at(eye, (0, 0, 0), up=(0, 1, 0))
        cams.append(Camera(f"c{i}", size, size, intrinsics(size, size, f), R, t))
        names.append(f"c{i}")
    # geometry: a sphere with shallow bumps, ray-marched per camera
    power = 4 * np.pi * (distance - radius) ** 2 * 3.0
    lights = LightArrays.points([c.center for c in cams], power)
    lights.names = [f"light_{n}" for n in names]
    pairs = pair_layout(n_cams)
    arrays, frames, gt = {}, [], {}
    gbuf = {}
    for ci, cam in enumerate(cams):
        gbuf[ci] = bumpy_sphere_gbuffer(cam, radius, bumps)
    for a, b in pairs:
        for cam_i, light_i in ((a, b), (b, a)):
            depth, pts, nrm = gbuf[cam_i]
            cam = cams[cam_i]
            m = np.isfinite(depth)
            rho = np.where(m, texture_albedo(np.where(m[..., None], pts, 0)), 0)
            img = shade(pts, nrm, m, view_vectors(cam, pts), lights.subset([light_i]), rho,
                        "blinn_phong", ks, shininess)[0]
            # visibility of the light (the surface is star-shaped: self-occlusion ignored
            # except the attached shadow, the camera cone is narrow)
            rel = f"images/{cam.name}_lit_by_{cams[light_i].name}.exr"
            arrays[rel] = img
            frames.append({"camera": cam.name, "image": rel, "light": light_i})
    depth, pts, nrm = gbuf[0]
    mask = np.isfinite(depth)
    for kind, arr in (("depth", np.where(mask, depth, np.nan).astype(np.float32)),
                      ("normals", np.where(mask[..., None], nrm, 0).astype(np.float32)),
                      ("mask", mask)):
        rel = f"ground_truth/ref_{kind}"
        arrays[rel] = arr
        gt[kind] = rel
    rb = radius * 1.12
    return Capture("helmholtz", cams, frames, lights=lights.to_dicts(),
                   ground_truth={"ref": gt},
                   object={"name": "bumpy_sphere", "bounds_min": [-rb] * 3,
                           "bounds_max": [rb] * 3},
                   rig_params={"pairs": [[names[a], names[b]] for a, b in pairs]},
                   meta={"source": "tests.scenes.photometric"}, arrays=arrays)


def _bumpy_radius(d, amp):
    """Radius of the bumpy sphere along unit directions d (..., 3)."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return 1.0 + amp * np.sin(3 * x + 0.5) * np.sin(3 * y + 0.2) * np.cos(2 * z)


def bumpy_sphere_gbuffer(camera, radius=1.0, bumps=True, amp=0.08):
    """Trace a star-shaped bumpy sphere ``r(d) = radius * (1 + amp * ...)`` (Newton on the
    ray parameter from the bounding sphere), normals from the finite-difference gradient of
    the implicit function ``|p| - r(p / |p|)``."""
    if not bumps:
        return sphere_gbuffer(camera, (0, 0, 0), radius)
    a = amp
    o, d = camera.pixel_rays()
    dl = d / np.linalg.norm(d, axis=1, keepdims=True)
    # start on the outer bounding sphere
    R_out = radius * (1 + a)
    b = np.einsum("ij,ij->i", dl, o)
    c = np.einsum("ij,ij->i", o, o) - R_out ** 2
    disc = b * b - c
    hit = disc > 0
    s = np.where(hit, -b - np.sqrt(np.maximum(disc, 0)), np.nan)

    def F(s):
        p = o + dl * s[:, None]
        rp = np.linalg.norm(p, axis=1)
        return rp - radius * _bumpy_radius(p / rp[:, None], a)

    # march inward in small steps to bracket the first crossing, then bisect
    step = radius * 0.01
    s_lo = s.copy()
    f_lo = F(np.where(hit, s_lo, 0))
    found = np.zeros(len(o), bool)
    s_hi = np.full(len(o), np.nan)
    for _ in range(int(2 * R_out / step) + 2):
        active = hit & ~found
        if not active.any():
            break
        s_n = s_lo + step
        f_n = F(np.where(active, s_n, 0))
        cross = active & (f_n < 0)
        s_hi[cross] = s_n[cross]
        found |= cross
        upd = active & ~cross
        s_lo[upd] = s_n[upd]
        f_lo[upd] = f_n[upd]
        exit_ = upd & (s_lo > -b + np.sqrt(np.maximum(disc, 0)))
        hit &= ~exit_
    lo, hi = s_lo.copy(), s_hi.copy()
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        fm = F(np.where(found, mid, 0))
        neg = fm < 0
        hi = np.where(found & neg, mid, hi)
        lo = np.where(found & ~neg, mid, lo)
    sh = 0.5 * (lo + hi)
    p = o + dl * np.where(found, sh, np.nan)[:, None]
    eps = 1e-5

    def G(p):
        rp = np.linalg.norm(p, axis=1)
        return rp - radius * _bumpy_radius(p / rp[:, None], a)

    grad = np.zeros_like(p)
    for k in range(3):
        e = np.zeros(3)
        e[k] = eps
        grad[:, k] = (G(p + e) - G(p - e)) / (2 * eps)
    n = grad / np.linalg.norm(grad, axis=1, keepdims=True)
    depth = (p - camera.center) @ camera.R[2]
    depth[~found] = np.inf
    shp = (camera.height, camera.width)
    return depth.reshape(shp), p.reshape(shp + (3,)), n.reshape(shp + (3,))
