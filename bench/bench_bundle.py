"""Bundle adjustment: ScanLab's LM + Schur complement (numba) vs scipy least_squares.

The problem has the size of BAL Ladybug-49 (49 cameras, 7776 points, about 31 800
observations), synthetic: cameras along a path looking at a point cloud, 0.5 px noise, starting
from perturbed cameras and points. Both solvers minimise the same plain least-squares cost
(the BAL camera model: rotation, translation, focal length, k1, k2 per camera) from the same
start; scipy uses method "trf" with ``jac_sparsity`` (finite differences, LSMR), as in the
scipy cookbook "Large-scale bundle adjustment".
"""

import os
import time

os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".cache",
                                                      "numba"))

import numpy as np  # noqa: E402

from scanlab.core.sfm.bundle import bundle_adjust  # noqa: E402
from scanlab.core.sfm.geometry import rodrigues, rotation_to_axis_angle  # noqa: E402
from tests.scenes.sfm import observations, orbit_scene  # noqa: E402


def ladybug_like(seed=0):
    """A synthetic problem of Ladybug-49's size: 49 cameras, 7776 points."""
    sc = orbit_scene(frames=49, points=16000, noise_px=0.5, width=1024, height=768,
                     focal_px=500.0, arc_deg=120.0, seed=seed, min_cos=0.35)
    keep = np.argsort(-np.isfinite(sc.uv[..., 0]).sum(0))[:7776]
    sc.points, sc.uv = sc.points[keep], sc.uv[:, keep]
    # keep a window of 4 consecutive views per point (Ladybug-49 has ~4.1 observations/point)
    rng = np.random.default_rng(seed)
    vis = np.isfinite(sc.uv[..., 0])
    rank = np.cumsum(vis, axis=0)
    start = (rng.random(vis.shape[1]) * np.maximum(vis.sum(0) - 4, 0) + 0.5).astype(int)
    win = vis & (rank > start) & (rank <= start + 4)
    sc.uv[~win] = np.nan
    return sc


def project(params, n_cams, n_pts, cam_idx, pt_idx, cx, cy):
    """BAL-style residual model in numpy for scipy: per camera (w, t, f, k1, k2)."""
    cams = params[:n_cams * 9].reshape(n_cams, 9)
    X = params[n_cams * 9:].reshape(n_pts, 3)
    w = cams[cam_idx, :3]
    th = np.linalg.norm(w, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(th > 0, w / th, 0.0)
    p = X[pt_idx]
    cos, sin = np.cos(th), np.sin(th)
    dot = np.sum(p * k, axis=1, keepdims=True)
    p = cos * p + sin * np.cross(k, p) + dot * (1 - cos) * k + cams[cam_idx, 3:6]
    x = p[:, :2] / p[:, 2:3]
    r2 = np.sum(x * x, axis=1, keepdims=True)
    f, k1, k2 = cams[cam_idx, 6:7], cams[cam_idx, 7:8], cams[cam_idx, 8:9]
    return f * (1 + k1 * r2 + k2 * r2 * r2) * x + np.array([cx, cy])


def main():
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    sc = ladybug_like()
    ci, pi, ob = observations(sc.uv)
    n_c, n_p = len(sc.Rs), len(sc.points)
    rng = np.random.default_rng(1)
    Rs0 = np.array([rodrigues(rng.normal(scale=0.01, size=3)) @ R for R in sc.Rs])
    ts0 = sc.ts + rng.normal(scale=0.02, size=sc.ts.shape)
    X0 = sc.points + rng.normal(scale=0.02, size=sc.points.shape)
    f0 = sc.K[0, 0] * (1 + rng.normal(scale=0.01, size=n_c))
    print(f"problem: {n_c} cameras, {n_p} points, {len(ci)} observations "
          f"(BAL Ladybug-49: 49 / 7776 / 31843)")

    # --- ours (first call compiles; time a second, identical call) ---
    Ks = np.repeat(sc.K[None], n_c, axis=0)
    Ks[:, 0, 0] = Ks[:, 1, 1] = f0
    args = (Rs0, ts0, X0, ci, pi, ob, Ks)
    kw = dict(refine_focal=True, refine_distortion=True, shared_intrinsics=False, huber_px=0.0,
              max_iterations=100, tolerance=1e-10)
    bundle_adjust(*args, **dict(kw, max_iterations=2))
    t0, c0 = time.perf_counter(), time.process_time()
    ours = bundle_adjust(*args, **kw)
    t_ours, c_ours = time.perf_counter() - t0, time.process_time() - c0
    print(f"ours: {t_ours:.2f} s (cpu {c_ours:.2f} s), cost {ours.cost:.6g} after "
          f"{ours.iterations} iterations (compiled before timing)", flush=True)

    # --- scipy: same model, same start, same cost ---
    x0 = np.concatenate([np.concatenate([np.array([rotation_to_axis_angle(R) for R in Rs0]),
                                         ts0, f0[:, None], np.zeros((n_c, 2))], axis=1).ravel(),
                         X0.ravel()])
    cx, cy = sc.K[0, 2], sc.K[1, 2]

    def fun(p):
        return (project(p, n_c, n_p, ci, pi, cx, cy) - ob).ravel()

    A = lil_matrix((2 * len(ci), len(x0)), dtype=int)
    rows = np.arange(len(ci))
    for s in range(9):
        A[2 * rows, ci * 9 + s] = 1
        A[2 * rows + 1, ci * 9 + s] = 1
    for s in range(3):
        A[2 * rows, n_c * 9 + pi * 3 + s] = 1
        A[2 * rows + 1, n_c * 9 + pi * 3 + s] = 1
    t0, c0 = time.perf_counter(), time.process_time()
    sp = least_squares(fun, x0, jac_sparsity=A, x_scale="jac", ftol=1e-8, method="trf",
                       tr_solver="lsmr")
    t_sp, c_sp = time.perf_counter() - t0, time.process_time() - c0
    cost_sp = 0.5 * np.sum(fun(sp.x) ** 2)
    cost_start = 0.5 * np.sum(fun(x0) ** 2)

    print(f"start cost {cost_start:.6g}")
    print(f"{'solver':<34}{'wall s':>10}{'cpu s':>10}{'final cost':>16}{'iterations':>12}")
    print(f"{'scanlab LM + Schur (numba)':<34}{t_ours:>10.2f}{c_ours:>10.2f}{ours.cost:>16.6g}"
          f"{ours.iterations:>12d}")
    print(f"{'scipy least_squares trf+lsmr':<34}{t_sp:>10.2f}{c_sp:>10.2f}{cost_sp:>16.6g}"
          f"{sp.nfev:>12d} (nfev)")
    print(f"speed-up {t_sp / t_ours:.1f}x wall, {c_sp / c_ours:.1f}x cpu; "
          f"cost ratio ours / scipy {ours.cost / cost_sp:.4f}")


if __name__ == "__main__":
    main()
