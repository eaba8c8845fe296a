"""Capture adapters: ``run(capture, params, progress=None, cancelled=None)`` of each method.

Light-dome methods read the reference camera's frames (one per light, key ``"light"``), the
object mask (ground truth ``mask``, or a brightness threshold when ``mask_threshold`` > 0;
pixels of the reference spheres are always excluded) and the lights (the rig's, or those
calibrated from the chrome sphere with ``light_calibration=chrome_sphere``). They return a
:class:`core.results.NormalMap` whose ``mask`` is the pixels with a normal, ``depth`` the
integrated surface (unless ``integration=none``), and whose ``extras`` hold ``mesh``
(:class:`core.results.Mesh` of the depth), ``lights`` (the dicts used), ``valid`` (= mask)
and ``object_mask`` (H, W) bool.
"""

import numpy as np

from ..errors import CaptureError, InputError
from ..progress import check_cancelled, report, subrange
from ..registry import Param
from ..results import DepthMap, NormalMap, PointCloud
from .calibration import calibrate_lights, find_spheres, fit_sphere, sphere_mask
from .example_based import example_based
from .helmholtz import helmholtz_stereo, reciprocal_pairs
from .integrate import bounds_anchor, fit_to_bounds, integrate_normals
from .lambertian import WEIGHTINGS, photometric_stereo, solve_point_lights
from .lights import dome_stack

COMMON = (
    Param("light_calibration", str, "rig", "light directions and strengths: the rig's, or "
          "calibrated from the chrome (and diffuse) reference spheres in the images",
          choices=("rig", "chrome_sphere")),
    Param("mask_threshold", float, 0.0, "without a ground-truth mask: object pixels are those "
          "whose brightest image exceeds this fraction of the stack's maximum (0 = a mask is "
          "required)", min=0.0, max=1.0),
    Param("integration", str, "poisson", "depth from the normals: least squares on the mask "
          "(poisson), Fourier (frankot_chellappa), or none",
          choices=("poisson", "frankot_chellappa", "none")),
)

PS_PARAMS = (
    Param("weighting", str, "shadow", "treatment of shadowed / specular samples: none (plain "
          "least squares), shadow (equations weighted by brightness), robust (drop darkest and "
          "brightest samples, re-solve)", choices=WEIGHTINGS),
    Param("discard_dark", float, 0.25, "robust: fraction of each pixel's darkest samples "
          "dropped", min=0.0, max=0.9),
    Param("discard_bright", float, 0.1, "robust: fraction of each pixel's brightest samples "
          "dropped",
          min=0.0, max=0.9),
    Param("point_iterations", int, 3, "point lights: rounds of integrating the normals, fitting "
          "the depth's unknown scale / offset to the shading and re-solving (0 = one solve with "
          "the object's centre plane)", min=0, max=10),
)


def object_mask(capture, cam, stack, threshold):
    """(H, W) bool object pixels of ``cam`` without the reference spheres."""
    if capture.has_ground_truth(cam.name, "mask"):
        mask = capture.gt(cam.name, "mask").copy()
    elif threshold > 0:
        peak = stack.max(axis=0)
        if peak.ndim == 3:
            peak = peak.max(axis=2)
        mask = peak > threshold * float(peak.max())
    else:
        raise InputError(f"camera {cam.name!r} has no object mask; capture with ground truth or "
                         "set mask_threshold (e.g. 0.02) to take the pixels lit in some image")
    if mask.shape != (cam.height, cam.width):
        raise CaptureError(f"the mask of camera {cam.name!r} is {mask.shape[1]}x{mask.shape[0]}, "
                           f"the camera {cam.width}x{cam.height}")
    for kind in ("chrome", "diffuse", "reference"):
        for s in find_spheres(capture, kind):
            mask &= ~sphere_mask(capture, s, cam)
    if not mask.any():
        raise InputError("the object mask is empty")
    return mask


def _lights(capture, cam, params, rig_lights):
    if params.get("light_calibration", "rig") == "chrome_sphere":
        lights, info = calibrate_lights(capture, cam.name)
        return lights, info
    return rig_lights, {}


def _center(capture):
    b = capture.bounds
    return None if b is None else 0.5 * (b[0] + b[1])


def _integrate(normals, mask, cam, capture, method, gauge=None):
    """Integrated depth; its gauge from ``gauge`` (a depth map whose median it takes), else
    fitted to the object's bounding box (:func:`integrate.fit_to_bounds`)."""
    if method == "none":
        return None
    z = integrate_normals(normals, mask, cam, method, anchor=bounds_anchor(cam, capture.bounds))
    if gauge is None and capture.bounds is not None:
        return fit_to_bounds(z, mask, cam, capture.bounds)
    if gauge is not None and np.isfinite(gauge[mask]).any():
        ref = float(np.nanmedian(gauge[mask]))
        med = float(np.nanmedian(z[mask]))
        z = z * (ref / med) if cam.model == "perspective" else z + (ref - med)
    return z.astype(np.float32)


def _normal_result(capture, cam, normals, albedo, mask, valid, params, lights, extras,
                   progress, cancelled, gauge=None):
    check_cancelled(cancelled)
    method = params.get("integration", "poisson")
    depth = None
    if method != "none" and valid.any():
        report(progress, 0.85, "integrating the normals")
        depth = _integrate(normals, valid, cam, capture, method, gauge)
        extras["mesh"] = DepthMap(depth, cam, mask=valid).to_mesh()
    extras["valid"] = valid
    extras["object_mask"] = mask
    if lights is not None:
        extras["lights"] = lights.to_dicts()
    report(progress, 1.0, "done")
    normals = np.where(valid[..., None], normals, 0).astype(np.float32)
    return NormalMap(normals, cam, albedo=albedo, mask=valid, depth=depth, extras=extras)


def run_photometric_stereo(capture, params, progress=None, cancelled=None):
    cam = capture.camera()
    report(progress, 0.0, "reading the light-dome images")
    stack, rig_lights, _ = dome_stack(capture, cam.name, gray=False)
    mask = object_mask(capture, cam, stack, params.get("mask_threshold", 0.0))
    check_cancelled(cancelled)
    lights, info = _lights(capture, cam, params, rig_lights)
    kw = dict(weighting=params.get("weighting", "shadow"),
              discard_dark=params.get("discard_dark", 0.25),
              discard_bright=params.get("discard_bright", 0.1), center=_center(capture))
    report(progress, 0.2, "solving per pixel")
    gauge = None
    if lights.all_sun:
        normals, albedo, valid = photometric_stereo(stack, lights, mask, **kw)
    else:
        c = _center(capture)
        if c is None:
            raise InputError("point lights need the object's bounds (capture.json "
                             "object.bounds_min / bounds_max) to place the surface before its "
                             "depth is known")
        z0 = float(cam.world_to_camera(c[None])[0, 2])
        report(progress, 0.3, "point lights: alternating solve and integration")
        normals, albedo, valid, gauge = solve_point_lights(
            stack, lights, mask, cam, z0, int(params.get("point_iterations", 3)), **kw)
    extras = {}
    if info:
        extras["highlights"] = info["highlights"]
        extras["strengths_calibrated"] = info["strengths_calibrated"]
    return _normal_result(capture, cam, normals, albedo, mask, valid, params, lights, extras,
                          progress, cancelled, gauge)


def run_chrome_sphere(capture, params, progress=None, cancelled=None):
    """Calibrate the lights from the chrome sphere, then Lambertian photometric stereo."""
    cam = capture.camera()
    report(progress, 0.0, "calibrating the lights from the chrome sphere")
    lights, info = calibrate_lights(capture, cam.name, params.get("highlight_fraction", 0.5))
    stack, rig_lights, _ = dome_stack(capture, cam.name, gray=False)
    extras = {"highlights": info["highlights"],
              "strengths_calibrated": info["strengths_calibrated"]}
    if rig_lights.all_sun:
        cos = np.clip(np.sum(lights.direction * rig_lights.direction, axis=1), -1, 1)
        extras["direction_difference_deg"] = np.degrees(np.arccos(cos))
        if info["strengths_calibrated"]:
            extras["strength_ratio"] = lights.strength / rig_lights.strength
    mask = object_mask(capture, cam, stack, params.get("mask_threshold", 0.0))
    check_cancelled(cancelled)
    report(progress, 0.3, "solving per pixel")
    normals, albedo, valid = photometric_stereo(stack, lights, mask,
                                                weighting=params.get("weighting", "shadow"))
    return _normal_result(capture, cam, normals, albedo, mask, valid, params, lights, extras,
                          progress, cancelled)


def reference_normals(capture, cam):
    """World normals (H, W, 3) and mask of the ``reference`` sphere in ``cam``'s image."""
    ref = find_spheres(capture, "reference")
    if not ref:
        raise CaptureError("the capture has no reference sphere of the object's material "
                           "(rig_params.spheres with kind 'reference'); capture the light dome "
                           "with reference spheres on")
    s = ref[0]
    m = sphere_mask(capture, s, cam)
    if "center" in s and "radius" in s:
        from .calibration import sphere_gbuffer
        _, _, n = sphere_gbuffer(cam, s["center"], float(s["radius"]))
        m &= np.all(np.isfinite(n), axis=-1)
        return np.where(m[..., None], n, 0.0), m
    fit = fit_sphere(m, cam)
    uv, n, _ = fit.pixel_normals()
    out = np.zeros((cam.height, cam.width, 3))
    ok = np.all(np.isfinite(n), axis=1)
    out[uv[ok, 1].astype(int), uv[ok, 0].astype(int)] = n[ok]
    mm = np.zeros_like(m)
    mm[uv[ok, 1].astype(int), uv[ok, 0].astype(int)] = True
    return out, mm


def run_example_based(capture, params, progress=None, cancelled=None):
    cam = capture.camera()
    report(progress, 0.0, "reading the light-dome images")
    stack, rig_lights, _ = dome_stack(capture, cam.name, gray=True)
    mask = object_mask(capture, cam, stack, params.get("mask_threshold", 0.0))
    rn, rm = reference_normals(capture, cam)
    check_cancelled(cancelled)
    report(progress, 0.2, "matching to the reference sphere")
    normals, albedo, dist = example_based(stack, mask, rn, rm, k=params.get("k", 4),
                                          rematch_distance=params.get("rematch_distance", 0.05))
    valid = mask & np.isfinite(dist) & (np.linalg.norm(normals, axis=-1) > 0.5)
    return _normal_result(capture, cam, normals, albedo, mask, valid, params, None,
                          {"match_distance": dist}, progress, cancelled)


def run_integrate(capture, params, progress=None, cancelled=None):
    """Normals (from photometric stereo, example-based or the ground truth) to a depth map."""
    cam = capture.camera()
    src = params.get("source", "photometric_stereo")
    sub = subrange(progress, 0.0, 0.6)
    if src == "ground_truth":
        if not capture.has_ground_truth(cam.name, "normals"):
            raise CaptureError(f"camera {cam.name!r} has no ground-truth normals")
        normals = capture.gt(cam.name, "normals")
        mask = capture.gt(cam.name, "mask") if capture.has_ground_truth(cam.name, "mask") else \
            np.linalg.norm(normals, axis=-1) > 0.5
        albedo = None
    else:
        p = dict(params)
        p["integration"] = "none"
        runner = run_example_based if src == "example_based" else run_photometric_stereo
        nm = runner(capture, {**_defaults(src), **p}, sub, cancelled)
        normals, mask, albedo = nm.normals, nm.extras["valid"], nm.albedo
    check_cancelled(cancelled)
    report(progress, 0.6, "integrating")
    persp = {"auto": None, "on": True, "off": False}[params.get("perspective", "auto")]
    if persp and cam.model == "orthographic":
        raise InputError("perspective=on needs a perspective camera; this capture's is "
                         "orthographic")
    depth = integrate_normals(normals, mask, cam, params.get("solver", "poisson"), persp,
                              anchor=bounds_anchor(cam, capture.bounds))
    if capture.bounds is not None:
        depth = fit_to_bounds(depth, mask, cam, capture.bounds,
                              perspective=cam.model == "perspective" if persp is None else persp)
    dm = DepthMap(depth, cam, mask=mask,
                  colors=None if albedo is None else np.clip(albedo, 0, 1))
    dm.extras["normals"] = normals
    dm.extras["mesh"] = dm.to_mesh()
    report(progress, 1.0, "done")
    return dm


def _defaults(name):
    from ..registry import get
    return get(name).resolve()


def run_helmholtz(capture, params, progress=None, cancelled=None):
    frames, pairs = reciprocal_pairs(capture)
    cam = capture.camera()
    ref = 0
    if not any(ref in p for p in pairs):
        raise CaptureError(f"the reference camera {cam.name!r} is in no reciprocal pair")
    report(progress, 0.0, f"Helmholtz stereo: {len(pairs)} reciprocal pairs")
    images = {k: capture.image(fi, gray=True) for k, fi in frames.items()
              if any(k in ((a, b), (b, a)) for a, b in pairs)}
    if capture.has_ground_truth(cam.name, "mask"):
        mask = capture.gt(cam.name, "mask")
    elif params.get("mask_threshold", 0.0) > 0:
        peak = np.max([im for k, im in images.items() if k[0] == ref], axis=0)
        mask = peak > params["mask_threshold"] * peak.max()
    else:
        raise InputError("the reference camera has no object mask; capture with ground truth or "
                         "set mask_threshold")
    near, far = params.get("near", 0.0), params.get("far", 0.0)
    if near <= 0 or far <= 0:
        b = capture.bounds
        if b is None:
            raise InputError("set near and far (metres), or record the object's bounds in the "
                             "capture")
        lo, hi = b
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        zc = cam.world_to_camera(corners)[:, 2]
        pad = params.get("depth_margin", 0.05) * (zc.max() - zc.min())
        near = near if near > 0 else max(zc.min() - pad, 1e-3)
        far = far if far > 0 else zc.max() + pad
    check_cancelled(cancelled)
    depth, normals, cost = helmholtz_stereo(
        capture.cameras, images, pairs, mask, (near, far), params.get("n_depths", 128), ref,
        params.get("window", 0), params.get("min_pairs", 3), progress)
    max_cost = params.get("max_cost", 0.0)
    valid = np.isfinite(depth) & mask
    if max_cost > 0:
        valid &= np.nan_to_num(cost, nan=np.inf) <= max_cost
    depth = np.where(valid, depth, np.nan).astype(np.float32)
    normals = np.where(valid[..., None], normals, 0).astype(np.float32)
    pts = cam.backproject(np.where(valid, depth, np.nan))[valid]
    extras = {"cost": cost, "valid": valid, "object_mask": mask, "pairs": [(capture.cameras[a].name,
                                                        capture.cameras[b].name) for a, b in pairs],
              "points": PointCloud(pts, normals=normals[valid]),
              "depth_range": (near, far)}
    report(progress, 1.0, "done")
    return NormalMap(normals, cam, mask=valid, depth=depth, extras=extras)
