"""Multi-baseline stereo and plane sweep with fusion: the issue's figures, side by side.

Run: ``NUMBA_CACHE_DIR=.cache/numba .venv/bin/python bench/bench_mvs_sweep.py [OUT_DIR]``
(default ``out/bench``) or ``make bench BENCH=mvs_sweep``.

1. Multi-baseline on a repetitive texture (5 cameras, 160x120, stripes of 5.8 px, image noise
   0.03): bad pixels of ``multibaseline`` against two-view ``ssd`` and OpenCV StereoSGBM
   on each pair with the same reference view; the Okutomi-Kanade figure (SSD per
   baseline and their sum vs inverse depth at one pixel) saved as ``OUT_DIR/sssd_curves.png``.
2. ``plane_sweep`` with fusion on the textured sphere with a pit seen by 24 ring cameras at
   320x240: accuracy (90 % of points within) and completeness at 1 % of the bounding-box
   diagonal, time (wall and CPU: the machine is shared).
"""

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from scanlab.core import registry  # noqa: E402
from scanlab.core.io.images import write_png  # noqa: E402
from scanlab.core.metrics import accuracy_completeness  # noqa: E402
from tests.scenes.stereo_array import array_capture  # noqa: E402
from scanlab.core.multiview.multibaseline import baseline_curves  # noqa: E402
from tests.scenes.multiview import SpherePit, synthetic_capture  # noqa: E402


def _timed(fn):
    fn()  # warm-up: compiles the kernels
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def _bad(disp, gt, mask, threshold):
    return 100.0 * float(np.mean(~(np.abs(disp - gt)[mask] <= threshold)))


def _u8(img):
    g = img.mean(axis=2) if img.ndim == 3 else img
    return np.clip(g * 255.0 / max(1e-6, float(g.max())), 0, 255).astype(np.uint8)


def multibaseline_table():
    cap = array_capture(baseline=0.12, noise=0.03)
    ref = cap.cameras[0]
    gt = cap.gt(ref.name, "depth")
    mask = cap.gt(ref.name, "mask")
    f, b = ref.K[0, 0], 0.12
    gt_disp = f * b / gt
    mb = registry.get("multibaseline")
    res, wall, _ = _timed(lambda: mb.run(cap, mb.resolve({})))
    rows = [("multibaseline (5 cameras)", f * b / res.depth, wall)]
    ssd = registry.get("ssd")
    p = ssd.resolve({})
    p["check_rectified"] = False
    for k in (1, 2, 4):
        pair = gt_disp * k
        lo = int(np.floor(np.nanmin(pair[mask]))) - 2
        hi = int(np.ceil(np.nanmax(pair[mask]))) + 2
        L, R = cap.image(0), cap.image(k)
        d, wall, _ = _timed(lambda: ssd.pair(L, R, lo, hi, p))
        rows.append((f"ssd, baseline {k}b", d / k, wall))
        # OpenCV on the same pair: disparities shifted so the range starts at 0
        n = 16 * int(np.ceil((hi - lo + 1) / 16))
        Lg, Rg = _u8(L), _u8(R)
        sg = cv2.StereoSGBM_create(minDisparity=lo, numDisparities=n, blockSize=5,
                                   P1=8 * 25, P2=32 * 25, uniquenessRatio=5)
        out, wall, _ = _timed(lambda: sg.compute(Lg, Rg))
        d = out.astype(np.float32) / 16.0
        d[out <= (lo - 1) * 16] = np.nan
        rows.append((f"OpenCV StereoSGBM, baseline {k}b", d / k, wall))
    print("Bad pixels over the ball (no estimate = bad), thresholds in pixels of the "
          "shortest baseline b (0.25 = 1 px of the longest baseline 4b):")
    print(f"  {'method':<32} {'> 0.1 px':>9} {'> 0.25 px':>10} {'> 0.5 px':>9} {'> 1 px':>8} "
          f"{'time':>9}")
    for name, d, wall in rows:
        rates = [_bad(d, gt_disp, mask, t) for t in (0.1, 0.25, 0.5, 1.0)]
        print(f"  {name:<32} {rates[0]:8.1f}% {rates[1]:9.1f}% {rates[2]:8.1f}% {rates[3]:7.1f}% "
              f"{1000 * wall:7.0f} ms")
    return cap


def curves_figure(cap, path):
    ref = cap.cameras[0]
    ys, xs = np.nonzero(cap.gt(ref.name, "mask"))
    x, y = int(xs.mean()), int(ys.mean())
    zetas, ssd, sssd, baselines = baseline_curves(cap, (x, y), step=0.25, min_depth=2.0,
                                                  max_depth=5.0)
    true = 1.0 / cap.gt(ref.name, "depth")[y, x]
    Wp, Hp, pad = 720, 120, 50
    curves = list(ssd) + [sssd]
    labels = [f"SSD, baseline {b:.2f} m" for b in baselines] + ["SSSD (sum)"]
    img = np.full((pad + len(curves) * (Hp + 20), Wp + 2 * pad, 3), 255, np.uint8)
    colors = [(200, 120, 0), (0, 150, 0), (0, 110, 220), (160, 0, 160), (0, 0, 0)]

    def xpix(z):
        return int(pad + (z - zetas[0]) / (zetas[-1] - zetas[0]) * Wp)
    for i, (c, lab) in enumerate(zip(curves, labels)):
        top = pad // 2 + i * (Hp + 20)
        v = (c - c.min()) / max(1e-12, float(c.max() - c.min()))
        pts = np.stack([[xpix(z) for z in zetas], top + Hp - (v * Hp).astype(int)], axis=1)
        cv2.rectangle(img, (pad, top), (pad + Wp, top + Hp), (200, 200, 200), 1)
        cv2.line(img, (xpix(true), top), (xpix(true), top + Hp), (0, 0, 255), 1)
        cv2.polylines(img, [pts.astype(np.int32)], False, colors[i % len(colors)], 2)
        cv2.putText(img, lab, (pad + 6, top + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    colors[i % len(colors)], 1, cv2.LINE_AA)
    cv2.putText(img, f"inverse depth {zetas[0]:.2f} .. {zetas[-1]:.2f} 1/m (red: truth)",
                (pad, img.shape[0] - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                cv2.LINE_AA)
    # cv2 draws BGR; write_png takes RGB floats in [0, 1]
    write_png(path, img[:, :, ::-1].astype(np.float32) / 255.0)
    print(f"Okutomi-Kanade figure (pixel {x}, {y}): {path}")


def plane_sweep_ring():
    cap = synthetic_capture(SpherePit(pit_radius=0.5), rings=((24, 30.0),), width=320,
                            height=240)
    m = registry.get("plane_sweep")
    t, c = time.perf_counter(), time.process_time()
    res = m.run(cap, m.resolve({}))
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    r = accuracy_completeness(res.points, cap.surface_points(), cap.diagonal)
    print(f"plane_sweep + fusion, 24 views of 320x240: accuracy {100 * r['accuracy_rel']:.2f} % "
          f"of the diagonal (issue: < 1 %), completeness at 1 % {100 * r['completeness']:.1f} %, "
          f"{r['points']} points, {wall:.1f} s wall, {cpu:.1f} s CPU "
          f"(load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


def main(out=os.path.join("out", "bench")):
    os.makedirs(out, exist_ok=True)
    cap = multibaseline_table()
    curves_figure(cap, os.path.join(out, "sssd_curves.png"))
    plane_sweep_ring()


if __name__ == "__main__":
    main(*sys.argv[1:2])
