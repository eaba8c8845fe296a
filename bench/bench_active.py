"""Active rigs: capture throughput in Cycles (``python -m bench active``).

Renders per second of each active rig's images at 320x240 (the issue's size for the laser
sweep), measured on a short capture of each rig (``SCANLAB_BENCH_FRAMES`` frames of the
swept rigs, default 20; the structured-light and ToF rigs render their fixed sequences), and
the projected time of a 200-frame laser sweep against the issue's 5 minutes. There is no peer
renderer to run side by side: the figure is Cycles itself, with the rigs' settings (no
denoising, the laser rig direct light only). Wall clock and CPU time (all render threads) are
both printed: on a loaded machine the wall clock waits for other processes, and CPU time / 2
is what a quiet 2-core machine takes.
"""

import json
import os
import shutil
import tempfile
import time

os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".cache",
                                                      "numba"))

SIZE = (320, 240)
SWEEP = 200
TARGET_S = 300.0


def _rigs(frames):
    return [("laser_sheet", {"steps": frames}), ("shadow", {"steps": frames}),
            ("structured_light", {}), ("spacetime", {"patterns": max(1, frames // 2)}),
            ("tof", {})]


def measure(kind, settings, size=SIZE, samples=None):
    """(frames, wall seconds, cpu seconds) of the images of one capture of ``kind``."""
    from scanlab.addon import assets, rigs
    from scanlab.addon.capture import capture_rig
    from scanlab.addon.scene import reset_scene
    reset_scene()
    target = assets.build_asset("sphere")
    extra = {} if samples is None else {"samples": samples}
    root = rigs.add_rig(kind, target, resolution_x=size[0], resolution_y=size[1], **settings,
                        **extra)
    tmp = tempfile.mkdtemp(prefix="scanlab-bench-active-")
    try:
        c0 = time.process_time()
        folder = capture_rig(root, os.path.join(tmp, "capture"))
        cpu = time.process_time() - c0
        with open(os.path.join(folder, "capture.json")) as f:
            meta = json.load(f)["meta"]
        t = meta["timings"]
        # CPU of the images only: scale the capture's CPU by the images' share of its wall time
        share = t["images_s"] / max(t["total_s"], 1e-9)
        return int(meta["frames"]), float(t["images_s"]), cpu * share
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main():
    frames = int(os.environ.get("SCANLAB_BENCH_FRAMES", "20"))
    print(f"  Cycles CPU, {SIZE[0]}x{SIZE[1]}, each rig's default samples; load "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)
    print(f"  {'rig':<18} {'frames':>6} {'wall s':>8} {'fps':>7} {'cpu s':>8} "
          f"{'fps (cpu / 2)':>14}", flush=True)
    laser_fps = None
    for kind, settings in _rigs(frames):
        n, wall, cpu = measure(kind, settings)
        fps_cpu = n / max(cpu / 2.0, 1e-9)
        print(f"  {kind:<18} {n:6d} {wall:8.2f} {n / wall:7.2f} {cpu:8.2f} {fps_cpu:14.2f}",
              flush=True)
        if kind == "laser_sheet":
            laser_fps = (n / wall, fps_cpu)
    if laser_fps:
        print(f"  {SWEEP}-frame laser sweep at {SIZE[0]}x{SIZE[1]}: {SWEEP / laser_fps[0]:.0f} s "
              f"wall here, {SWEEP / laser_fps[1]:.0f} s from CPU time (target {TARGET_S:.0f} s)",
              flush=True)


if __name__ == "__main__":
    main()
