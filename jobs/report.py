"""Figures and the HTML report: colour maps, error maps and a table per section.

A report is a list of sections; each section has a title, a text, figures (PNG files written
beside the report) and a table (list of dicts). ``make demo`` writes one; later families add
their own sections.
"""

import html
import os

import numpy as np

from ..core.io.images import linear_to_srgb, write_png


def colorize(values, lo=None, hi=None, invalid=(0.0, 0.0, 0.0)):
    """(H, W) values -> (H, W, 3) float32 in [0, 1] with OpenCV's turbo colour map.

    NaN / inf get ``invalid``; ``lo`` / ``hi`` default to the 1st / 99th percentile."""
    import cv2
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    if not ok.any():
        return np.tile(np.asarray(invalid, np.float32), v.shape + (1,))
    lo = np.percentile(v[ok], 1) if lo is None else lo
    hi = np.percentile(v[ok], 99) if hi is None else hi
    t = np.clip((np.where(ok, v, lo) - lo) / max(hi - lo, 1e-12), 0, 1)
    rgb = cv2.applyColorMap(np.round(t * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1]
    out = rgb.astype(np.float32) / 255.0
    out[~ok] = invalid
    return out


def error_image(err, threshold, known):
    """Error map: black unknown, green (small) through yellow to red (>= 4x threshold)."""
    e = np.clip(np.nan_to_num(np.asarray(err, np.float64), nan=4 * threshold) / (4 * threshold), 0, 1)
    img = np.zeros(e.shape + (3,), np.float32)
    img[..., 0] = np.clip(2 * e, 0, 1)
    img[..., 1] = np.clip(2 - 2 * e, 0, 1)
    img[~known] = 0
    return img


def save_figure(folder, name, image, linear=False):
    """Write a figure PNG (``linear`` images get the sRGB curve); returns its relative path."""
    os.makedirs(os.path.join(folder, "figures"), exist_ok=True)
    rel = f"figures/{name}.png"
    img = np.asarray(image, np.float32)
    write_png(os.path.join(folder, rel), linear_to_srgb(img) if linear else img)
    return rel


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def write_report(path, title, sections, intro=""):
    """Write the HTML report.

    Parameters
    ----------
    sections : list of dict
        Each with ``title``, optional ``text``, ``figures`` (list of (caption, relative png
        path)) and ``table`` (list of dicts with the same keys).
    """
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;margin:2em;max-width:1200px}"
             "figure{display:inline-block;margin:0 1em 1em 0;text-align:center}"
             "img{image-rendering:pixelated;width:320px;border:1px solid #ccc}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
             "padding:3px 8px;text-align:right}th{background:#eee}td:first-child{text-align:left}"
             "</style></head><body>", f"<h1>{html.escape(title)}</h1>"]
    if intro:
        parts.append(f"<p>{intro}</p>")
    for sec in sections:
        parts.append(f"<h2>{html.escape(sec['title'])}</h2>")
        if sec.get("text"):
            parts.append(f"<p>{sec['text']}</p>")
        for caption, rel in sec.get("figures", []):
            parts.append(f"<figure><img src='{html.escape(rel)}' alt='{html.escape(caption)}'>"
                         f"<figcaption>{html.escape(caption)}</figcaption></figure>")
        table = sec.get("table")
        if table:
            keys = list(table[0])
            parts.append("<table><tr>" + "".join(f"<th>{html.escape(k)}</th>" for k in keys) + "</tr>")
            for row in table:
                parts.append("<tr>" + "".join(f"<td>{_fmt(row.get(k, ''))}</td>" for k in keys) + "</tr>")
            parts.append("</table>")
    parts.append("</body></html>")
    from ..core.io.atomic import atomic_write_bytes
    atomic_write_bytes(path, "\n".join(parts).encode("utf-8"))
    return path


def splat(points, camera, colors=None, radius=1):
    """A picture of a point set seen by ``camera``: nearest point per pixel (z-buffer).

    Parameters
    ----------
    points : (N, 3) world points
    camera : core.camera.Camera
    colors : (N, 3) in [0, 1], optional
        Default: shaded by depth (near bright).
    radius : int
        Each point covers a (2 radius + 1)^2 block, so sparse results stay visible.

    Returns
    -------
    (H, W, 3) float32 image, white background.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    h, w = camera.height, camera.width
    img = np.ones((h, w, 3), np.float32)
    if len(pts) == 0:
        return img
    uv, z = camera.project(pts)
    ok = np.all(np.isfinite(uv), axis=1) & (z > 0)
    uv, z = uv[ok], z[ok]
    if colors is None:
        zn = (z - z.min()) / max(np.ptp(z), 1e-12)
        cols = np.repeat((0.85 - 0.7 * zn)[:, None], 3, axis=1).astype(np.float32)
    else:
        cols = np.asarray(colors, np.float32).reshape(-1, 3)[ok]
    ui, vi = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    zbuf = np.full(h * w, np.inf)
    owner = np.full(h * w, -1, np.int64)
    for du in range(-radius, radius + 1):
        for dv in range(-radius, radius + 1):
            u, v = ui + du, vi + dv
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            idx = v[inside] * w + u[inside]
            zi = z[inside]
            np.minimum.at(zbuf, idx, zi)
            win = zbuf[idx] == zi
            owner[idx[win]] = np.flatnonzero(inside)[win]
    have = owner >= 0
    img.reshape(-1, 3)[have] = cols[owner[have]]
    return img


def normals_image(normals, mask=None):
    """(H, W, 3) unit normals -> RGB picture (n + 1) / 2, white outside ``mask``."""
    n = np.asarray(normals, np.float32)
    img = np.clip((n + 1.0) / 2.0, 0, 1)
    if mask is not None:
        img[~mask] = 1.0
    return img
