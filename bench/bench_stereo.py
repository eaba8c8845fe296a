"""Two-view stereo against OpenCV on the Middlebury pairs, side by side in one run.

    .venv/bin/python -m bench.bench_stereo [--methods ssd,dp,...] [--quick]

Prints, for each pair, the bad-pixel rate (non-occluded and all; t = 1 px, Adirondack 2 px;
invalid pixels count as bad) and the time of each of our methods next to OpenCV StereoBM
(9x9) and StereoSGBM (5x5, P1 = 600, P2 = 2400, uniqueness 5, speckle 100/2, LR check 1),
with the same disparity ranges (16/32/64/64/64), then the speed of ``ssd`` against StereoBM at
the same window (9) and range (128) on Adirondack upscaled to 1440x994 (1.4 megapixels).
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
PAIRS = (  # name, folder, right image, threshold, number of disparities
    ("Tsukuba", "middlebury-tsukuba", "right.png", 1.0, 16),
    ("Venus", "middlebury-venus", "right.png", 1.0, 32),
    ("Teddy", "middlebury-teddy", "right.png", 1.0, 64),
    ("Cones", "middlebury-cones", "right.png", 1.0, 64),
    ("Adirondack", "middlebury-adirondack", "right.png", 2.0, 64),
    ("Adirondack-exp", "middlebury-adirondack", "right_exposure.png", 2.0, 64),
)

#: Our methods and the parameters they are benchmarked with (the registry defaults otherwise).
METHODS = {
    "ssd": {},
    "sad": {},
    "ncc": {},
    "census": {},
    "dp": {},
    "coarse_to_fine": {},
    "variational": {},
    "gc_expansion": {},
    "gc_swap": {},
}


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


def opencv_sgbm(left, right, nd):
    import cv2
    sg = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=5, P1=600, P2=2400,
                               uniquenessRatio=5, speckleWindowSize=100, speckleRange=2,
                               disp12MaxDiff=1)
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


def run_pairs(methods, pairs=PAIRS, out=sys.stdout):
    """Score every method on every pair; returns {pair: {method: (nonocc %, all %, s)}}."""
    from scanlab.core import registry
    from scanlab.core.stereo.evaluate import load_middlebury
    table = {}
    for name, folder, right, t, nd in pairs:
        data = load_middlebury(DATA / folder, right=right)
        row = {}
        d, s = opencv_bm(data["left"], data["right"], nd)
        row["StereoBM"] = _score(d, data, t) + (s,)
        d, s = opencv_sgbm(data["left"], data["right"], nd)
        row["StereoSGBM"] = _score(d, data, t) + (s,)
        for m in methods:
            try:
                meth = registry.get(m)
            except Exception as err:  # noqa: BLE001 - a method another engineer has not landed
                print(f"  ({m}: {err})", file=out)
                continue
            params = meth.resolve(METHODS.get(m, {}))
            t0 = time.perf_counter()
            d = meth.pair(data["left"], data["right"], 0, nd - 1, params)
            s = time.perf_counter() - t0
            row[m] = _score(d, data, t) + (s,)
        table[name] = row
        print(f"{name} (bad-{t:g}, {nd} disparities)", file=out)
        for k, (a, b, s) in row.items():
            print(f"  {k:16s} nonocc {a:6.2f} %   all {b:6.2f} %   {s * 1000:8.1f} ms", file=out)
        out.flush()
    return table


def speed(repeats=5, out=sys.stdout):
    """ssd vs StereoBM on a >= 1 megapixel gray pair, same window (9) and range (128)."""
    import cv2
    from scanlab.core import registry
    from scanlab.core.stereo.evaluate import load_middlebury
    data = load_middlebury(DATA / "middlebury-adirondack", gray=True)
    L = cv2.resize(data["left"], None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    R = cv2.resize(data["right"], None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    nd = 128
    ssd = registry.get("ssd")
    p = ssd.resolve({"window": 9, "check_rectified": False, "fill": "none", "equalize": "none"})
    ssd.pair(L, R, 0, nd - 1, p)                       # compile / warm up
    opencv_bm(L, R, nd)
    t_ours, t_bm = [], []
    for _ in range(repeats):                           # interleaved, best of each
        t0 = time.perf_counter()
        ssd.pair(L, R, 0, nd - 1, p)
        t_ours.append(time.perf_counter() - t0)
        t_bm.append(opencv_bm(L, R, nd)[1])
    a, b = min(t_ours), min(t_bm)
    print(f"speed: {L.shape[1]}x{L.shape[0]} ({L.size / 1e6:.2f} MP), window 9, {nd} disparities:"
          f" ssd {a * 1000:.0f} ms, StereoBM {b * 1000:.0f} ms, ratio {a / b:.2f}x "
          f"(target <= 3x)", file=out)
    return a, b


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default=",".join(METHODS),
                    help="comma-separated registry names (default: all stereo methods)")
    ap.add_argument("--no-speed", action="store_true", help="skip the megapixel speed run")
    args, _ = ap.parse_known_args(argv)
    import numba
    print(f"numba threads: {numba.get_num_threads()}")
    methods = [m for m in args.methods.split(",") if m]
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
    run_pairs(methods)
    if not args.no_speed:
        speed()


if __name__ == "__main__":
    main()
