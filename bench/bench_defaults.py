"""The plain command at the defaults: ``scanlab scan OBJ --rig RIG --method METHOD --out DIR``
with nothing else set, over the zoo (addon/assets.py ZOO), against each family's numbers
(issue 20).

Each run is a fresh ``scanlab scan`` process, exactly as a new user types it (the rig is
fitted to the method as ``scan`` does). Printed and written to ``out/bench_defaults/table.md``
(and ``table.csv``): accuracy (90 % of the points within, % of the bounding-box diagonal),
completeness (share of the true surface within 1 %), the coverage predicted before the capture,
normal error (photometric), camera errors (structure from motion), wall time, CPU seconds of
the process tree and the load average at the start (the machine is shared: the CPU seconds
are the cost that does not depend on the others' load; a quiet 2-core machine takes about
CPU / 1.7 of wall time).

The grid: ``BENCH_DEFAULTS=subset`` (default: one representative object per family's
weakness), ``full`` (every zoo object x every pair in :data:`PAIRS`; hours on 2 cores), or a
comma-separated list of ``object:rig:method``; ``BENCH_DEFAULTS_OUT`` another folder for the
table. Run: ``make bench BENCH=defaults``.
"""

import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.environ.get("BENCH_DEFAULTS_OUT") or os.path.join(ROOT, "out", "bench_defaults")

#: (rig, method) -> the family's numbers at the defaults (issue 20): accuracy bound (% of the
#: diagonal), completeness bound (%), normal error bound (deg), for the table's verdict.
PAIRS = {
    ("stereo", "ssd"): {"acc": 1.0},
    ("stereo", "dp"): {"acc": 1.0},
    ("stereo", "gc_expansion"): {"acc": 1.0},
    ("turntable", "space_carving"): {"acc": 1.5, "comp": 90.0},
    ("turntable", "visual_hull"): {},
    ("turntable", "voxel_coloring"): {"comp": 60.0},
    ("ring", "space_carving"): {"acc": 1.5, "comp": 90.0},
    ("ring", "pmvs"): {"acc": 0.5, "comp": 80.0},
    ("ring", "plane_sweep"): {"acc": 1.0},
    ("structured_light", "phase_shift"): {"acc": 0.1},
    ("laser_sheet", "laser"): {"acc": 0.1},
    ("shadow", "shadow_scan"): {"acc": 0.3},
    ("light_dome", "photometric_stereo"): {"deg": 2.0},
    ("light_dome", "example_based"): {"deg": 5.0},
    ("helmholtz", "helmholtz"): {"deg": 5.0},
    ("orbit", "bundle_adjustment"): {"acc": 1.0},
}

#: One object per weakness and family: what the README's default figures do not show.
SUBSET = (
    ("knot", "stereo", "ssd"),
    ("knot", "stereo", "gc_expansion"),
    ("deep_cup", "turntable", "space_carving"),
    ("cup", "turntable", "space_carving"),
    ("pretzel", "ring", "pmvs"),
    ("gem", "structured_light", "phase_shift"),
    ("pebble", "light_dome", "photometric_stereo"),
    ("glossy", "light_dome", "example_based"),
    ("knot", "orbit", "bundle_adjustment"),
    ("tiny", "laser_sheet", "laser"),
    ("huge", "stereo", "ssd"),
)


def grid():
    spec = os.environ.get("BENCH_DEFAULTS", "subset")
    if spec == "subset":
        return list(SUBSET)
    if spec == "full":
        from scanlab.addon.assets import ZOO
        return [(o, r, m) for o in ZOO for (r, m) in PAIRS]
    return [tuple(item.split(":")) for item in spec.split(",") if item]


def run_one(obj, rig, method, folder):
    out = os.path.join(folder, f"{obj}_{rig}_{method}")
    cmd = [sys.executable, "-m", "scanlab.jobs.cli", "scan", obj, "--rig", rig, "--method",
           method, "--out", out]
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ, SCANLAB_RENDER_LOG="0"))
    text, _ = proc.communicate()
    wall = time.perf_counter() - t0
    cpu = None
    try:
        import resource
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = ru.ru_utime + ru.ru_stime
    except ImportError:
        pass
    row = {"object": obj, "rig": rig, "method": method, "wall_s": round(wall, 1),
           "load": round(load, 1), "status": "ok" if proc.returncode == 0 else "failed",
           "notes": " | ".join(line.strip() for line in text.splitlines()
                               if line.strip().startswith(("coverage:", "rig ", "warning:",
                                                           "note:", "untrustworthy",
                                                           "scanlab: error")))}
    row["_cpu_total"] = cpu
    metrics_path = os.path.join(out, "metrics.json")
    if os.path.exists(metrics_path):
        m = json.load(open(metrics_path))
        surf = m.get("surface") or {}
        if surf:
            row["accuracy_pct"] = round(surf["accuracy_rel"] * 100, 3)
            row["completeness_pct"] = round(surf["completeness"] * 100, 1)
        if m.get("normals"):
            row["normal_deg"] = round(m["normals"]["mean_angle_deg"], 2)
        cams = m.get("cameras") or {}
        for k in ("frames_placed", "rotation_error_deg_mean", "center_error_rel"):
            if k in cams:
                row[k] = cams[k]
        pred = m.get("coverage_predicted")
        if pred:
            row["predicted_pct"] = round(pred["share"] * 100, 1)
        row["trust"] = "; ".join(m.get("trust", {}).get("reasons", [])) or "ok"
        row["capture_s"] = m["timings"].get("capture_s")
        row["reconstruction_s"] = m["timings"].get("reconstruction_s")
    return row, text


def verdict(row):
    target = PAIRS.get((row["rig"], row["method"]))
    if row["status"] != "ok":
        return "failed"
    if not target:
        return "no number"
    misses = []
    if "acc" in target and row.get("accuracy_pct", 1e9) > target["acc"]:
        misses.append(f"acc > {target['acc']} %")
    if "comp" in target and row.get("completeness_pct", 0) < target["comp"]:
        misses.append(f"comp < {target['comp']:.0f} %")
    if "deg" in target and row.get("normal_deg", 1e9) > target["deg"]:
        misses.append(f"> {target['deg']} deg")
    return "meets" if not misses else "misses: " + ", ".join(misses)


def table(rows):
    head = ("| object | rig | method | accuracy | completeness | predicted | other | wall s "
            "(load) | CPU s | verdict |\n|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        other = ""
        if "normal_deg" in r:
            other = f"{r['normal_deg']:.2f} deg"
        if "rotation_error_deg_mean" in r:
            other = (f"{r.get('frames_placed', '?')} placed, rot {r['rotation_error_deg_mean']:.2f} "
                     f"deg")
        acc = f"{r['accuracy_pct']:.2f} %" if "accuracy_pct" in r else ""
        comp = f"{r['completeness_pct']:.1f} %" if "completeness_pct" in r else ""
        pred = f"{r['predicted_pct']:.0f} %" if "predicted_pct" in r else ""
        lines.append(f"| {r['object']} | `{r['rig']}` | `{r['method']}` | {acc} | {comp} | "
                     f"{pred} | {other} | {r['wall_s']:.0f} ({r['load']:.0f}) | "
                     f"{r.get('cpu_s', '')} | {verdict(r)} |")
    return "\n".join(lines)


def main():
    os.makedirs(OUT, exist_ok=True)
    folder = tempfile.mkdtemp(prefix="scanlab-bench-defaults-")
    rows = []
    last_cpu = 0.0
    try:
        for obj, rig, method in grid():
            row, text = run_one(obj, rig, method, folder)
            total = row.pop("_cpu_total")
            if total is not None:
                row["cpu_s"] = round(total - last_cpu, 1)
                last_cpu = total
            rows.append(row)
            print(f"{obj:9s} {rig:17s} {method:19s} {row['status']:6s} "
                  f"acc {row.get('accuracy_pct', '-')} comp {row.get('completeness_pct', '-')} "
                  f"pred {row.get('predicted_pct', '-')} deg {row.get('normal_deg', '-')} "
                  f"wall {row['wall_s']} s cpu {row.get('cpu_s', '-')} s load {row['load']} "
                  f"-> {verdict(row)}", flush=True)
            if row["status"] != "ok":
                print("   " + text.strip().splitlines()[-1] if text.strip() else "", flush=True)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    md = table(rows)
    with open(os.path.join(OUT, "table.md"), "w", encoding="utf-8") as f:
        f.write(md + "\n")
    keys = sorted({k for r in rows for k in r})
    with open(os.path.join(OUT, "table.csv"), "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    print()
    print(md)
    print(f"\nwritten to {OUT}/table.md and table.csv")


if __name__ == "__main__":
    main()
