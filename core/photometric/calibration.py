"""Light calibration from a chrome sphere (directions) and a diffuse sphere (intensities).

The sphere's outline is fitted from its mask: the sub-pixel edge points (midpoints between
inside and outside 4-neighbours) are lifted to camera rays ``r = K^-1 (u, v, 1)``.

- Perspective: the outline is the cone of rays tangent to the sphere, ``r_hat . c = cos a``
  for its axis ``c`` and half-angle ``a``; ``r_hat . (c / cos a) = 1`` is linear, solved in
  least squares. The normal at a pixel follows from intersecting its ray with the unit-distance
  sphere of radius ``sin a`` (scale does not matter).
- Orthographic: a circle (Kasa fit) in metric image coordinates ``(x, y) = K^-1 (u, v)``.

The highlight of each image is the brightness-weighted centroid of the sphere pixels above
half the maximum; the light direction is the mirror reflection of the viewing vector ``v``
(toward the camera) about the sphere normal ``n`` there: ``l = 2 (n . v) n - v``.
Intensities: on a diffuse sphere of albedo ``rho`` the pixel is ``rho E / pi (n . l)``, so
``E = pi sum(I (n . l)) / (rho sum((n . l)^2))`` over its lit pixels.

Spheres are listed in ``capture.rig_params["spheres"]``: ``{"kind": "chrome" | "diffuse" |
"reference", "center": [x, y, z], "radius": r, "mask": "<relative path>", "albedo": 0.8}``.
A sphere without a ``mask`` file gets the mask of its projection (from centre and radius).
"""

from dataclasses import dataclass

import numpy as np

from ..errors import CaptureError, InputError
from .lights import LightArrays


def edge_points(mask):
    """(K, 2) sub-pixel outline points (u, v) of a binary region: midpoints of every
    inside / outside pair of 4-neighbours."""
    m = np.asarray(mask, bool)
    pts = []
    dx = m[:, :-1] != m[:, 1:]
    vy, ux = np.nonzero(dx)
    pts.append(np.stack([ux + 0.5, vy], axis=1))
    dy = m[:-1, :] != m[1:, :]
    vy, ux = np.nonzero(dy)
    pts.append(np.stack([ux, vy + 0.5], axis=1))
    return np.concatenate(pts).astype(np.float64)


@dataclass
class SphereImage:
    """A sphere's image in one camera.

    Attributes
    ----------
    camera : Camera
    axis : (3,) float64
        Perspective: unit camera-frame direction to the centre. Orthographic: the centre
        ``(x0, y0, 0)`` in metric image coordinates.
    size : float
        Perspective: ``sin`` of the angular radius. Orthographic: radius (metres).
    mask : (H, W) bool
        The sphere's pixels.
    """

    camera: object
    axis: np.ndarray
    size: float
    mask: np.ndarray

    def normals(self, uv):
        """World unit normals and unit view vectors (toward the camera) at pixels ``uv``.

        Parameters
        ----------
        uv : (K, 2) float
            Pixel coordinates inside the outline.

        Returns
        -------
        n, v : (K, 3) float64
            World frame; NaN for pixels outside the outline.
        """
        cam = self.camera
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        r = np.hstack([uv, np.ones((len(uv), 1))]) @ np.linalg.inv(cam.K).T
        if cam.model == "orthographic":
            x = (r[:, 0] - self.axis[0]) / self.size
            y = (r[:, 1] - self.axis[1]) / self.size
            with np.errstate(invalid="ignore"):
                z = -np.sqrt(1 - x * x - y * y)
            n_c = np.stack([x, y, z], axis=1)
            v_c = np.broadcast_to([0.0, 0.0, -1.0], n_c.shape)
        else:
            rh = r / np.linalg.norm(r, axis=1, keepdims=True)
            rc = rh @ self.axis
            cos2 = 1 - self.size ** 2
            with np.errstate(invalid="ignore"):
                t = rc - np.sqrt(rc * rc - cos2)
            p = rh * t[:, None]
            n_c = (p - self.axis) / self.size
            v_c = -rh
        R = cam.R
        return n_c @ R, v_c @ R

    def pixel_normals(self):
        """(M, 2) uv of the sphere's pixels and their (M, 3) world normals and view vectors."""
        vv, uu = np.nonzero(self.mask)
        uv = np.stack([uu, vv], axis=1).astype(np.float64)
        n, v = self.normals(uv)
        return uv, n, v


def fit_sphere(mask, camera):
    """Fit a sphere's outline in ``camera`` from its (H, W) bool ``mask``.

    Returns
    -------
    SphereImage
    """
    mask = np.asarray(mask, bool)
    if mask.shape != (camera.height, camera.width):
        raise InputError(f"sphere mask of shape {mask.shape} does not match camera "
                         f"{camera.name!r} ({camera.height}x{camera.width})")
    if mask.sum() < 20:
        raise InputError(f"the sphere covers {int(mask.sum())} pixels; it needs at least 20 "
                         "(move it into view or raise the resolution)")
    # drop outline points on the image border (a clipped sphere)
    uv = edge_points(mask)
    inside = (uv[:, 0] > 0.5) & (uv[:, 1] > 0.5) & (uv[:, 0] < camera.width - 1.5) & \
        (uv[:, 1] < camera.height - 1.5)
    uv = uv[inside]
    if len(uv) < 8:
        raise InputError("the sphere's outline is not visible (the sphere is cut by the "
                         "image border)")
    r = np.hstack([uv, np.ones((len(uv), 1))]) @ np.linalg.inv(camera.K).T
    if camera.model == "orthographic":
        x, y = r[:, 0], r[:, 1]
        A = np.stack([2 * x, 2 * y, np.ones_like(x)], axis=1)
        sol = np.linalg.lstsq(A, x * x + y * y, rcond=None)[0]
        rad = np.sqrt(sol[2] + sol[0] ** 2 + sol[1] ** 2)
        return SphereImage(camera, np.array([sol[0], sol[1], 0.0]), float(rad), mask)
    rh = r / np.linalg.norm(r, axis=1, keepdims=True)
    cp = np.linalg.lstsq(rh, np.ones(len(rh)), rcond=None)[0]
    nc = np.linalg.norm(cp)
    c = cp / nc
    cos_a = min(1.0 / nc, 1.0)
    return SphereImage(camera, c, float(np.sqrt(max(1 - cos_a ** 2, 1e-12))), mask)


def highlight_centroid(image, mask, fraction=0.5):
    """Brightness-weighted centroid (u, v) of the pixels of ``mask`` brighter than
    ``fraction`` of its maximum, or None when the region is black (the light is behind)."""
    img = np.asarray(image, np.float64)
    if img.ndim == 3:
        img = img.mean(axis=2)
    vals = np.where(mask, img, 0.0)
    peak = vals.max()
    if not np.isfinite(peak) or peak <= 0:
        return None
    wgt = np.where(vals > fraction * peak, vals - fraction * peak, 0.0)
    vv, uu = np.nonzero(wgt)
    ww = wgt[vv, uu]
    return np.array([np.sum(uu * ww), np.sum(vv * ww)]) / ww.sum()


def chrome_directions(images, sphere, fraction=0.5):
    """Light directions from a chrome sphere.

    Parameters
    ----------
    images : (N, H, W) or (N, H, W, 3) float
    sphere : SphereImage
        The chrome sphere's fitted outline.

    Returns
    -------
    directions : (N, 3) float64
        World unit vectors toward each light (NaN where no highlight was found).
    highlights : (N, 2) float64
        Highlight centroids (u, v) in pixels.
    """
    dirs = np.full((len(images), 3), np.nan)
    hl = np.full((len(images), 2), np.nan)
    for k, img in enumerate(images):
        c = highlight_centroid(img, sphere.mask, fraction)
        if c is None:
            continue
        n, v = sphere.normals(c[None])
        if not np.all(np.isfinite(n)):
            continue
        l = 2 * np.sum(n * v) * n - v
        dirs[k] = l[0] / np.linalg.norm(l)
        hl[k] = c
    return dirs, hl


def diffuse_strengths(images, sphere, directions, albedo=1.0, min_cos=0.2):
    """(N,) irradiance ``E`` of each light from a Lambertian sphere of known ``albedo``
    (with the default albedo 1 the values are relative: ``rho E``).

    Each lit pixel gives ``E = pi I / (rho n . l)``; the estimate is the mean of those within
    20 % of their median, so pixels in a cast shadow (a neighbouring sphere between the light
    and this one) or on the outline do not pull it down.
    """
    uv, n, _ = sphere.pixel_normals()
    good = np.all(np.isfinite(n), axis=1)
    # keep away from the outline, where pixels straddle it
    er = sphere.mask.copy()
    er[1:, :] &= sphere.mask[:-1, :]
    er[:-1, :] &= sphere.mask[1:, :]
    er[:, 1:] &= sphere.mask[:, :-1]
    er[:, :-1] &= sphere.mask[:, 1:]
    good &= er[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    out = np.full(len(images), np.nan)
    for k, img in enumerate(images):
        if not np.all(np.isfinite(directions[k])):
            continue
        g = img if img.ndim == 2 else img.mean(axis=2)
        I = g[uv[:, 1].astype(int), uv[:, 0].astype(int)]
        c = n @ directions[k]
        sel = good & (c > min_cos)
        if sel.sum() < 10:
            continue
        q = np.pi * I[sel] / (albedo * c[sel])
        med = np.median(q)
        if not med > 0:
            continue
        near = np.abs(q / med - 1) < 0.2
        out[k] = float(np.mean(q[near]))
    return out


def sphere_mask(capture, sphere, camera):
    """(H, W) bool pixels of a sphere listed in ``rig_params["spheres"]``."""
    from ..io.images import read_image
    if sphere.get("mask"):
        m = capture._load(sphere["mask"], f"rig_params.spheres.{sphere.get('kind')}.mask",
                          read_image)
        m = np.asarray(m)
        if m.ndim == 3:
            m = m[..., 0]
        return m > 0.5
    if "center" not in sphere or "radius" not in sphere:
        raise CaptureError(f"sphere {sphere.get('kind')!r} in rig_params.spheres has neither a "
                           "mask nor center and radius")
    depth = sphere_gbuffer(camera, sphere["center"], float(sphere["radius"]))[0]
    return np.isfinite(depth)


def find_spheres(capture, kind):
    """The entries of ``capture.rig_params["spheres"]`` of ``kind``."""
    sph = capture.rig_params.get("spheres") or []
    if isinstance(sph, str):  # a JSON list, as a Blender custom property can hold it
        import json
        try:
            sph = json.loads(sph)
        except json.JSONDecodeError as err:
            raise CaptureError(f"rig_params.spheres is not a JSON list: {err}") from None
    if not isinstance(sph, list):
        raise CaptureError("rig_params.spheres must be a list")
    return [s for s in sph if isinstance(s, dict) and s.get("kind") == kind]


def calibrate_lights(capture, camera=None, fraction=0.5):
    """Calibrated lights of a light-dome capture from its chrome (and diffuse) sphere.

    Parameters
    ----------
    capture : Capture
        With a ``"chrome"`` sphere (and optionally a ``"diffuse"`` one) in
        ``rig_params["spheres"]`` and one frame per light.
    camera : str, optional
        The camera whose images are used (default: the reference camera).

    Returns
    -------
    lights : LightArrays
        One sun per frame of the stack (:func:`lights.dome_stack` order): the calibrated
        direction and, with a diffuse sphere, the calibrated irradiance (else the rig's).
    info : dict
        ``highlights`` (N, 2), ``strengths_calibrated`` (bool), ``sphere`` (SphereImage).
    """
    from .lights import dome_stack
    cam = capture.camera(camera)
    chrome = find_spheres(capture, "chrome")
    if not chrome:
        raise CaptureError("the capture has no chrome sphere (rig_params.spheres with kind "
                           "'chrome'); capture with the light dome's reference spheres on")
    stack, rig_lights, _ = dome_stack(capture, cam.name, gray=True)
    sph = fit_sphere(sphere_mask(capture, chrome[0], cam), cam)
    dirs, hl = chrome_directions(stack, sph, fraction)
    missing = ~np.all(np.isfinite(dirs), axis=1)
    if missing.any():
        raise InputError(f"no highlight on the chrome sphere in image(s) "
                         f"{np.flatnonzero(missing).tolist()}; the light may be behind the sphere "
                         "or too dim")
    strengths = rig_lights.strength.copy()
    calibrated = False
    diff = find_spheres(capture, "diffuse")
    if diff:
        dsph = fit_sphere(sphere_mask(capture, diff[0], cam), cam)
        E = diffuse_strengths(stack, dsph, dirs, float(diff[0].get("albedo", 1.0)))
        if np.all(np.isfinite(E) & (E > 0)):
            strengths = E
            calibrated = True
    lights = LightArrays.suns(dirs, strengths)
    lights.names = list(rig_lights.names)
    return lights, {"highlights": hl, "strengths_calibrated": calibrated, "sphere": sph}


def sphere_gbuffer(camera, center, radius):
    """Trace a sphere through every pixel centre of ``camera`` (the reference spheres of a
    light dome; the synthetic test scenes).

    Returns
    -------
    depth : (H, W) float64
        Camera-z depth (metres), inf where the ray misses.
    points, normals : (H, W, 3) float64
        World hit points and outward unit normals (NaN where missed).
    """
    o, d = camera.pixel_rays()
    c = np.asarray(center, np.float64)
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = 2 * np.einsum("ij,ij->i", d, oc)
    cc = np.einsum("ij,ij->i", oc, oc) - radius * radius
    disc = b * b - 4 * a * cc
    hit = disc >= 0
    t = np.full(len(o), np.inf)
    t[hit] = (-b[hit] - np.sqrt(disc[hit])) / (2 * a[hit])
    hit &= t > 0
    t[~hit] = np.inf
    p = o + d * np.where(hit, t, np.nan)[:, None]
    n = (p - c) / radius
    shp = (camera.height, camera.width)
    return t.reshape(shp), p.reshape(shp + (3,)), n.reshape(shp + (3,))

