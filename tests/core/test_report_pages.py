"""The demo report and the batch summary.html in a real browser (headless Chromium): every
image loads, the summary's table sorts by each column (up, then down, empty cells last), and
nothing is written to the console (no script error, no missing file).

Chromium runs a harness page that loads the page under test in an iframe, clicks every column
header and writes what it saw into its own DOM (``--dump-dom``); its console goes to stderr
(``--enable-logging=stderr``). Without a Chromium (Debian: ``apt-get install chromium``) the
tests skip, saying so.
"""

import json
import os
import shutil
import subprocess

import numpy as np
import pytest

from scanlab.core.io.images import write_png

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(n)), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium on this machine "
                                "(Debian: apt-get install chromium)")

_HARNESS = """<!doctype html><html><body><pre id="out">pending</pre>
<iframe id="page" src="%s"></iframe><script>
const frame = document.getElementById('page');
frame.onload = () => {
  const d = frame.contentDocument;
  const out = {images: [...d.images].map(i => [i.getAttribute('src'),
                                              i.complete && i.naturalWidth > 0]),
               sorts: []};
  const table = d.querySelector('table');
  if (table && table.tHead) {
    const ths = [...table.tHead.rows[0].cells];
    ths.forEach((th, col) => {
      const values = () => [...table.tBodies[0].rows].map(r => r.cells[col].textContent.trim());
      th.click(); const up = values();
      th.click(); const down = values();
      out.sorts.push({column: th.textContent, up: up, down: down});
    });
  }
  document.getElementById('out').textContent = JSON.stringify(out);
};
</script></body></html>"""


def _browse(page, tmp_path):
    harness = tmp_path / "harness.html"
    harness.write_text(_HARNESS % os.path.relpath(page, tmp_path), encoding="utf-8")
    res = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--allow-file-access-from-files", "--enable-logging=stderr", "--v=0",
         f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000",
         "--dump-dom", harness.as_uri()], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    start = res.stdout.index('<pre id="out">') + len('<pre id="out">')
    seen = json.loads(res.stdout[start:res.stdout.index("</pre>", start)]
                      .replace("&quot;", '"').replace("&amp;", "&").replace("&lt;", "<")
                      .replace("&gt;", ">"))
    console = [ln for ln in res.stderr.splitlines() if "CONSOLE" in ln]
    return seen, console


def _key(text):
    """The summary's sort key: a number where the cell starts with one, else the text."""
    try:
        return (0, float(text), "")
    except ValueError:
        return (1, 0.0, text.lower())


def _check_sorted(values, descending):
    filled = [v for v in values if v != ""]
    assert values == filled + [""] * (len(values) - len(filled)), values  # empty cells last
    keys = [_key(v) for v in filled]
    numeric = all(k[0] == 0 for k in keys)
    if numeric:
        nums = [k[1] for k in keys]
        assert nums == sorted(nums, reverse=descending), values
    else:
        texts = [v.lower() for v in filled]
        assert texts == sorted(texts, reverse=descending), values


def test_batch_summary_in_a_browser(tmp_path):
    from scanlab.jobs.batch import write_summary
    rng = np.random.default_rng(0)
    results = []
    for i, (obj, method, status) in enumerate((
            ("sphere", "ssd", "done"), ("cup", "census", "done"), ("knot", "sad", "failed"),
            ("bunny", "ncc", "cached"), ("armadillo", "dp", "done"))):
        folder = tmp_path / obj / "stereo" / method
        folder.mkdir(parents=True)
        if status != "failed":
            write_png(str(folder / "preview.png"), rng.random((12, 16, 3)).astype(np.float32))
            write_png(str(folder / "disparity.png"), rng.random((12, 16, 3)).astype(np.float32))
        cap = tmp_path / obj / "stereo" / "capture"
        cap.mkdir()
        write_png(str(cap / "preview.png"), rng.random((12, 16, 3)).astype(np.float32))
        metrics = {} if status == "failed" else {
            "method": method, "rig": "stereo", "params": {"window": 5},
            "timings": {"reconstruction_s": 0.1 * (5 - i)},
            "surface": {"accuracy_rel": [0.012, 0.004, None, 0.1, 0.0009][i],
                        "within_1pct": 0.5 + 0.1 * i}}
        results.append({"object": obj, "rig": "stereo", "method": method, "run": method,
                        "parameters": {"window": 5 + 2 * i}, "status": status,
                        "error": "InputError: no" if status == "failed" else "",
                        "metrics": metrics, "seconds": None if status == "failed" else 2.0 - i,
                        "folder": str(folder)})
    _, page = write_summary(str(tmp_path), results)
    seen, console = _browse(page, tmp_path)
    assert console == []
    # the capture pictures of all five rows and the two pictures of each run that has them
    assert len(seen["images"]) == 5 + 2 * 4
    assert all(ok for _src, ok in seen["images"]), seen["images"]
    columns = [s["column"] for s in seen["sorts"]]
    assert {"object", "method", "status", "surface.accuracy_rel", "timings.reconstruction_s",
            "task_s"} <= set(columns)
    for s in seen["sorts"]:
        if s["column"] == "pictures":
            continue
        _check_sorted(s["up"], descending=False)
        _check_sorted(s["down"], descending=True)
    up = next(s["up"] for s in seen["sorts"] if s["column"] == "surface.accuracy_rel")
    assert up == ["0.0009", "0.004", "0.012", "0.1", ""]  # numeric, not text order


def test_demo_report_in_a_browser(tmp_path):
    from scanlab.jobs.report import colorize, save_figure, write_report
    rng = np.random.default_rng(1)
    figures = [("left image", save_figure(str(tmp_path), "left", rng.random((24, 32, 3)),
                                          linear=True)),
               ("disparity", save_figure(str(tmp_path), "disp",
                                         colorize(rng.random((24, 32)) * 40)))]
    page = write_report(str(tmp_path / "report.html"), "ScanLab demo", [
        {"title": "Stereo", "text": "two views", "figures": figures,
         "table": [{"method": "ssd", "bad 1px": 0.12}, {"method": "census", "bad 1px": 0.08}]}])
    seen, console = _browse(page, tmp_path)
    assert console == []
    assert len(seen["images"]) == 2 and all(ok for _src, ok in seen["images"])
