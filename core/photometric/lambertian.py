"""Lambertian photometric stereo: per-pixel least squares over N >= 3 lights.

With a Lambertian surface of albedo ``rho`` and unit normal ``n`` lit by light ``k`` of
scaled direction ``s_k = E_k / pi * l_k`` the pixel is ``I_k = rho * max(0, s_k . n)``.
Writing ``g = rho n``, the lit equations ``S g = I`` give ``g = (S^T S)^-1 S^T I``; the
normal is ``g / |g|`` and the albedo ``|g|``.

Three ways to treat samples the model does not explain (Forsyth and Ponce, 2nd ed. 2.2;
Woodham 1980):

- ``"none"``: every equation with weight 1 (shadows bias the normal toward the lit side).
- ``"shadow"``: the shadow trick, each equation multiplied by the pixel's brightness
  ``I_k``, so a black (shadowed) sample drops out: ``g = (S^T D^2 S)^-1 S^T D^2 I`` with
  ``D = diag(I)``.
- ``"robust"``: per pixel, drop the darkest ``discard_dark`` and brightest
  ``discard_bright`` fraction of the samples (cast / attached shadows and specular
  highlights), solve, then drop the remaining samples the solution predicts to be in attached
  shadow (``s_k . g <= 0``) and solve again.
"""

import numba
import numpy as np

from ..errors import InputError
from .lights import LightArrays, POINT, check_lights

WEIGHTINGS = ("none", "shadow", "robust")
_MODE = {"none": 0, "shadow": 1, "robust": 2}
_CHUNK = 4096


@numba.njit(cache=True, nogil=True)
def _scaled(kind, dirs, pos, strength, px, py, pz, k, out):
    if kind[k] == 1:
        dx = pos[k, 0] - px
        dy = pos[k, 1] - py
        dz = pos[k, 2] - pz
        r2 = dx * dx + dy * dy + dz * dz
        r = np.sqrt(r2)
        f = strength[k] / (4.0 * np.pi * r2 * r * np.pi)
        out[0] = dx * f
        out[1] = dy * f
        out[2] = dz * f
    else:
        f = strength[k] / np.pi
        out[0] = dirs[k, 0] * f
        out[1] = dirs[k, 1] * f
        out[2] = dirs[k, 2] * f


@numba.njit(cache=True, nogil=True)
def _solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2, g):
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    tr = a00 + a11 + a22
    if not (det > 1e-12 * tr * tr * tr) or tr <= 0.0:
        g[0] = 0.0
        g[1] = 0.0
        g[2] = 0.0
        return False
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    g[0] = (c00 * b0 + c01 * b1 + c02 * b2) / det
    g[1] = (c01 * b0 + c11 * b1 + c12 * b2) / det
    g[2] = (c02 * b0 + c12 * b1 + c22 * b2) / det
    return True


@numba.njit(cache=True, nogil=True)
def _weighted(S, I, w, n, g):
    a00 = a01 = a02 = a11 = a12 = a22 = b0 = b1 = b2 = 0.0
    for k in range(n):
        wk = w[k]
        if wk == 0.0:
            continue
        s0, s1, s2 = S[k, 0], S[k, 1], S[k, 2]
        a00 += wk * s0 * s0
        a01 += wk * s0 * s1
        a02 += wk * s0 * s2
        a11 += wk * s1 * s1
        a12 += wk * s1 * s2
        a22 += wk * s2 * s2
        b0 += wk * s0 * I[k]
        b1 += wk * s1 * I[k]
        b2 += wk * s2 * I[k]
    return _solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2, g)


@numba.njit(cache=True, nogil=True, parallel=True)
def _ps_kernel(I, idx, P, kind, dirs, pos, strength, mode, n_dark, n_bright, G, ok):
    """I (N, HW) float32, idx (M,) pixel indices, P (M, 3) or (1, 3) world points,
    G (M, 3) float32 out, ok (M,) bool out."""
    n = I.shape[0]
    m = idx.shape[0]
    per_pixel = P.shape[0] == m
    n_chunks = (m + 4095) // 4096
    for c in numba.prange(n_chunks):
        S = np.empty((n, 3))
        v = np.empty(n)
        w = np.empty(n)
        order = np.empty(n, np.int64)
        s = np.empty(3)
        g = np.empty(3)
        lo = c * 4096
        hi = min(m, lo + 4096)
        for j in range(lo, hi):
            pix = idx[j]
            if per_pixel:
                px, py, pz = P[j, 0], P[j, 1], P[j, 2]
            else:
                px, py, pz = P[0, 0], P[0, 1], P[0, 2]
            for k in range(n):
                _scaled(kind, dirs, pos, strength, px, py, pz, k, s)
                S[k, 0] = s[0]
                S[k, 1] = s[1]
                S[k, 2] = s[2]
                v[k] = I[k, pix]
            if mode == 0:
                for k in range(n):
                    w[k] = 1.0
            elif mode == 1:
                for k in range(n):
                    w[k] = v[k] * v[k] if v[k] > 0.0 else 0.0
            else:
                # insertion sort of sample indices by brightness
                for k in range(n):
                    order[k] = k
                for a in range(1, n):
                    key = order[a]
                    b = a - 1
                    while b >= 0 and v[order[b]] > v[key]:
                        order[b + 1] = order[b]
                        b -= 1
                    order[b + 1] = key
                for k in range(n):
                    w[k] = 0.0
                for a in range(n_dark, n - n_bright):
                    w[order[a]] = 1.0
            good = _weighted(S, v, w, n, g)
            if mode == 2 and good:
                # drop samples the first solution puts in attached shadow, re-solve
                changed = False
                kept = 0
                for k in range(n):
                    if w[k] > 0.0:
                        if S[k, 0] * g[0] + S[k, 1] * g[1] + S[k, 2] * g[2] <= 0.0:
                            w[k] = 0.0
                            changed = True
                        else:
                            kept += 1
                if changed and kept >= 3:
                    good = _weighted(S, v, w, n, g)
            G[j, 0] = g[0]
            G[j, 1] = g[1]
            G[j, 2] = g[2]
            ok[j] = good


def _as_lights(lights, n):
    if isinstance(lights, LightArrays):
        la = lights
    else:
        L = np.asarray(lights, dtype=np.float64)
        if L.ndim != 2 or L.shape[1] != 3:
            raise InputError(f"lights must be LightArrays or an (N, 3) array of scaled sun "
                             f"directions, got shape {L.shape}")
        norm = np.linalg.norm(L, axis=1)
        if not np.all(np.isfinite(norm)) or np.any(norm <= 0):
            raise InputError("lights: a scaled direction is zero, NaN or inf")
        # scaled directions E/pi * l: recover E so that _scaled reproduces them
        la = LightArrays.suns(L / norm[:, None], norm * np.pi)
    if len(la) != n:
        raise InputError(f"{n} images but {len(la)} lights; give one light per image")
    return la


def check_stack(images, mask):
    """Validate an image stack and its mask; return (stack float32, mask bool)."""
    I = np.asarray(images)
    if I.ndim not in (3, 4) or (I.ndim == 4 and I.shape[3] != 3):
        raise InputError(f"images must be (N, H, W) or (N, H, W, 3), got shape {I.shape}")
    I = I.astype(np.float32, copy=False)
    if mask is None:
        raise InputError("no object mask: pass an (H, W) bool mask of the object's pixels "
                         "(the capture's ground-truth mask, or threshold the images)")
    mask = np.asarray(mask)
    if mask.shape != I.shape[1:3]:
        raise InputError(f"mask of shape {mask.shape} does not match images of "
                         f"{I.shape[1]}x{I.shape[2]}")
    mask = mask.astype(bool)
    if not mask.any():
        raise InputError("the object mask is empty: no pixel to reconstruct")
    if not np.all(np.isfinite(I[:, mask])):
        raise InputError("the images contain NaN or inf inside the object mask")
    return I, mask


def photometric_stereo(images, lights, mask, points=None, weighting="shadow",
                       discard_dark=0.25, discard_bright=0.1, center=None):
    """Lambertian photometric stereo.

    Parameters
    ----------
    images : (N, H, W) or (N, H, W, 3) float
        Linear images, one per light (N >= 3).
    lights : LightArrays or (N, 3) float
        The lights, or the scaled sun directions ``E / pi * l`` (world frame).
    mask : (H, W) bool
        Pixels to solve.
    points : (H, W, 3) or (3,) float, optional
        World position of each pixel's surface point (metres), needed for point lights
        (their direction and ``1/r^2`` falloff vary over the object); one (3,) point stands
        for the whole object. Ignored when every light is a sun.
    weighting : {"none", "shadow", "robust"}
        How shadowed / specular samples are treated (module docstring).
    discard_dark, discard_bright : float
        Fractions of the samples dropped per pixel by ``"robust"`` (at least 3 are kept).
    center : (3,) float, optional
        A point of the object, for the coplanarity check of point lights.

    Returns
    -------
    normals : (H, W, 3) float32
        World-frame unit normals, zero outside the solved pixels.
    albedo : (H, W) or (H, W, 3) float32
        ``rho`` (per channel for colour images), zero outside.
    valid : (H, W) bool
        Pixels inside ``mask`` whose system was well conditioned.
    """
    if weighting not in WEIGHTINGS:
        raise InputError(f"weighting {weighting!r} is not one of {', '.join(WEIGHTINGS)}")
    I, mask = check_stack(images, mask)
    n, h, w = I.shape[:3]
    la = _as_lights(lights, n)
    check_lights(la, center)
    idx = np.flatnonzero(mask.ravel())
    if la.all_sun or points is None:
        if not la.all_sun and points is None:
            raise InputError("point lights need the surface points (points=...) or at least "
                             "the object's centre")
        P = np.zeros((1, 3))
    else:
        P = np.asarray(points, dtype=np.float64)
        if P.shape == (3,):
            P = P.reshape(1, 3)
        elif P.shape == (h, w, 3):
            P = np.ascontiguousarray(P.reshape(-1, 3)[idx])
        else:
            raise InputError(f"points must be (3,) or ({h}, {w}, 3), got {P.shape}")
        if not np.all(np.isfinite(P)):
            raise InputError("points contain NaN or inf inside the mask")
    nd = int(round(discard_dark * n))
    nb = int(round(discard_bright * n))
    while n - nd - nb < 3 and (nd > 0 or nb > 0):
        if nd >= nb:
            nd -= 1
        else:
            nb -= 1
    mode = _MODE[weighting]
    args = (idx, P, la.kind, la.direction, la.position, la.strength, mode, nd, nb)
    gray = I if I.ndim == 3 else _luminance(I)
    G = np.empty((len(idx), 3), np.float32)
    ok = np.empty(len(idx), np.bool_)
    _ps_kernel(gray.reshape(n, -1), *args, G, ok)
    rho = np.linalg.norm(G, axis=1)
    ok &= rho > 0
    nrm = np.zeros_like(G)
    nrm[ok] = G[ok] / rho[ok, None]
    normals = np.zeros((h * w, 3), np.float32)
    normals[idx] = nrm
    valid = np.zeros(h * w, bool)
    valid[idx] = ok
    if I.ndim == 3:
        albedo = np.zeros(h * w, np.float32)
        albedo[idx] = np.where(ok, rho, 0)
        albedo = albedo.reshape(h, w)
    else:
        albedo = np.zeros((h * w, 3), np.float32)
        Gc = np.empty_like(G)
        okc = np.empty_like(ok)
        for c in range(3):
            _ps_kernel(np.ascontiguousarray(I[..., c]).reshape(n, -1), *args, Gc, okc)
            albedo[idx, c] = np.where(ok, np.maximum(np.sum(Gc * nrm, axis=1), 0), 0)
        albedo = albedo.reshape(h, w, 3)
    return normals.reshape(h, w, 3), albedo, valid.reshape(h, w)


def _luminance(I):
    return (0.2126 * I[..., 0] + 0.7152 * I[..., 1] + 0.0722 * I[..., 2]).astype(np.float32)


def angular_error(normals, truth, mask=None):
    """(H, W) angle between two normal maps in degrees (NaN outside ``mask``)."""
    a = np.asarray(normals, np.float64)
    b = np.asarray(truth, np.float64)
    na = np.linalg.norm(a, axis=-1)
    nb = np.linalg.norm(b, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.sum(a * b, axis=-1) / (na * nb)
    err = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    if mask is not None:
        err = np.where(mask, err, np.nan)
    return err


def shading_residual(images, lights, mask, points, normals, albedo):
    """Brightness-weighted misfit of the Lambertian model (the shadow trick's weights).

    Parameters
    ----------
    images : (N, H, W) float
        Gray images.
    lights : LightArrays
    mask : (H, W) bool
        Pixels compared.
    points, normals : (H, W, 3) float
        World surface points (metres) and unit normals.
    albedo : (H, W) float

    Returns
    -------
    float
        ``sum_k I_k^2 (I_k - rho max(0, s_k(p) . n))^2 / sum_k I_k^4`` over the pixels.
    """
    P = np.asarray(points, np.float64)[mask]
    Nn = np.asarray(normals, np.float64)[mask]
    rho = np.asarray(albedo, np.float64)[mask]
    num = den = 0.0
    for k in range(len(lights)):
        I = np.asarray(images[k], np.float64)[mask]
        if lights.kind[k] == POINT:
            d = lights.position[k] - P
            r2 = np.einsum("ij,ij->i", d, d)
            s = d * (lights.strength[k] / (4 * np.pi * r2 * np.sqrt(r2) * np.pi))[:, None]
        else:
            s = np.broadcast_to(lights.direction[k] * lights.strength[k] / np.pi, P.shape)
        pred = rho * np.maximum(np.einsum("ij,ij->i", s, Nn), 0)
        w = I * I
        num += float(np.sum(w * (I - pred) ** 2))
        den += float(np.sum(w * I * I))
    return num / max(den, 1e-300)


def solve_point_lights(images, lights, mask, camera, depth0, iterations=3, search=0.3,
                       **kwargs):
    """Photometric stereo with near (point) lights: alternate solving and integrating.

    The per-pixel light directions and ``1/r^2`` falloff need the surface points, which
    integration of the normals gives only up to a scale (perspective) or an offset
    (orthographic). Each round integrates the current normals (Poisson), picks that gauge by
    minimising :func:`shading_residual` on a quarter of the pixels (a grid over +-``search``
    in log scale, or +-``search`` times the depth for the offset, then golden section), and
    solves again with the points.

    Parameters
    ----------
    images : (N, H, W) or (N, H, W, 3) float
    lights : LightArrays
    mask : (H, W) bool
    camera : Camera
    depth0 : float or (H, W) float
        First guess of the camera-z depth (metres): a constant (the object's centre) or a map.
    iterations : int
        Rounds of integrate -> gauge -> solve.
    **kwargs
        Passed to :func:`photometric_stereo` (weighting, discard_dark, ...).

    Returns
    -------
    normals, albedo, valid
        As :func:`photometric_stereo`.
    depth : (H, W) float32
        The last integrated depth with its gauge (metres, NaN outside), or None when
        ``iterations`` is 0.
    """
    from .integrate import integrate_normals

    I, mask = check_stack(images, mask)
    gray = I if I.ndim == 3 else _luminance(I)
    h, w = mask.shape
    d0 = np.broadcast_to(np.asarray(depth0, np.float64), (h, w))
    pts = camera.backproject(np.where(mask, d0, np.nan))
    pts = np.where(np.isfinite(pts), pts, 0.0)
    normals, albedo, valid = photometric_stereo(I, lights, mask, points=pts, **kwargs)
    persp = camera.model == "perspective"
    sub = np.zeros_like(mask)
    sub[::2, ::2] = True
    depth = None
    zref = float(np.nanmedian(d0[mask]))
    for _ in range(int(iterations)):
        if not valid.any():
            break
        shape = integrate_normals(normals, valid, camera, "poisson",
                                  anchor=zref if persp else 0.0).astype(np.float64)
        # put the shape's median at the current reference depth, then search the gauge
        if persp:
            shape *= zref / np.nanmedian(shape[valid])
        else:
            shape += zref - np.nanmedian(shape[valid])
        test = valid & sub
        if test.sum() < 50:
            test = valid

        def gauged(g):
            return shape * np.exp(g) if persp else shape + g * zref

        def cost(g):
            dg = gauged(g)
            if persp and np.nanmin(dg[test]) <= 0:
                return np.inf
            p = camera.backproject(np.where(test, dg, np.nan))
            p = np.where(np.isfinite(p), p, 0.0)
            n, a, v = photometric_stereo(gray, lights, test, points=p, **kwargs)
            vv = v & test
            if vv.sum() < 10:
                return np.inf
            return shading_residual(gray, lights, vv, p, n, a)

        grid = np.linspace(-search, search, 7)
        costs = [cost(g) for g in grid]
        i = int(np.argmin(costs))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        phi = (np.sqrt(5) - 1) / 2
        a, b = hi - phi * (hi - lo), lo + phi * (hi - lo)
        fa, fb = cost(a), cost(b)
        for _ in range(8):
            if fa < fb:
                hi, b, fb = b, a, fa
                a = hi - phi * (hi - lo)
                fa = cost(a)
            else:
                lo, a, fa = a, b, fb
                b = lo + phi * (hi - lo)
                fb = cost(b)
        g = 0.5 * (lo + hi)
        dg = gauged(g)
        zref = float(np.nanmedian(dg[valid]))
        depth = np.where(valid, dg, np.nan).astype(np.float32)
        p = camera.backproject(np.where(mask & np.isfinite(dg), dg, np.nan))
        p = np.where(np.isfinite(p), p, pts)
        normals, albedo, valid = photometric_stereo(I, lights, mask, points=p, **kwargs)
    return normals, albedo, valid, depth
