"""UV atlas (xatlas) and texture baking from calibrated photographs.

Conventions: a texture is an (T_h, T_w, 3) float32 image, row 0 at the top; per-vertex texture
coordinates ``(s, t)`` are in [0, 1] with ``t = 0`` at the bottom row (OpenGL / Blender / PLY
``s, t``), stored as the mesh attributes ``"s"`` and ``"t"`` (so ``write_ply`` writes them and
Blender's PLY importer reads them as UVs). Texel ``(r, c)`` has its centre at
``s = (c + 0.5) / T_w``, ``t = 1 - (r + 0.5) / T_h``.

Baking: every texel covered by the atlas is lifted to its 3D point (barycentric interpolation
in its triangle); for each camera the mesh is rasterised into a z-buffer (numba, perspective-
correct depth), a texel is seen when its depth agrees with the z-buffer within a tolerance;
its colour is the weighted mean over the cameras that see it of the image sampled at its
projection, with weight ``cos(theta)^p`` (theta between the surface normal and the direction
to the camera), so grazing views count little. Empty texels next to filled ones are then
filled by repeated dilation (``padding`` texels), so bilinear lookups across chart seams do not
pick up the background.
"""

import numba
import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..memory import check_allocation
from ..progress import check_cancelled, report
from ..results import Mesh
from ._common import rgb_image, vertex_normals


def uv_atlas(mesh, resolution=1024, padding=2, progress=None):
    """Unwrap a mesh into a UV atlas with xatlas.

    Parameters
    ----------
    mesh : Mesh
        Triangle mesh (vertices in metres).
    resolution : int
        Texture size the charts are packed for (texels per side).
    padding : int
        Texels kept free between charts.

    Returns
    -------
    Mesh
        The mesh with vertices split along chart seams, attributes ``s`` and ``t`` (texture
        coordinates) and ``source_vertex`` (index of the original vertex); colours, normals and
        other attributes carried along.
    """
    import xatlas
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if len(f) == 0 or len(v) < 3:
        raise InputError("uv_atlas: the mesh has no faces")
    if not np.all(np.isfinite(v)):
        raise InputError("uv_atlas: mesh vertices contain NaN or inf")
    resolution = int(resolution)
    if not 16 <= resolution <= 16384:
        raise InputError(f"uv_atlas: resolution {resolution} must lie in [16, 16384]")
    atlas = xatlas.Atlas()
    atlas.add_mesh(v.astype(np.float32), f.astype(np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = resolution
    pack.padding = int(padding)
    pack.bilinear = True
    report(progress, 0.1, "uv atlas: charting")
    atlas.generate(xatlas.ChartOptions(), pack)
    vmap, idx, uvs = atlas[0]
    vmap = vmap.astype(np.int64)
    uvs = np.asarray(uvs, dtype=np.float64)
    attrs = {}
    for k, a in (mesh.attributes or {}).items():
        a = np.asarray(a)
        if a.shape[:1] == (len(v),) and k not in ("s", "t", "source_vertex"):
            attrs[k] = a[vmap]
    attrs["s"] = uvs[:, 0].astype(np.float32)
    attrs["t"] = uvs[:, 1].astype(np.float32)
    attrs["source_vertex"] = vmap.astype(np.float32)
    out = Mesh(v[vmap], np.asarray(idx, dtype=np.int64),
               None if mesh.colors is None else np.asarray(mesh.colors)[vmap],
               None if mesh.normals is None else np.asarray(mesh.normals)[vmap], attrs)
    report(progress, 1.0, "uv atlas done")
    return out


def _uv_of(mesh):
    a = mesh.attributes or {}
    if "s" not in a or "t" not in a:
        raise InputError("the mesh has no texture coordinates; run uv_atlas first")
    return np.stack([np.asarray(a["s"], np.float64), np.asarray(a["t"], np.float64)], axis=1)


@numba.njit(cache=True, nogil=True)
def _raster(px, py, pz, faces, h, w, zbuf, fid, bary, perspective):
    """Rasterise triangles with screen positions (px, py) and depth pz (z-buffered)."""
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if perspective and (pz[a] <= 0 or pz[b] <= 0 or pz[c] <= 0):
            continue
        x0, y0, x1, y1, x2, y2 = px[a], py[a], px[b], py[b], px[c], py[c]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0 or not np.isfinite(area):
            continue
        umin = max(int(np.ceil(min(x0, min(x1, x2)) - 1e-9)), 0)
        umax = min(int(np.floor(max(x0, max(x1, x2)) + 1e-9)), w - 1)
        vmin = max(int(np.ceil(min(y0, min(y1, y2)) - 1e-9)), 0)
        vmax = min(int(np.floor(max(y0, max(y1, y2)) + 1e-9)), h - 1)
        eps = -1e-7
        for v in range(vmin, vmax + 1):
            for u in range(umin, umax + 1):
                l0 = ((x1 - u) * (y2 - v) - (x2 - u) * (y1 - v)) / area
                l1 = ((x2 - u) * (y0 - v) - (x0 - u) * (y2 - v)) / area
                l2 = 1.0 - l0 - l1
                if l0 < eps or l1 < eps or l2 < eps:
                    continue
                if perspective:
                    q0 = l0 / pz[a]
                    q1 = l1 / pz[b]
                    q2 = l2 / pz[c]
                    qs = q0 + q1 + q2
                    z = 1.0 / qs
                    b0, b1, b2 = q0 / qs, q1 / qs, q2 / qs
                else:
                    z = l0 * pz[a] + l1 * pz[b] + l2 * pz[c]
                    b0, b1, b2 = l0, l1, l2
                if z < zbuf[v, u]:
                    zbuf[v, u] = z
                    fid[v, u] = f
                    bary[v, u, 0] = b0
                    bary[v, u, 1] = b1
                    bary[v, u, 2] = b2


def rasterize(mesh, camera):
    """Rasterise a mesh into a camera: z-buffer, face index and barycentrics per pixel.

    Parameters
    ----------
    mesh : Mesh
    camera : Camera

    Returns
    -------
    depth : (H, W) float64
        Camera-z depth of the nearest surface (inf where none).
    face : (H, W) int64
        Face index (-1 where none).
    bary : (H, W, 3) float64
        Perspective-correct barycentric coordinates in that face.
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    uv, z = camera.project(v)
    uv = np.where(np.isfinite(uv), uv, -1e9)
    h, w = camera.height, camera.width
    zbuf = np.full((h, w), np.inf)
    fid = -np.ones((h, w), np.int64)
    bary = np.zeros((h, w, 3))
    _raster(np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1]), z, f, h, w, zbuf,
            fid, bary, camera.model != "orthographic")
    return zbuf, fid, bary


def _texel_map(mesh, size):
    st = _uv_of(mesh)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    th, tw = size
    px = st[:, 0] * tw - 0.5
    py = (1.0 - st[:, 1]) * th - 0.5
    zbuf = np.full((th, tw), np.inf)
    fid = -np.ones((th, tw), np.int64)
    bary = np.zeros((th, tw, 3))
    _raster(px, py, np.zeros(len(st)), f, th, tw, zbuf, fid, bary, False)
    return fid, bary


@numba.njit(cache=True, nogil=True, parallel=True)
def _accumulate(pos, nrm, R, t, K, ortho, center, zbuf, image, mask, tol, power, min_cos,
                acc, wsum):
    m = pos.shape[0]
    h, w = zbuf.shape
    use_mask = mask.shape[0] == h
    for i in numba.prange(m):
        X, Y, Z = pos[i, 0], pos[i, 1], pos[i, 2]
        xc = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]
        yc = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]
        zc = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
        if ortho:
            u = K[0, 0] * xc + K[0, 1] * yc + K[0, 2]
            v = K[1, 1] * yc + K[1, 2]
            dx, dy, dz = -R[2, 0], -R[2, 1], -R[2, 2]
        else:
            if zc <= 0:
                continue
            u = (K[0, 0] * xc + K[0, 1] * yc) / zc + K[0, 2]
            v = K[1, 1] * yc / zc + K[1, 2]
            dx, dy, dz = center[0] - X, center[1] - Y, center[2] - Z
        dn = np.sqrt(dx * dx + dy * dy + dz * dz)
        cs = (dx * nrm[i, 0] + dy * nrm[i, 1] + dz * nrm[i, 2]) / dn
        if cs < min_cos:
            continue
        if not (u > -0.5 and v > -0.5 and u < w - 0.5 and v < h - 0.5):
            continue
        ui = int(u + 0.5)
        vi = int(v + 0.5)
        if abs(zbuf[vi, ui] - zc) > tol:
            continue
        if use_mask and not mask[vi, ui]:
            continue
        u0 = int(np.floor(u))
        v0 = int(np.floor(v))
        bil = u0 >= 0 and v0 >= 0 and u0 + 1 < w and v0 + 1 < h
        if bil:
            for dv in range(2):
                for du in range(2):
                    if abs(zbuf[v0 + dv, u0 + du] - zc) > tol:
                        bil = False
                    elif use_mask and not mask[v0 + dv, u0 + du]:
                        bil = False
        wt = cs ** power
        if bil:
            a = u - u0
            b = v - v0
            for c in range(3):
                val = ((1 - b) * ((1 - a) * image[v0, u0, c] + a * image[v0, u0 + 1, c])
                       + b * ((1 - a) * image[v0 + 1, u0, c] + a * image[v0 + 1, u0 + 1, c]))
                acc[i, c] += wt * val
        else:
            for c in range(3):
                acc[i, c] += wt * image[vi, ui, c]
        wsum[i] += wt


def dilate(texture, filled, iterations):
    """Grow a texture into empty texels: each pass fills every empty texel that has filled
    8-neighbours with their mean.

    Parameters
    ----------
    texture : (H, W, C) float32
    filled : (H, W) bool
    iterations : int

    Returns
    -------
    texture, filled
    """
    tex = texture.copy()
    fil = filled.copy()
    for _ in range(int(iterations)):
        if fil.all():
            break
        tp = np.pad(tex * fil[..., None], ((1, 1), (1, 1), (0, 0)))
        fp = np.pad(fil.astype(np.float32), 1)
        s = np.zeros_like(tex)
        c = np.zeros(fil.shape, np.float32)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                if dy == 1 and dx == 1:
                    continue
                s += tp[dy:dy + fil.shape[0], dx:dx + fil.shape[1]]
                c += fp[dy:dy + fil.shape[0], dx:dx + fil.shape[1]]
        new = (~fil) & (c > 0)
        if not new.any():
            break
        tex[new] = s[new] / c[new, None]
        fil = fil | new
    return tex, fil


def bake_texture(mesh, cameras, images, *, size=1024, masks=None, padding=4, angle_power=2.0,
                 min_cos=0.05, depth_tolerance=None, progress=None, cancelled=None):
    """Bake a texture for a UV-mapped mesh from calibrated images.

    Parameters
    ----------
    mesh : Mesh
        With texture coordinates (attributes ``s``, ``t`` from :func:`uv_atlas`).
    cameras : list of Camera
    images : list of (H_i, W_i, 3) or (H_i, W_i) float arrays
        Linear colour of each camera.
    size : int or (int, int)
        Texture size (texels per side, or (height, width)).
    masks : list of (H_i, W_i) bool, optional
        Object masks: pixels outside are never sampled.
    padding : int
        Dilation passes filling texels around the charts (seam padding).
    angle_power : float
        View-angle weighting exponent ``p`` of ``cos(theta)^p``.
    min_cos : float
        Views more grazing than this cosine are ignored.
    depth_tolerance : float, optional
        Z-buffer agreement (metres) for a texel to count as seen; default twice the median edge
        length of the mesh.

    Returns
    -------
    texture : (T_h, T_w, 3) float32
        Baked colour (0 where no camera saw the texel and padding did not reach).
    filled : (T_h, T_w) bool
        Texels that hold a colour (seen or padded).
    coverage : float
        Share of the atlas' texels seen by at least one camera.
    """
    if isinstance(cameras, Camera):
        cameras, images = [cameras], [images]
    if len(cameras) == 0 or len(cameras) != len(images):
        raise InputError("bake_texture: give one image per camera (at least one)")
    if masks is not None and len(masks) != len(cameras):
        raise InputError("bake_texture: give one mask per camera")
    th, tw = (int(size), int(size)) if np.isscalar(size) else (int(size[0]), int(size[1]))
    if not (8 <= th <= 16384 and 8 <= tw <= 16384):
        raise InputError(f"bake_texture: texture size {th}x{tw} must lie in [8, 16384]")
    check_allocation("texture", (th, tw, 3 + 3 + 3 + 3), 8, "lower the texture size")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if len(f) == 0:
        raise InputError("bake_texture: the mesh has no faces")
    vn = vertex_normals(v, f)
    fid, bary = _texel_map(mesh, (th, tw))
    covered = fid >= 0
    if not covered.any():
        raise InputError("bake_texture: no texel is covered by the atlas")
    ff = f[fid[covered]]
    b = bary[covered]
    pos = np.einsum("ij,ijk->ik", b, v[ff])
    nrm = np.einsum("ij,ijk->ik", b, vn[ff])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    if depth_tolerance is None:
        e = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)
        depth_tolerance = 2.0 * float(np.median(e))
    acc = np.zeros((len(pos), 3))
    wsum = np.zeros(len(pos))
    for k, (cam, img) in enumerate(zip(cameras, images)):
        check_cancelled(cancelled)
        if not isinstance(cam, Camera):
            raise InputError(f"bake_texture: camera {k} is not a core.camera.Camera")
        im = rgb_image(img, cam, f"bake_texture: image {k}")
        if not np.all(np.isfinite(im)):
            raise InputError(f"bake_texture: image {k} contains NaN or inf")
        if masks is not None:
            mk = np.asarray(masks[k], dtype=bool)
            if mk.shape != (cam.height, cam.width):
                raise InputError(f"bake_texture: mask {k} has shape {mk.shape}")
        else:
            mk = np.zeros((1, 1), bool)
        zbuf, _, _ = rasterize(mesh, cam)
        _accumulate(pos, nrm, cam.R, cam.t, cam.K, cam.model == "orthographic", cam.center,
                    zbuf, np.ascontiguousarray(im), mk, float(depth_tolerance),
                    float(angle_power), float(min_cos), acc, wsum)
        report(progress, 0.9 * (k + 1) / len(cameras), f"baked view {k + 1}/{len(cameras)}")
    seen = wsum > 0
    tex = np.zeros((th, tw, 3), np.float32)
    filled = np.zeros((th, tw), bool)
    rows, cols = np.nonzero(covered)
    tex[rows[seen], cols[seen]] = (acc[seen] / wsum[seen, None]).astype(np.float32)
    filled[rows[seen], cols[seen]] = True
    coverage = float(seen.mean())
    tex, filled = dilate(tex, filled, padding)
    report(progress, 1.0, "texture baked")
    return tex, filled, coverage


def sample_texture(texture, st):
    """Bilinear lookup of a texture at texture coordinates ``st`` (N, 2) -> (N, C) float32."""
    tex = np.asarray(texture, dtype=np.float32)
    th, tw = tex.shape[:2]
    x = np.clip(st[:, 0] * tw - 0.5, 0, tw - 1)
    y = np.clip((1.0 - st[:, 1]) * th - 0.5, 0, th - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), tw - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), th - 2)
    a = (x - x0)[:, None]
    b = (y - y0)[:, None]
    return ((1 - b) * ((1 - a) * tex[y0, x0] + a * tex[y0, x0 + 1])
            + b * ((1 - a) * tex[y0 + 1, x0] + a * tex[y0 + 1, x0 + 1])).astype(np.float32)


def render_textured(mesh, texture, camera):
    """Render a UV-mapped, textured mesh from a camera (no shading: the texture's colour).

    Returns
    -------
    image : (H, W, 3) float32
        0 where no surface.
    mask : (H, W) bool
        Pixels covered by the mesh.
    """
    st = _uv_of(mesh)
    _, fid, bary = rasterize(mesh, camera)
    mask = fid >= 0
    f = np.asarray(mesh.faces, dtype=np.int64)[fid[mask]]
    uv = np.einsum("ij,ijk->ik", bary[mask], st[f])
    img = np.zeros((camera.height, camera.width, 3), np.float32)
    img[mask] = sample_texture(texture, uv)
    return img, mask


def write_textured(folder, mesh, texture=None, stem="mesh"):
    """Write a (textured) mesh next to a scan's other outputs.

    Files: ``<stem>.ply`` (binary PLY; per-vertex ``s, t`` texture coordinates, which
    Blender's PLY importer reads as UVs, and the per-vertex attributes such as ``weight`` or
    ``density``); with a texture also ``<stem>_texture.png`` (8-bit sRGB), ``<stem>.obj`` and
    ``<stem>.mtl`` (Wavefront, ``map_Kd`` the PNG). Coordinates are Blender world metres, Z
    up, in both files: import the OBJ with "Up: Z, Forward: Y" to keep them.

    Parameters
    ----------
    folder : str
    mesh : Mesh
        With attributes ``s``, ``t`` when ``texture`` is given.
    texture : (T_h, T_w, 3) float array, optional
        Linear colour.

    Returns
    -------
    list of str
        Names written.
    """
    import io
    import os

    from ..io.atomic import atomic_write_bytes
    from ..io.images import write_png
    names = [f"{stem}.ply"]
    mesh.save(os.path.join(folder, names[0]))
    if texture is None:
        return names
    st = _uv_of(mesh)
    png, mtl, obj = f"{stem}_texture.png", f"{stem}.mtl", f"{stem}.obj"
    write_png(os.path.join(folder, png), np.clip(texture, 0.0, 1.0), srgb=True)
    atomic_write_bytes(os.path.join(folder, mtl), (
        f"# ScanLab baked texture\nnewmtl scanlab_texture\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\n"
        f"illum 1\nmap_Kd {png}\n").encode())
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64) + 1
    rows = [f"# ScanLab textured mesh: Blender world metres, Z up; {len(v)} vertices, "
            f"{len(f)} faces", f"mtllib {mtl}", "o scanlab_mesh"]
    buf = io.StringIO()
    buf.write("\n".join(rows) + "\n")
    np.savetxt(buf, v, fmt="v %.7g %.7g %.7g")
    np.savetxt(buf, st, fmt="vt %.7g %.7g")
    buf.write("usemtl scanlab_texture\ns 1\n")
    np.savetxt(buf, np.repeat(f, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
    atomic_write_bytes(os.path.join(folder, obj), buf.getvalue().encode())
    return names + [png, obj, mtl]
