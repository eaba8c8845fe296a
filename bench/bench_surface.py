"""Surfaces side by side with Open3D (when installed) on the same inputs, in one run.

- ICP point-to-plane from 10 deg / 5 % misalignment of two scans of an asymmetric object;
- screened Poisson on 200 k noisy oriented samples of a torus at the same depth;
- TSDF integration of depth maps (per depth map) at the same resolution.

``python -m bench surface``. Open3D is a bench peer only; without it our figures are printed
alone with a note. numba compilation is excluded (warm-up on a small input first).
"""

import time

import numpy as np

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.metrics import accuracy_completeness
from scanlab.core.surface import icp, poisson_reconstruct, tsdf_fuse
from scanlab.core.surface._common import diagonal, rigid, rodrigues, rotation_angle_deg, transform_points
from tests.scenes.surface import (bumpy_object, render_textured_sphere, scan_of, torus_points)


def _o3d():
    try:
        import open3d as o3d
        return o3d
    except Exception as err:  # ImportError, or a missing system library (libusb, libGL)
        print(f"  note: Open3D not available ({type(err).__name__}: {err}); our figures alone")
        return None


def _timed(fn, repeat=1):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _icp_case():
    """Two scans of the asymmetric bumpy object, the second moved by a known misalignment.

    Returns
    -------
    diag : float
        Bounding-box diagonal of the object (metres).
    target : (N, 3) float64
        The first scan.
    source : (M, 3) float64
        The second scan moved by ``misalignment``.
    misalignment : (4, 4) float64
        10 deg about a skew axis and 5 % of the diagonal.
    """
    pts, nrm = bumpy_object(150_000)
    diag = diagonal(pts)
    target = pts[scan_of(pts, nrm, [1.0, 0.0, 0.3])]
    scan_b = pts[scan_of(pts, nrm, [0.7071, 0.7071, 0.3])]
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    misalignment = rigid(rodrigues(np.radians(10) * axis),
                         0.05 * diag * np.array([0.6, 0.64, -0.48]))
    return diag, target, transform_points(misalignment, scan_b), misalignment


def _pose_error(transform, misalignment, diag):
    """Rotation (deg) and translation (fraction of ``diag``) left of ``misalignment`` after
    ``transform``, as printed."""
    E = np.asarray(transform) @ misalignment
    return (f"rot err {rotation_angle_deg(E[:3, :3]):.5f} deg  "
            f"trans err {np.linalg.norm(E[:3, 3]) / diag:.2e} diag")


def _open3d_icp(o3d, source, target, misalignment, diag, t_ours, point_to_plane):
    """Open3D's ICP on the same clouds at two maximum correspondence distances (10 and 30 %
    of the diagonal), with the time ratio to ours (``t_ours``, seconds)."""
    reg = o3d.pipelines.registration
    if point_to_plane:
        estimation, iterations, note = reg.TransformationEstimationPointToPlane(), 60, \
            " (incl. target normals)"
    else:
        estimation, iterations, note = reg.TransformationEstimationPointToPoint(), 200, ""
    for frac in (0.1, 0.3):
        def run():
            s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
            tg = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
            if point_to_plane:
                tg.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(12))
            return reg.registration_icp(s, tg, frac * diag, np.eye(4), estimation,
                                        reg.ICPConvergenceCriteria(max_iteration=iterations))

        t2, r2 = _timed(run, repeat=2)
        print(f"  open3d : {t2 * 1000:7.0f} ms{note}  "
              f"{_pose_error(r2.transformation, misalignment, diag)}  "
              f"rmse {r2.inlier_rmse / diag:.2e} diag  (max corr. distance {frac * 100:.0f} % "
              f"diag)  ratio ours/open3d {t_ours / t2:.2f}x")


def bench_icp(o3d):
    print("ICP point-to-plane, two scans of an asymmetric object, 10 deg / 5 % misalignment")
    diag, A, Bm, M = _icp_case()
    icp(Bm[:3000], A[:3000])  # warm-up (numba)
    print(f"  source {len(Bm)} points, target {len(A)} points")
    t, res = _timed(lambda: icp(Bm, A), repeat=2)
    print(f"  ours   : {t * 1000:7.0f} ms (incl. target normals)  "
          f"{_pose_error(res.transform, M, diag)}  rmse {res.rmse / diag:.2e} diag  "
          f"iters {res.iterations}")
    if o3d is not None:
        _open3d_icp(o3d, Bm, A, M, diag, t, point_to_plane=True)


def bench_icp_point_to_point(o3d):
    """Point-to-point on the same clouds: ours (closest point on the target surface, boundary
    rejection, Anderson acceleration) against Open3D's point-to-point (nearest samples)."""
    print("ICP point-to-point, same clouds, 10 deg / 5 % misalignment")
    diag, A, Bm, M = _icp_case()
    icp(Bm[:3000], A[:3000], method="point_to_point")  # warm-up
    t, res = _timed(lambda: icp(Bm, A, method="point_to_point"), repeat=2)
    print(f"  ours   : {t * 1000:7.0f} ms  {_pose_error(res.transform, M, diag)}  "
          f"rmse {res.rmse / diag:.2e} diag  iters {res.iterations}")
    if o3d is not None:
        _open3d_icp(o3d, Bm, A, M, diag, t, point_to_plane=False)


def _torus_error(v, major, minor):
    ring = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2) - major
    return np.abs(np.sqrt(ring ** 2 + v[:, 2] ** 2) - minor)


def bench_poisson(o3d, depth=8):
    major, minor = 0.4, 0.15
    diag = float(np.linalg.norm([2 * (major + minor), 2 * (major + minor), 2 * minor]))
    pts, nrm = torus_points(200_000, major, minor, noise=5e-4 * diag, normal_noise_deg=5, seed=1)
    surf, _ = torus_points(400_000, major, minor, seed=2)
    print(f"Poisson, 200 k noisy oriented torus samples (0.05 % diag, 5 deg), depth {depth}")
    poisson_reconstruct(pts[:2000], nrm[:2000], depth=5)  # warm-up (numba)

    def figures(v):
        e = _torus_error(v, major, minor)
        ac = accuracy_completeness(v, surf, diag, threshold=0.01)
        return (f"90 % within {np.quantile(e, 0.9) / diag * 100:.3f} % diag, "
                f"completeness@1% {ac['completeness'] * 100:.1f} %, {len(v)} vertices")

    t, (mesh, info) = _timed(lambda: poisson_reconstruct(pts, nrm, depth=depth, return_grid=True))
    print(f"  ours   : {t:6.2f} s  ({info['iterations']} PCG iterations)  {figures(mesh.vertices)}")
    if o3d is None:
        return
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.normals = o3d.utility.Vector3dVector(nrm)
    t2, (m2, _) = _timed(lambda: o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pc, depth=depth, scale=1.1))
    v2 = np.asarray(m2.vertices)
    print(f"  open3d : {t2:6.2f} s  {figures(v2)}")
    print(f"  ratio ours/open3d: {t / t2:.2f}x")


def bench_tsdf(o3d, resolution=256):
    r = 0.5
    cams, views = [], []
    for k in range(3):
        a = 2 * np.pi * k / 3 + 0.3
        Rm, t = look_at([2 * np.cos(a), 2 * np.sin(a), 0.6], [0, 0, 0])
        cam = Camera(f"c{k}", 640, 480, intrinsics(640, 480, 600), Rm, t)
        cams.append(cam)
        views.append(render_textured_sphere(cam, r))
    depths = [v[2] for v in views]
    images = [v[0] for v in views]
    diag = 2 * r * np.sqrt(3)
    lo, hi = np.full(3, -0.6), np.full(3, 0.6)
    vs = 1.2 / resolution
    trunc = 4 * vs
    print(f"TSDF, 3 depth maps 640x480 of a sphere, {resolution}^3 voxels over 1.2 m, colour")
    tsdf_fuse(depths[:1], cams[:1], images[:1], resolution=32)  # warm-up (numba)
    # our per-map integration time: fuse n maps minus the extraction (measured with 0 maps)
    t1, _ = _timed(lambda: tsdf_fuse(depths[:1], cams[:1], images[:1], voxel_size=vs,
                                     bounds=(lo + trunc + vs, hi - trunc - vs), truncation=trunc,
                                     return_volume=True), repeat=2)
    t3, (mesh, _) = _timed(lambda: tsdf_fuse(depths, cams, images, voxel_size=vs,
                                             bounds=(lo + trunc + vs, hi - trunc - vs),
                                             truncation=trunc, return_volume=True), repeat=2)
    per_map = (t3 - t1) / 2
    e = np.abs(np.linalg.norm(mesh.vertices, axis=1) - r)
    print(f"  ours   : {per_map * 1000:7.0f} ms per depth map (total with marching cubes "
          f"{t3:.2f} s)  90 % within {np.quantile(e, 0.9) / diag * 100:.3f} % diag, "
          f"{len(mesh.vertices)} vertices")
    if o3d is None:
        return
    integ = o3d.pipelines.integration
    rgbds = []
    for cam, d, im in zip(cams, depths, images):
        depth = o3d.geometry.Image(np.nan_to_num(d, nan=0.0).astype(np.float32))
        color = o3d.geometry.Image(np.ascontiguousarray((np.clip(im, 0, 1) * 255).astype(np.uint8)))
        rgbds.append(o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, depth, depth_scale=1.0, depth_trunc=100.0, convert_rgb_to_intensity=False))
    K = cams[0].K
    intr = o3d.camera.PinholeCameraIntrinsic(640, 480, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    extr = [np.vstack([np.hstack([c.R, c.t[:, None]]), [0, 0, 0, 1]]) for c in cams]

    def run(n):
        vol = integ.UniformTSDFVolume(length=1.2, resolution=resolution, sdf_trunc=trunc,
                                      color_type=integ.TSDFVolumeColorType.RGB8,
                                      origin=np.array([-0.6, -0.6, -0.6]))
        t0 = time.perf_counter()
        for k in range(n):
            vol.integrate(rgbds[k], intr, extr[k])
        return time.perf_counter() - t0, vol

    best = np.inf
    for _ in range(2):
        tt, vol = run(3)
        best = min(best, tt / 3)
    m2 = vol.extract_triangle_mesh()
    e2 = np.abs(np.linalg.norm(np.asarray(m2.vertices), axis=1) - r)
    print(f"  open3d : {best * 1000:7.0f} ms per depth map (UniformTSDFVolume, RGB8)"
          f"  90 % within {np.quantile(e2, 0.9) / diag * 100:.3f} % diag, {len(e2)} vertices")
    print(f"  ratio ours/open3d: {per_map / best:.2f}x")


def main():
    o3d = _o3d()
    if o3d is not None:
        print(f"  peer: Open3D {o3d.__version__}")
    bench_icp(o3d)
    bench_icp_point_to_point(o3d)
    bench_tsdf(o3d)
    bench_poisson(o3d)


if __name__ == "__main__":
    main()
