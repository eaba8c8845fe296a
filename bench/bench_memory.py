"""Peak memory of the two-view methods against the up-front estimate that refuses a run
(``SCANLAB_MEMORY_LIMIT_MB``, :func:`core.memory.check_run`).

Each run is a fresh process: the method runs once on a tiny pair (numba compiles or loads its
cache), then on the measured pair; the peak is ``ru_maxrss`` after the run minus the resident
size just before it (tracemalloc does not see numba's allocations). ``stereo``: the
:func:`jobs.api.stereo` call on a random colour pair (uint8, H x W x 3, disparity range 0 ..
D - 1); ``reconstruct``: :func:`jobs.api.reconstruct` on the synthetic stereo capture of
``tests/core/test_stereo_synth.py`` written as a capture folder (range from its bounds).
Prints measured MB, bytes per pixel, the estimate and estimate / measured (the estimate must
be above 1 and stays within about 2).
"""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

STEREO_RUN = r"""
import gc, os, sys
import numpy as np
from scanlab.jobs import api
method, H, W, D = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
def pair(h, w, d):
    img = (np.random.default_rng(0).random((h, w + d, 3)) * 255).astype(np.uint8)
    return img[:, d:].copy(), img[:, :w].copy()
api.stereo(*pair(24, 32, 2), method=method, max_disparity=4)
L, R = pair(H, W, D // 2)
gc.collect()
def status(key):  # kB -> bytes
    return 1024 * int(next(l for l in open("/proc/self/status") if l.startswith(key)).split()[1])
open("/proc/self/clear_refs", "w").write("5")  # peak RSS (VmHWM) := current RSS
base = status("VmRSS:")
api.stereo(L, R, method=method, max_disparity=D - 1)
print(status("VmHWM:") - base)
"""

RECONSTRUCT_RUN = r"""
import gc, os, sys, tempfile
sys.path.insert(0, sys.argv[3])
from scanlab.jobs import api
from scanlab.core.capture import CaptureWriter
from tests.core.test_stereo_synth import capture
method, W = sys.argv[1], int(sys.argv[2])
tmp = tempfile.mkdtemp()
def folder(w):
    cap = capture(width=w, height=w * 3 // 4, focal=200.0 * w / 160)
    path = os.path.join(tmp, f"cap{w}")
    with CaptureWriter(path, rig=cap.rig, rig_params=cap.rig_params) as wr:
        for cam in cap.cameras:
            wr.add_camera(cam)
        for i, fr in enumerate(cap.frames):
            wr.add_frame(fr["camera"], cap.image(i), name=fr["camera"])
        wr.set_object("plane", *cap.bounds)
    return path
small, big = folder(64), folder(W)
api.reconstruct(small, method, out=os.path.join(tmp, "o1"))
gc.collect()
def status(key):  # kB -> bytes
    return 1024 * int(next(l for l in open("/proc/self/status") if l.startswith(key)).split()[1])
open("/proc/self/clear_refs", "w").write("5")  # peak RSS (VmHWM) := current RSS
base = status("VmRSS:")
r = api.reconstruct(big, method, out=os.path.join(tmp, "o2"))
peak = status("VmHWM:") - base
e = r["result"].extras
print(peak, e["max_disparity"] - e["min_disparity"] + 1)
"""


def measure(script, *args):
    """Run ``script`` with ``args`` in a fresh interpreter; its last line, split."""
    env = dict(os.environ, SCANLAB_MEMORY_LIMIT_MB="")
    out = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True,
                         text=True, check=True, env=env, cwd=ROOT)
    return out.stdout.split("\n")[-2].split()


def estimate(method, H, W, D, capture=False):
    """The bytes :func:`core.memory.check_run` estimates for the run."""
    from scanlab.core import memory, registry
    from scanlab.core.stereo.pipeline import CAPTURE_BYTES_PER_PIXEL, pair_memory
    work = pair_memory(method, registry.get(method).resolve(), H, W, 0, D - 1)
    if capture:
        work.append(("capture run arrays", H * W * CAPTURE_BYTES_PER_PIXEL))
    return memory.check_run("bench", [(H, W)] * 2, 3, work)


def _row(kind, method, H, W, D, peak):
    est = estimate(method, H, W, D, kind == "reconstruct")
    print(f"{kind:12s} {method:13s} {W:4d}x{H:<4d} D {D:3d}  measured {peak / 2 ** 20:7.1f} MB "
          f"({peak / (H * W):5.0f} B/px)  estimate {est / 2 ** 20:7.1f} MB  ratio "
          f"{est / peak:.2f}", flush=True)


def main():
    os.environ["SCANLAB_MEMORY_LIMIT_MB"] = ""
    for method in ("ssd", "sad", "ncc", "census", "dp", "sgm", "coarse_to_fine", "variational",
                   "gc_expansion"):
        for H, W, D in ((240, 320, 32), (480, 640, 64)):
            _row("stereo", method, H, W, D, int(measure(STEREO_RUN, method, H, W, D)[0]))
    for method in ("ssd", "sgm"):
        for W in (320, 640):
            peak, D = measure(RECONSTRUCT_RUN, method, W, ROOT)
            _row("reconstruct", method, W * 3 // 4, W, int(D), int(peak))


if __name__ == "__main__":
    main()
