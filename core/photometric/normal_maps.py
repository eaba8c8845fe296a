"""Normal maps as images for texture work: world-space and tangent-space encodings.

A normal map result holds world-frame unit normals of the reference camera's pixels. Two
image encodings of it (RGB = 0.5 + 0.5 * n, the convention of Blender's Normal Map node and
of OpenGL-style tangent maps):

- world (object) space: ``n`` itself, for a mesh whose vertices are in world coordinates
  (the imported relief; Normal Map node in Object space while the mesh is untransformed);
- tangent space of the image plane: ``(n . T, n . B, n . N)`` with ``T`` the camera's image
  right, ``B`` its image up and ``N`` toward the camera (all in world axes). A plane facing
  the camera whose UV ``u`` runs along image right and ``v`` along image up has exactly this
  tangent frame (Blender's tangent ``dP/du``, bitangent ``N x T``), so with that image on a
  Normal Map node in Tangent space it shades like the relief. On an orthographic camera this is
  the exact tangent space of the image plane; on a perspective camera the pixels' rays are not
  parallel, but the plane is still the image plane, so the map is what that plane needs.
"""

import numba
import numpy as np

from ..errors import InputError


def camera_plane_frame(camera):
    """(3, 3) rows ``T, B, N`` in world axes: image right, image up, toward the camera.

    Parameters
    ----------
    camera : core.camera.Camera
        OpenCV axes (x right, y down, z forward), ``R`` world to camera.
    """
    R = np.asarray(camera.R, np.float64)
    return np.stack([R[0], -R[1], -R[2]])


def tangent_space_normals(normals, camera, mask=None):
    """World normals to the tangent space of the image plane (see the module docstring).

    Parameters
    ----------
    normals : (H, W, 3) float
        World-frame unit normals of ``camera``'s pixels.
    camera : core.camera.Camera
    mask : (H, W) bool, optional
        Pixels with a normal (default: the pixels whose normal is longer than 0.5).

    Returns
    -------
    (H, W, 3) float32
        Unit tangent-space normals, ``(0, 0, 1)`` (flat) outside ``mask``; a normal pointing
        away from the camera (a fitting artefact) is flipped onto the visible hemisphere.
    """
    n = np.asarray(normals, np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise InputError(f"normals must have shape (H, W, 3), got {n.shape}")
    if n.shape[:2] != (camera.height, camera.width):
        raise InputError(f"normals are {n.shape[1]}x{n.shape[0]}, camera {camera.name!r} is "
                         f"{camera.width}x{camera.height}")
    n = np.nan_to_num(n)
    if mask is None:
        mask = np.linalg.norm(n, axis=2) > 0.5
    ts = n @ camera_plane_frame(camera).T
    ts[..., 2] = np.abs(ts[..., 2])
    length = np.linalg.norm(ts, axis=2, keepdims=True)
    keep = np.asarray(mask, bool)[..., None] & (length > 1e-9)
    ts = np.where(keep, ts / np.maximum(length, 1e-9), np.array([0.0, 0.0, 1.0]))
    return ts.astype(np.float32)


def encode_normals(normals, mask=None, outside=(0.0, 0.0, 0.0)):
    """RGB image ``0.5 + 0.5 * n`` of unit normals (H, W, 3); ``outside`` where ``mask`` is
    False (RGB, e.g. black, or (0.5, 0.5, 1) for a flat tangent-space normal)."""
    rgb = 0.5 + 0.5 * np.nan_to_num(np.asarray(normals, np.float32))
    if mask is not None:
        rgb[~np.asarray(mask, bool)] = np.asarray(outside, np.float32)
    return rgb.astype(np.float32)


# --- baking onto a mesh's own UVs ---------------------------------------------------------------

def _sample_normals(n, mask, px, ri, ci):
    """Normals at sub-pixel positions ``px`` (K, 2): bilinear where the 4 neighbours are in the
    mask (then renormalised), else the nearest pixel ``(ri, ci)``."""
    h, w = mask.shape
    x0 = np.clip(np.floor(px[:, 0]).astype(np.int64), 0, w - 2)
    y0 = np.clip(np.floor(px[:, 1]).astype(np.int64), 0, h - 2)
    fx = np.clip(px[:, 0] - x0, 0.0, 1.0)[:, None]
    fy = np.clip(px[:, 1] - y0, 0.0, 1.0)[:, None]
    full = mask[y0, x0] & mask[y0, x0 + 1] & mask[y0 + 1, x0] & mask[y0 + 1, x0 + 1]
    bil = ((1 - fy) * ((1 - fx) * n[y0, x0] + fx * n[y0, x0 + 1]) +
           fy * ((1 - fx) * n[y0 + 1, x0] + fx * n[y0 + 1, x0 + 1]))
    out = np.where(full[:, None], bil, n[ri, ci])
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


@numba.njit(cache=True, nogil=True)
def _raster_uv(uv, tri, size, face, bary):
    """Rasterise triangles in UV space: for each texel centre covered by triangle ``t``,
    ``face[row, col] = t`` and its barycentric coordinates (row 0 at v = 1)."""
    for t in range(tri.shape[0]):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        # texel (row, col) has its centre at u = (col + 0.5) / size, v = 1 - (row + 0.5) / size
        xa, ya = uv[a, 0] * size - 0.5, (1.0 - uv[a, 1]) * size - 0.5
        xb, yb = uv[b, 0] * size - 0.5, (1.0 - uv[b, 1]) * size - 0.5
        xc, yc = uv[c, 0] * size - 0.5, (1.0 - uv[c, 1]) * size - 0.5
        det = (xb - xa) * (yc - ya) - (xc - xa) * (yb - ya)
        if abs(det) < 1e-12:
            continue
        c0 = max(int(np.floor(min(xa, xb, xc))), 0)
        c1 = min(int(np.ceil(max(xa, xb, xc))), size - 1)
        r0 = max(int(np.floor(min(ya, yb, yc))), 0)
        r1 = min(int(np.ceil(max(ya, yb, yc))), size - 1)
        for r in range(r0, r1 + 1):
            for col in range(c0, c1 + 1):
                wb = ((col - xa) * (yc - ya) - (xc - xa) * (r - ya)) / det
                wc = ((xb - xa) * (r - ya) - (col - xa) * (yb - ya)) / det
                wa = 1.0 - wb - wc
                if wa >= -1e-9 and wb >= -1e-9 and wc >= -1e-9:
                    face[r, col] = t
                    bary[r, col, 0] = wa
                    bary[r, col, 1] = wb
                    bary[r, col, 2] = wc


def bake_to_uvs(normals, camera, loop_uv, triangles, positions, loop_normals, loop_tangents,
                loop_signs, size=512, depth=None, mask=None, depth_tolerance=0.01):
    """A tangent-space normal map on a mesh's own UV map from a camera's normal map.

    Each texel covered by a triangle in UV space gets its surface point, smooth normal ``N``
    and tangent ``T`` (interpolated from the triangle's loops, as a renderer does), bitangent
    ``B = sign * N x T``; the point is projected into ``camera`` and, where the camera sees it
    (in front, inside the image and ``mask``, facing the camera, and within
    ``depth_tolerance`` of ``depth`` when given), the camera's normal ``n`` there is written as
    the coefficients ``c`` with ``n ~ c_x T + c_y B + c_z N`` (what a Normal Map node in
    tangent space decodes, up to length). Elsewhere the map is flat, ``(0, 0, 1)``.

    Parameters
    ----------
    normals : (H, W, 3) float
        World unit normals of ``camera``'s pixels (a normal-map result).
    camera : core.camera.Camera
    loop_uv : (L, 2) float
        UV of each face corner (loop), in [0, 1].
    triangles : (M, 3) int
        Loop indices of each triangle.
    positions, loop_normals, loop_tangents : (L, 3) float
        World position, unit smooth normal and unit tangent (``dP/du``) at each loop.
    loop_signs : (L,) float
        Bitangent sign of each loop (+1 or -1).
    size : int
        Output image side (texels).
    depth : (H, W) float, optional
        Camera-z depth of the result (metres); occluded points are left flat.
    mask : (H, W) bool, optional
        Pixels with a normal (default: normals longer than 0.5).
    depth_tolerance : float
        Relative depth difference still counted as the same surface.

    Returns
    -------
    image : (size, size, 3) float32
        Unit tangent-space normals, row 0 at v = 1 (the image's top).
    seen : (size, size) bool
        Texels filled from the camera.
    """
    n = np.nan_to_num(np.asarray(normals, np.float64))
    if n.shape != (camera.height, camera.width, 3):
        raise InputError(f"normals of shape {n.shape} do not match camera {camera.name!r} of "
                         f"{camera.width}x{camera.height}")
    tri = np.asarray(triangles, np.int64).reshape(-1, 3)
    loop_uv = np.asarray(loop_uv, np.float64).reshape(-1, 2)
    nl = len(loop_uv)
    arrays = [np.asarray(a, np.float64).reshape(nl, -1) for a in
              (positions, loop_normals, loop_tangents, loop_signs)]
    if len(tri) == 0 or tri.min() < 0 or tri.max() >= nl:
        raise InputError("the mesh has no triangles, or they index loops that do not exist")
    if not 8 <= int(size) <= 16384:
        raise InputError(f"size {size} is outside 8 .. 16384 texels")
    size = int(size)
    if mask is None:
        mask = np.linalg.norm(n, axis=2) > 0.5
    face = np.full((size, size), -1, np.int64)
    bary = np.zeros((size, size, 3))
    _raster_uv(loop_uv, tri, size, face, bary)
    out = np.zeros((size, size, 3), np.float32)
    out[..., 2] = 1.0
    cover = face >= 0
    f = face[cover]
    w = bary[cover]
    corners = tri[f]

    def interp(a):
        return np.einsum("ij,ijk->ik", w, a[corners])

    P, N, T = interp(arrays[0]), interp(arrays[1]), interp(arrays[2])
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
    B = arrays[3][corners[:, 0], 0][:, None] * np.cross(N, T)
    px, z = camera.project(P)
    col = np.rint(px[:, 0])
    row = np.rint(px[:, 1])
    ok = np.isfinite(col) & np.isfinite(row) & (col >= 0) & (col < camera.width) & \
        (row >= 0) & (row < camera.height) & (z > 0)
    ci = np.where(ok, col, 0).astype(np.int64)
    ri = np.where(ok, row, 0).astype(np.int64)
    ok &= np.asarray(mask, bool)[ri, ci]
    view = camera.center - P if camera.model == "perspective" else \
        np.broadcast_to(-np.asarray(camera.R, np.float64)[2], P.shape)
    ok &= np.einsum("ij,ij->i", N, view) > 0
    if depth is not None:
        d = np.asarray(depth, np.float64)[ri, ci]
        ok &= np.isfinite(d) & (np.abs(d - z) <= depth_tolerance * np.abs(z))
    # solve [T B N] c = n per texel: the Normal Map node computes T c_x + B c_y + N c_z
    M = np.stack([T[ok], B[ok], N[ok]], axis=2)
    target = _sample_normals(n, np.asarray(mask, bool), px[ok], ri[ok], ci[ok])
    good = np.abs(np.linalg.det(M)) > 1e-9
    c = np.zeros((len(M), 3))
    c[good] = np.linalg.solve(M[good], target[good][..., None])[..., 0]
    c[~good] = (0.0, 0.0, 1.0)
    c /= np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-12)
    vals = out[cover]
    vals[ok] = c
    out[cover] = vals
    seen = np.zeros((size, size), bool)
    s = seen[cover]
    s[ok] = True
    seen[cover] = s
    return out, seen
