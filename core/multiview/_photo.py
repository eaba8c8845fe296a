"""Photo-consistency of one voxel against the unoccluded pixels of its footprints.

Shared by voxel colouring and space carving. A voxel's footprint in a camera is the set of
pixels whose centres fall in the face-on square of the voxel's size around its projected
centre (at least the nearest pixel); once the voxel is kept, the pixels whose centres fall in
the box bounding the projection of its enclosing ball are set in the camera's occlusion map
(one bit per pixel), so that a closed shell of kept voxels leaves no gap.
"""

import math

import numba
import numpy as np

from ._project import cam_point, centre_span, face_width, get_bit, half_widths, set_bit, to_pixel
from .visibility import bilinear

#: Radius of the ball whose projected bounding box is marked, in voxel edge lengths
#: (sqrt(3) / 2: the ball around the voxel cube, so a closed shell of kept voxels leaves no
#: gap through which a voxel behind it would be seen).
MARK = 0.8660254037844386

#: Brightness (linear radiance) added to a voxel's mean before a relative standard deviation:
#: keeps the ratio finite where the images are black.
DARK = 0.01


@numba.njit(cache=True, nogil=True, inline="always")
def _faces(centers, c, X, Y, Z, nx, ny, nz, cos_min):
    """Whether camera ``c`` sees the surface of normal ``n`` at ``X`` within the angle of
    cosine ``cos_min`` (the cameras behind a carved surface cannot judge it)."""
    dx = centers[c, 0] - X
    dy = centers[c, 1] - Y
    dz = centers[c, 2] - Z
    return not (nx * dx + ny * dy + nz * dz < cos_min * math.sqrt(dx * dx + dy * dy + dz * dz))


@numba.njit(cache=True, nogil=True, inline="always")
def _chromaticity(r, g, b):
    """Brightness (mean of the channels) and the colour divided by it: the colour test of the
    brightness-relative (shading-invariant) mode."""
    lum = (r + g + b) / 3.0
    k = 1.0 / max(lum, 1e-6)
    return lum, r * k, g * k, b * k


@numba.njit(cache=True, nogil=True)
def trimmed_variance(cols, n, trim):
    """Mean colour and variance of ``cols[:n]`` (n, 3) after leaving out the ``int(trim * n)``
    rows farthest from the mean, one at a time (at least 2 rows stay).

    Returns
    -------
    var : float
        Mean over the channels of the variance (radiance squared).
    m0, m1, m2 : float
        Mean colour of the rows kept.
    """
    return trimmed_variance_into(cols, n, trim, np.empty(n, np.uint8))


@numba.njit(cache=True, nogil=True)
def trimmed_variance_into(cols, n, trim, keep):
    """``trimmed_variance`` with a caller's scratch ``keep`` (>= n,) uint8, so that a hot loop
    allocates nothing."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    q0 = 0.0
    q1 = 0.0
    q2 = 0.0
    for k in range(n):
        s0 += cols[k, 0]
        s1 += cols[k, 1]
        s2 += cols[k, 2]
        q0 += cols[k, 0] * cols[k, 0]
        q1 += cols[k, 1] * cols[k, 1]
        q2 += cols[k, 2] * cols[k, 2]
    m0 = s0 / n
    m1 = s1 / n
    m2 = s2 / n
    nk = n
    drop = int(trim * n)
    if drop > 0 and n - drop >= 2:
        keep[:n] = 1
        for _ in range(drop):
            far = -1
            fd = -1.0
            for k in range(n):
                d0 = cols[k, 0] - m0
                d1 = cols[k, 1] - m1
                d2 = cols[k, 2] - m2
                d = d0 * d0 + d1 * d1 + d2 * d2
                # selects rather than branches (the farthest row is unpredictable); a row
                # left out scores -2, below any kept row, and ties keep the first row
                d = d if keep[k] else -2.0
                further = d > fd
                far = k if further else far
                fd = d if further else fd
            keep[far] = 0
            nk -= 1
            s0 -= cols[far, 0]
            s1 -= cols[far, 1]
            s2 -= cols[far, 2]
            q0 -= cols[far, 0] * cols[far, 0]
            q1 -= cols[far, 1] * cols[far, 1]
            q2 -= cols[far, 2] * cols[far, 2]
            m0 = s0 / nk
            m1 = s1 / nk
            m2 = s2 / nk
    var = (max(q0 / nk - m0 * m0, 0.0) + max(q1 / nk - m1 * m1, 0.0)
           + max(q2 / nk - m2 * m2, 0.0)) / 3.0
    return var, m0, m1, m2



@numba.njit(cache=True, nogil=True)
def consistency(X, Y, Z, vs, active, R, t, intr, ortho, size, images, masks, bits, use_sil,
                best, chroma, max_ratio, centers, nx, ny, nz, cos_min, relative, trim, sub=0,
                accept=0.0):
    """Statistics of the unoccluded footprint pixels of the voxel centred at (X, Y, Z).

    Parameters
    ----------
    active : (n,) uint8
        Cameras to consult.
    use_sil : bool
        A voxel whose centre projects outside the silhouette of an active camera that has it
        in view is rejected outright; footprint pixels outside the silhouettes are skipped.
    best : bool
        Tolerate sub-voxel misplacement: each camera contributes, instead of its footprint
        mean, the pixel of its (wider: the box bounding the projected voxel ball) footprint
        closest to the mean over the cameras. A voxel the surface passes through then
        matches even where the texture changes within one voxel.
    chroma : bool
        Compare colours after dividing each camera's colour by its brightness (then scaling
        back by the mean brightness, so ``std`` keeps radiance units): insensitive to the
        shading difference between two faces that meet inside one voxel (an edge such as a
        cup's rim) and to light that turns with a turntable. Brightness still counts through
        ``max_ratio``.
    max_ratio : float
        With ``chroma``: a voxel whose brightness differs between cameras by more than this
        factor (on brightness + 0.02) is inconsistent whatever its chromaticity (``std`` is
        returned as infinity), so that textures of one hue still carve.
    nx, ny, nz : float
        Outward unit normal of the voxel model at the voxel (0 when unknown).
    cos_min : float
        With a normal: cameras that see the voxel at more than ``acos(cos_min)`` from it are
        not consulted (at grazing views the centre of a voxel the surface merely cuts projects
        onto surface points far from the one it stands for).
    centers : (n, 3) float
        Camera centres (world, metres).
    relative : bool
        Return ``std`` divided by the mean brightness of the voxel plus ``DARK`` (a fraction
        rather than radiance), so one threshold serves lit faces and shadows alike.
    trim : float
        Share of the cameras left out of ``std`` and the mean as outliers, the farthest from
        the mean one at a time (a mixed pixel at an occluding edge, a grazing view, render
        noise in a shadow): a true surface voxel stays when most cameras agree, while the
        cameras of a voxel in free space see scattered surface points and disagree anyway.
    sub : int
        0: colours from the footprint pixels (``best`` as above). n > 0: the voxel is judged at
        n^3 points spread evenly through it, each camera's colour the bilinear sample at a
        point's projection (no pixel quantisation), and the most consistent point counts:
        the surface may pass anywhere through the voxel, but all cameras must agree on one
        3-D point (``best`` lets each camera pick its own pixel, which tolerates free-space
        voxels too). A camera sees the voxel when the pixel under its centre is unoccluded.
    accept : float
        With ``sub``: stop at the first point whose ``std`` is at most this.

    Returns
    -------
    n_views : int
        Active cameras with at least one unoccluded footprint pixel (-1: rejected by a
        silhouette).
    std : float
        Standard deviation over the cameras of the voxel's colour in each (the mean of its
        unoccluded footprint pixels), as the root of the mean over channels of the variance.
    r, g, b : float
        Mean of those per-camera colours.
    """
    if sub > 0:
        return _consistency_points(X, Y, Z, vs, active, R, t, intr, ortho, size, images, masks,
                                   bits, use_sil, chroma, max_ratio, centers, nx, ny, nz,
                                   cos_min, relative, trim, sub, accept)
    n = R.shape[0]
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    q0 = 0.0
    q1 = 0.0
    q2 = 0.0
    nviews = 0
    lsum = 0.0
    lmin = 1e300
    lmax = 0.0
    spans = np.empty((n, 4), np.int64) if best else np.empty((1, 4), np.int64)
    seen = np.zeros(n, np.uint8) if best else np.zeros(1, np.uint8)
    cols = np.empty((n, 3))
    use_normal = cos_min > -1.0 and (nx != 0.0 or ny != 0.0 or nz != 0.0)
    for c in range(n):
        if active[c] == 0:
            continue
        x, y, z = cam_point(R, t, c, X, Y, Z)
        if ortho[c] == 0 and z <= 0.5 * vs:
            continue
        if use_normal and not _faces(centers, c, X, Y, Z, nx, ny, nz, cos_min):
            continue
        u, v = to_pixel(intr, ortho, c, x, y, z)
        w = size[c, 0]
        h = size[c, 1]
        pu = int(math.floor(u + 0.5))
        pv = int(math.floor(v + 0.5))
        if pu < 0 or pv < 0 or pu >= w or pv >= h:
            continue
        if use_sil and masks[c, pv, pu] == 0:
            return -1, 0.0, 0.0, 0.0, 0.0
        if best:
            hu, hv = half_widths(intr, ortho, c, x, y, z, MARK * vs)
            if hu < 0.0:
                continue
            a0, a1 = centre_span(u, hu, w)
            b0, b1 = centre_span(v, hv, h)
        else:
            hw = face_width(intr, ortho, c, z, 0.5 * vs)
            a0, a1 = centre_span(u, hw, w)
            b0, b1 = centre_span(v, hw * intr[c, 3] / intr[c, 0], h)
        cnt = 0
        hidden = 0
        r = 0.0
        g = 0.0
        b = 0.0
        for py in range(b0, b1 + 1):
            for px in range(a0, a1 + 1):
                if use_sil and masks[c, py, px] == 0:
                    continue
                if get_bit(bits, c, py, px):
                    hidden += 1
                    continue
                r += images[c, py, px, 0]
                g += images[c, py, px, 1]
                b += images[c, py, px, 2]
                cnt += 1
        if cnt == 0 or cnt < hidden:
            continue  # hidden, or seen only at the edge of an occluder: no reliable colour
        r /= cnt
        g /= cnt
        b /= cnt
        if best:
            spans[c, 0] = a0
            spans[c, 1] = a1
            spans[c, 2] = b0
            spans[c, 3] = b1
            seen[c] = 1
        if chroma:
            lum, r, g, b = _chromaticity(r, g, b)
            lsum += lum
            lmin = min(lmin, lum)
            lmax = max(lmax, lum)
        s0 += r
        s1 += g
        s2 += b
        q0 += r * r
        q1 += g * g
        q2 += b * b
        cols[nviews, 0] = r
        cols[nviews, 1] = g
        cols[nviews, 2] = b
        nviews += 1
    if nviews == 0:
        return 0, 0.0, 0.0, 0.0, 0.0
    m0 = s0 / nviews
    m1 = s1 / nviews
    m2 = s2 / nviews
    if best:
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        q0 = 0.0
        q1 = 0.0
        q2 = 0.0
        kk = 0
        for c in range(n):
            if seen[c] == 0:
                continue
            bd = 1e300
            r = 0.0
            g = 0.0
            b = 0.0
            for py in range(spans[c, 2], spans[c, 3] + 1):
                for px in range(spans[c, 0], spans[c, 1] + 1):
                    if get_bit(bits, c, py, px) or (use_sil and masks[c, py, px] == 0):
                        continue
                    p0 = images[c, py, px, 0]
                    p1 = images[c, py, px, 1]
                    p2 = images[c, py, px, 2]
                    if chroma:
                        k = 3.0 / max(p0 + p1 + p2, 3e-6)
                        p0 *= k
                        p1 *= k
                        p2 *= k
                    d0 = p0 - m0
                    d1 = p1 - m1
                    d2 = p2 - m2
                    d = d0 * d0 + d1 * d1 + d2 * d2
                    if d < bd:
                        bd = d
                        r = p0
                        g = p1
                        b = p2
            s0 += r
            s1 += g
            s2 += b
            q0 += r * r
            q1 += g * g
            q2 += b * b
            cols[kk, 0] = r
            cols[kk, 1] = g
            cols[kk, 2] = b
            kk += 1
        m0 = s0 / nviews
        m1 = s1 / nviews
        m2 = s2 / nviews
    var, m0, m1, m2 = trimmed_variance(cols, nviews, trim)
    if relative and not chroma:
        return nviews, math.sqrt(var) / ((m0 + m1 + m2) / 3.0 + DARK), m0, m1, m2
    if chroma:
        lm = lsum / nviews
        sd = math.sqrt(var) * lm
        if max_ratio > 0.0 and (lmax + 0.02) > max_ratio * (lmin + 0.02):
            sd = math.inf
        return nviews, sd, m0 * lm, m1 * lm, m2 * lm
    return nviews, math.sqrt(var), m0, m1, m2


@numba.njit(cache=True, nogil=True)
def _consistency_points(X, Y, Z, vs, active, R, t, intr, ortho, size, images, masks, bits,
                        use_sil, chroma, max_ratio, centers, nx, ny, nz, cos_min, relative,
                        trim, sub, accept):
    """``consistency`` with ``sub`` > 0: the most consistent of sub^3 points in the voxel,
    bilinear samples (same returns)."""
    cams, cols, keep, terms = points_scratch(R.shape[0], sub)
    return points_consistency(X, Y, Z, vs, active, R, t, intr, ortho, size, images, masks,
                              bits, use_sil, chroma, max_ratio, centers, nx, ny, nz, cos_min,
                              relative, trim, sub, accept, cams, cols, keep, terms)


@numba.njit(cache=True, nogil=True)
def points_scratch(n, sub):
    """Scratch arrays of ``points_consistency`` for ``n`` cameras and ``sub``^3 points:
    ``cams`` (n,) int64, ``cols`` (n, 3) float64, ``keep`` (n,) uint8, ``terms``
    (n, 3, 3, sub) float64. One set per thread serves any number of voxels."""
    return (np.empty(n, np.int64), np.empty((n, 3)), np.empty(n, np.uint8),
            np.empty((n, 3, 3, sub)))


@numba.njit(cache=True, nogil=True)
def points_consistency(X, Y, Z, vs, active, R, t, intr, ortho, size, images, masks, bits,
                       use_sil, chroma, max_ratio, centers, nx, ny, nz, cos_min, relative,
                       trim, sub, accept, cams, cols, keep, terms):
    """``consistency`` with ``sub`` > 0 on the caller's scratch arrays (``points_scratch``):
    the most consistent of sub^3 points in the voxel, bilinear samples (same arguments
    before ``cams``, same returns).

    The sub-points lie on a sub x sub x sub lattice, so each product ``R[c, r, a] * P[a]`` of
    the world-to-camera transform takes only ``sub`` values per axis: they are computed once
    per camera (``terms``) and each point's camera coordinates are sums of three of them plus
    ``t``, added in the order of ``cam_point`` (the same floating-point results).
    """
    n = R.shape[0]
    ncam = 0
    use_normal = cos_min > -1.0 and (nx != 0.0 or ny != 0.0 or nz != 0.0)
    for c in range(n):
        if active[c] == 0:
            continue
        x, y, z = cam_point(R, t, c, X, Y, Z)
        if ortho[c] == 0 and z <= vs:
            continue
        if use_normal and not _faces(centers, c, X, Y, Z, nx, ny, nz, cos_min):
            continue
        u, v = to_pixel(intr, ortho, c, x, y, z)
        pu = int(math.floor(u + 0.5))
        pv = int(math.floor(v + 0.5))
        if pu < 0 or pv < 0 or pu >= size[c, 0] or pv >= size[c, 1]:
            continue
        if use_sil and masks[c, pv, pu] == 0:
            return -1, 0.0, 0.0, 0.0, 0.0
        if get_bit(bits, c, pv, pu):
            continue
        cams[ncam] = c
        ncam += 1
    if ncam == 0:
        return 0, 0.0, 0.0, 0.0, 0.0
    for i in range(sub):
        off = ((i + 0.5) / sub - 0.5) * vs
        PX = X + off
        PY = Y + off
        PZ = Z + off
        for m in range(ncam):
            c = cams[m]
            for r in range(3):
                terms[m, r, 0, i] = R[c, r, 0] * PX
                terms[m, r, 1, i] = R[c, r, 1] * PY
                terms[m, r, 2, i] = R[c, r, 2] * PZ
    best_sd = math.inf
    br = 0.0
    bg = 0.0
    bb = 0.0
    npt = sub * sub * sub
    for q in range(npt):
        # the centre first (it settles most surface voxels), then the others
        k = (q + npt // 2) % npt
        i = k // (sub * sub)
        j = (k // sub) % sub
        l = k % sub
        lsum = 0.0
        lmin = 1e300
        lmax = 0.0
        for m in range(ncam):
            c = cams[m]
            x = terms[m, 0, 0, i] + terms[m, 0, 1, j] + terms[m, 0, 2, l] + t[c, 0]
            y = terms[m, 1, 0, i] + terms[m, 1, 1, j] + terms[m, 1, 2, l] + t[c, 1]
            z = terms[m, 2, 0, i] + terms[m, 2, 1, j] + terms[m, 2, 2, l] + t[c, 2]
            u, v = to_pixel(intr, ortho, c, x, y, z)
            r, g, b = bilinear(images, c, u, v, size[c, 0], size[c, 1])
            if chroma:
                lum, r, g, b = _chromaticity(r, g, b)
                lsum += lum
                lmin = min(lmin, lum)
                lmax = max(lmax, lum)
            cols[m, 0] = r
            cols[m, 1] = g
            cols[m, 2] = b
        var, m0, m1, m2 = trimmed_variance_into(cols, ncam, trim, keep)
        if chroma:
            lm = lsum / ncam
            sd = math.sqrt(var) * lm
            if max_ratio > 0.0 and (lmax + 0.02) > max_ratio * (lmin + 0.02):
                sd = math.inf
            m0 *= lm
            m1 *= lm
            m2 *= lm
        elif relative:
            sd = math.sqrt(var) / ((m0 + m1 + m2) / 3.0 + DARK)
        else:
            sd = math.sqrt(var)
        if sd < best_sd:
            best_sd = sd
            br = m0
            bg = m1
            bb = m2
        if best_sd <= accept:
            break
    return ncam, best_sd, br, bg, bb


@numba.njit(cache=True, nogil=True)
def mark(c, X, Y, Z, vs, R, t, intr, ortho, size, bits):
    """Set the occlusion bits of the voxel centred at (X, Y, Z) in camera ``c``."""
    x, y, z = cam_point(R, t, c, X, Y, Z)
    if ortho[c] == 0 and z <= 0.5 * vs:
        return
    u, v = to_pixel(intr, ortho, c, x, y, z)
    w = size[c, 0]
    h = size[c, 1]
    hu, hv = half_widths(intr, ortho, c, x, y, z, MARK * vs)
    if hu < 0.0:
        return
    if u + hu < -0.5 or v + hv < -0.5 or u - hu > w - 0.5 or v - hv > h - 0.5:
        return
    a0, a1 = centre_span(u, hu, w)
    b0, b1 = centre_span(v, hv, h)
    for py in range(b0, b1 + 1):
        for px in range(a0, a1 + 1):
            set_bit(bits, c, py, px)
