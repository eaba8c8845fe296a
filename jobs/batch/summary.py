"""The summary of a batch: ``summary.csv`` and ``summary.html``, one row per run, the table
sortable by any column, with the capture's first image and the run's pictures."""

import csv
import html
import io
import os

from .plan import format_value


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (int, float, str, bool)) or v is None:
            out[key] = v
    return out


_FIXED = ("object", "rig", "method", "parameters", "status")


def _rows(results):
    rows = []
    for r in results:
        metrics = {k: v for k, v in (r.get("metrics") or {}).items()
                   if k not in ("method", "rig", "params", "timings")}
        timings = (r.get("metrics") or {}).get("timings", {})
        row = {"object": r["object"], "rig": r["rig"], "method": r["method"],
               "parameters": " ".join(f"{k}={format_value(v)}"
                                      for k, v in r["parameters"].items()),
               "status": r["status"]}
        row.update(_flatten(metrics))
        row.update(_flatten(timings, "timings."))
        row["task_s"] = r.get("seconds")
        row["error"] = r.get("error", "")
        row["folder"] = os.path.join(r["object"], r["rig"], r["run"])
        rows.append(row)
    return rows


def _columns(rows):
    metric_cols = sorted({k for row in rows for k in row} -
                         set(_FIXED) - {"task_s", "error", "folder"})
    metric_cols = [k for k in metric_cols if not k.startswith("timings.")] + \
        [k for k in metric_cols if k.startswith("timings.")]
    return list(_FIXED) + metric_cols + ["task_s", "error", "folder"]


_PICTURES = ("preview.png", "disparity.png", "depth_error.png", "normals.png")

_SORT_JS = """
document.querySelectorAll('th').forEach((th, col) => th.addEventListener('click', () => {
  const body = th.closest('table').tBodies[0], up = th.dataset.up !== '1';
  document.querySelectorAll('th').forEach(h => delete h.dataset.up);
  th.dataset.up = up ? '1' : '0';
  const key = tr => { const t = tr.cells[col].textContent.trim(), n = parseFloat(t);
    return t === '' ? null : (isNaN(n) ? t : n); };
  [...body.rows].sort((a, b) => { const x = key(a), y = key(b);
    if (x === null || y === null) return (x === null) - (y === null);
    const c = typeof x === 'number' && typeof y === 'number' ? x - y
      : String(x).localeCompare(String(y));
    return up ? c : -c; }).forEach(tr => body.appendChild(tr));
}));
"""


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def write_summary(out, results):
    """Write ``out/summary.csv`` and ``out/summary.html`` (a table sortable by any column by a
    click on its header, with the capture's first image and the run's pictures).

    Parameters
    ----------
    out : str
        The plan's output folder.
    results : list of dict
        What :func:`run_plan` returns.

    Returns
    -------
    (str, str)
        The two paths.
    """
    from ...core.io.atomic import atomic_write_bytes
    rows = _rows(results)
    cols = _columns(rows)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _cell(row.get(k)) for k in cols})
    csv_path = os.path.join(out, "summary.csv")
    atomic_write_bytes(csv_path, buf.getvalue().encode("utf-8"))

    n_failed = sum(r["status"] == "failed" for r in rows)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>ScanLab batch</title>",
             "<style>body{font-family:sans-serif;margin:1.5em}table{border-collapse:collapse}"
             "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right;vertical-align:top}"
             "th{background:#eee;cursor:pointer;position:sticky;top:0}"
             "td.t{text-align:left}tr.failed td{background:#fdd}"
             "img{width:96px;image-rendering:pixelated;border:1px solid #ccc;margin:1px}</style>"
             "</head><body><h1>ScanLab batch</h1>",
             f"<p>{len(rows)} runs, {n_failed} failed. Click a column header to sort by it "
             "(again to reverse). Data: <a href='summary.csv'>summary.csv</a>.</p>",
             "<table><thead><tr><th>pictures</th>" +
             "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr></thead><tbody>"]
    for row in rows:
        run_dir = os.path.join(out, row["folder"])
        cap_rel = os.path.join(os.path.dirname(row["folder"]), "capture", "preview.png")
        pics = [cap_rel] if os.path.exists(os.path.join(out, cap_rel)) else []
        pics += [os.path.join(row["folder"], p) for p in _PICTURES
                 if os.path.exists(os.path.join(run_dir, p))]
        imgs = "".join(f"<a href='{html.escape(p)}'><img src='{html.escape(p)}' "
                       f"title='{html.escape(p)}'></a>" for p in pics)
        cells = []
        for c in cols:
            v = row.get(c)
            text = html.escape(_cell(v))
            if c == "folder" and row["status"] != "failed":
                text = f"<a href='{html.escape(row['folder'])}/'>{text}</a>"
            cls = " class='t'" if not isinstance(v, (int, float)) or isinstance(v, bool) else ""
            cells.append(f"<td{cls}>{text}</td>")
        parts.append(f"<tr class='{html.escape(row['status'])}'><td class='t'>{imgs}</td>"
                     + "".join(cells) + "</tr>")
    parts += ["</tbody></table>", f"<script>{_SORT_JS}</script></body></html>"]
    html_path = os.path.join(out, "summary.html")
    atomic_write_bytes(html_path, "\n".join(parts).encode("utf-8"))
    return csv_path, html_path
