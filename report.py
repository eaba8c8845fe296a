"""Figures and the HTML report: colour maps, error maps and a table per section.

A report is a list of sections; each section has a title, a text, figures (PNG files written
beside the report) and a table (list of dicts). ``make demo`` writes one; later families add
their own sections.
"""

import html
import os

import numpy as np

from .core.io.images import linear_to_srgb, write_png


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
    from .core.io.atomic import atomic_write_bytes
    atomic_write_bytes(path, "\n".join(parts).encode("utf-8"))
    return path
