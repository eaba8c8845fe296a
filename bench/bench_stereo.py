"""Two-view stereo against OpenCV on the Middlebury pairs, side by side in one run.

    .venv/bin/python -m bench.bench_stereo [--methods ssd,sgm,...] [--quick] [--repeats N]

Prints, for each pair, the bad-pixel rate (non-occluded and all; t = 1 px, Adirondack and
Motorcycle 2 px; a pixel without an estimate counts as bad) and the time (best of
``--repeats`` runs, compilation excluded) of each of our methods next to OpenCV StereoBM
(9x9), StereoSGBM (5x5, P1 = 600, P2 = 2400, uniqueness 5, speckle 100/2, LR check 1; the
settings of tests/data/README.md), the same StereoSGBM with ScanLab's background fill of its
holes, and StereoSGBM in its fastest mode (3-way, uniqueness 10, no speckle filter: the
settings of issue 22), with the same disparity ranges (16/32/64/64/64, Motorcycle 64).

The pairs are those of tests/data and one no method was tuned on: Middlebury 2014
Motorcycle at quarter size (741x500) from scikit-image (``skimage.data.stereo_motorcycle``;
scored over every pixel with ground truth). Then ``sgm`` against the faster StereoSGBM on
each pair, interleaved run for run, and the speed of ``ssd`` against StereoBM at the same
window (9) and range (128) on Motorcycle upscaled to 1482x1000. The load average is printed
with the figures: the machine is shared.
"""

import argparse
import os
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))

import numpy as np  # noqa: E402

DATA = ROOT / "tests" / "data"
PAIRS = (  # name, folder (None: scikit-image), right image, threshold, number of disparities
    ("Tsukuba", "middlebury-tsukuba", "right.png", 1.0, 16),
    ("Venus", "middlebury-venus", "right.png", 1.0, 32),
    ("Teddy", "middlebury-teddy", "right.png", 1.0, 64),
    ("Cones", "middlebury-cones", "right.png", 1.0, 64),
    ("Adirondack", "middlebury-adirondack", "right.png", 2.0, 64),
    ("Adirondack-exp", "middlebury-adirondack", "right_exposure.png", 2.0, 64),
    ("Motorcycle", None, None, 2.0, 64),
)

#: Our methods and the parameters they are benchmarked with (the registry defaults otherwise).
METHODS = {
    "ssd": {},
    "sad": {},
    "ncc": {},
    "census": {},
    "sgm": {},
    "dp": {},
    "coarse_to_fine": {},
    "variational": {},
    "gc_expansion": {},
    "gc_swap": {},
}
#: Methods timed once (tens of seconds a pair).
SLOW = ("gc_expansion", "gc_swap", "variational")


def load_pair(folder, right):
    """{left, right, gt, nonocc} of a tests/data folder, or of scikit-image's Motorcycle
    (folder None: every pixel with ground truth is scored)."""
    if folder is not None:
        from scanlab.core.stereo.evaluate import load_middlebury
        return load_middlebury(DATA / folder, right=right)
    import skimage.data
    left, right, gt = skimage.data.stereo_motorcycle()
    known = np.isfinite(gt)
    return {"left": left.astype(np.float32) / 255.0, "right": right.astype(np.float32) / 255.0,
            "gt": np.where(known, gt, np.nan).astype(np.float32), "nonocc": known}


def _load():
    try:
        return "load average %.1f %.1f %.1f" % os.getloadavg()
    except OSError:
        return "load average unknown"


def _u8(img):
    return np.clip(np.round(np.asarray(img) * 255.0), 0, 255).astype(np.uint8)


def opencv_bm(left, right, nd, block=9):
    import cv2
    bm = cv2.StereoBM_create(numDisparities=nd, blockSize=block)
    gl = cv2.cvtColor(_u8(left), cv2.COLOR_RGB2GRAY) if left.ndim == 3 else _u8(left)
    gr = cv2.cvtColor(_u8(right), cv2.COLOR_RGB2GRAY) if right.ndim == 3 else _u8(right)
    t0 = time.perf_counter()
    d = bm.compute(gl, gr)
    t = time.perf_counter() - t0
    return _fix(d), t


def opencv_sgbm(left, right, nd, fast=False):
    """StereoSGBM with the settings of tests/data/README.md, or (``fast``) in 3-way mode with
    the settings of issue 22. Returns (disparity with NaN holes, seconds)."""
    import cv2
    if fast:
        sg = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=5, P1=600,
                                   P2=2400, uniquenessRatio=10,
                                   mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    else:
        sg = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=5, P1=600,
                                   P2=2400, uniquenessRatio=5, speckleWindowSize=100,
                                   speckleRange=2, disp12MaxDiff=1)
    bl = np.ascontiguousarray(_u8(left)[:, :, ::-1])
    br = np.ascontiguousarray(_u8(right)[:, :, ::-1])
    t0 = time.perf_counter()
    d = sg.compute(bl, br)
    t = time.perf_counter() - t0
    return _fix(d), t


def _fix(d):
    d = d.astype(np.float32) / 16.0
    d[d < 0] = np.nan
    return d


def _score(d, data, t):
    from scanlab.core.stereo.evaluate import evaluate
    e = evaluate(d, data["gt"], data["nonocc"], t)
    return 100 * e["bad_nonocc"], 100 * e["bad_all"]


def _best(run, repeats):
    """(result, best time in s) of ``repeats`` calls of ``run() -> (result, seconds)``."""
    best = None
    for _ in range(max(1, repeats)):
        out, s = run()
        best = (out, s) if best is None or s < best[1] else (best[0], min(best[1], s))
    return best


def _ours(meth, params, data, nd):
    def run():
        t0 = time.perf_counter()
        d = meth.pair(data["left"], data["right"], 0, nd - 1, params)
        return d, time.perf_counter() - t0
    return run


def run_pairs(methods, pairs=PAIRS, repeats=3, out=sys.stdout):
    """Score every method on every pair; returns {pair: {method: (nonocc %, all %, s)}}."""
    from scanlab.core import registry
    from scanlab.core.stereo.postprocess import fill_occlusions
    table = {}
    for name, folder, right, t, nd in pairs:
        data = load_pair(folder, right)
        row = {}
        d, s = _best(lambda: opencv_bm(data["left"], data["right"], nd), repeats)
        row["StereoBM"] = _score(d, data, t) + (s,)
        d, s = _best(lambda: opencv_sgbm(data["left"], data["right"], nd), repeats)
        row["StereoSGBM"] = _score(d, data, t) + (s,)
        t0 = time.perf_counter()
        f = fill_occlusions(d, "background")
        row["StereoSGBM+fill"] = _score(f, data, t) + (s + time.perf_counter() - t0,)
        d, s = _best(lambda: opencv_sgbm(data["left"], data["right"], nd, fast=True), repeats)
        row["StereoSGBM-3way"] = _score(d, data, t) + (s,)
        t0 = time.perf_counter()
        f = fill_occlusions(d, "background")
        row["SGBM-3way+fill"] = _score(f, data, t) + (s + time.perf_counter() - t0,)
        for m in methods:
            try:
                meth = registry.get(m)
            except Exception as err:  # noqa: BLE001 - a method another engineer has not landed
                print(f"  ({m}: {err})", file=out)
                continue
            params = meth.resolve(METHODS.get(m, {}))
            d, s = _best(_ours(meth, params, data, nd), 1 if m in SLOW else repeats)
            row[m] = _score(d, data, t) + (s,)
        table[name] = row
        h, w = data["gt"].shape
        print(f"{name} {w}x{h} (bad-{t:g}, {nd} disparities; {_load()})", file=out)
        for k, (a, b, s) in row.items():
            print(f"  {k:16s} nonocc {a:6.2f} %   all {b:6.2f} %   {s * 1000:8.1f} ms", file=out)
        out.flush()
    return table


def sgm_against_sgbm(pairs=PAIRS, repeats=5, out=sys.stdout):
    """sgm (defaults) against both StereoSGBM settings, interleaved run for run, best of
    ``repeats``; returns {pair: (sgm s, SGBM s, SGBM 3-way s)}."""
    from scanlab.core import registry
    meth = registry.get("sgm")
    params = meth.resolve(METHODS["sgm"])
    res = {}
    print(f"sgm against StereoSGBM, best of {repeats} interleaved runs ({_load()}):", file=out)
    for name, folder, right, t, nd in pairs:
        data = load_pair(folder, right)
        ts = [[], [], []]
        for _ in range(repeats):
            ts[0].append(_ours(meth, params, data, nd)()[1])
            ts[1].append(opencv_sgbm(data["left"], data["right"], nd)[1])
            ts[2].append(opencv_sgbm(data["left"], data["right"], nd, fast=True)[1])
        a, b, c = (min(x) for x in ts)
        res[name] = (a, b, c)
        print(f"  {name:15s} sgm {a * 1000:7.1f} ms  SGBM {b * 1000:7.1f} ms ({a / b:4.2f}x)  "
              f"SGBM-3way {c * 1000:7.1f} ms ({a / c:4.2f}x)", file=out)
        out.flush()
    print(f"  ({_load()})", file=out)
    return res


def speed(repeats=5, out=sys.stdout):
    """ssd vs StereoBM on a >= 1 megapixel gray pair, same window (9) and range (128):
    scikit-image's Motorcycle upscaled twice (1482x1000)."""
    import cv2
    from scanlab.core import registry
    data = load_pair(None, None)
    gray = [cv2.cvtColor(data[k], cv2.COLOR_RGB2GRAY) for k in ("left", "right")]
    L, R = (cv2.resize(g, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC) for g in gray)
    nd = 128
    ssd = registry.get("ssd")
    p = ssd.resolve({"window": 9})
    ssd.pair(L, R, 0, nd - 1, p)                       # compile / warm up
    opencv_bm(L, R, nd)
    t_ours, t_bm = [], []
    for _ in range(repeats):                           # interleaved, best of each
        t0 = time.perf_counter()
        ssd.pair(L, R, 0, nd - 1, p)
        t_ours.append(time.perf_counter() - t0)
        t_bm.append(opencv_bm(L, R, nd)[1])
    a, b = min(t_ours), min(t_bm)
    print(f"speed: {L.shape[1]}x{L.shape[0]} ({L.size / 1e6:.2f} MP), window 9, {nd} disparities,"
          f" ssd at its defaults: ssd {a * 1000:.0f} ms, StereoBM {b * 1000:.0f} ms, ratio "
          f"{a / b:.2f}x (target <= 2x; {_load()})", file=out)
    return a, b


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default=",".join(METHODS),
                    help="comma-separated registry names (default: all stereo methods)")
    ap.add_argument("--quick", action="store_true",
                    help="leave out the slow methods (" + ", ".join(SLOW) + ")")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per method (best kept)")
    ap.add_argument("--pairs", default="", help="comma-separated pair names (default: all: "
                    + ", ".join(p[0] for p in PAIRS) + ")")
    ap.add_argument("--no-speed", action="store_true", help="skip the megapixel speed run")
    args, _ = ap.parse_known_args(argv)
    pairs = tuple(p for p in PAIRS if not args.pairs or p[0] in args.pairs.split(","))
    import numba
    print(f"numba threads: {numba.get_num_threads()}; {_load()}")
    methods = [m for m in args.methods.split(",") if m and not (args.quick and m in SLOW)]
    # warm up the JIT on a small pair so compilation is not timed
    from scanlab.core import registry
    from scanlab.core.stereo.evaluate import load_middlebury
    warm = load_middlebury(DATA / "middlebury-tsukuba")
    for m in methods:
        try:
            meth = registry.get(m)
            meth.pair(warm["left"][:64, :96], warm["right"][:64, :96], 0, 15,
                      meth.resolve(dict(METHODS.get(m, {}), check_rectified=False)))
        except Exception as err:  # noqa: BLE001
            print(f"  ({m}: not run: {err})")
    run_pairs(methods, pairs, repeats=args.repeats)
    if "sgm" in methods:
        sgm_against_sgbm(pairs, repeats=max(3, args.repeats))
    if not args.no_speed:
        speed()


if __name__ == "__main__":
    main()
