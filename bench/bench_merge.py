"""``scanlab merge`` side by side with Open3D's multiway registration, in one run.

The same six partial scans of each object (a bumpy blob; a knotted tube of varying girth), each
in a frame of its own 30 deg and 20 % of the diagonal from the truth, no initial alignment:

- ours: :func:`core.surface.merge.register_scans` (FPFH + RANSAC and ICP starts judged by a
  noise-relative overlap, robust ICP per pair, inconsistent pairs rejected, relaxation);
- Open3D 0.20: the multiway-registration recipe of its tutorial on every pair (FPFH +
  ``registration_ransac_based_on_feature_matching``, point-to-plane ICP, information matrix),
  a pose graph (spanning-tree odometry edges, the other pairs as uncertain loop closures) and
  ``global_optimization`` (Levenberg-Marquardt, edge pruning);
- the true poses.

Each set of poses is merged by the same TSDF (ours, 192 voxels: Open3D's TSDF volumes take
RGB-D images, not oriented points), so the accuracy columns differ by the poses only. Times are
the registration's, numba compilation excluded (a warm-up run first). ``python -m bench merge``;
without Open3D our figures are printed alone with a note.
"""

import time

import numpy as np

from scanlab.core.metrics import accuracy_completeness
from scanlab.core.surface._common import diagonal, rigid, rodrigues, rotation_angle_deg, transform_points
from scanlab.core.surface.merge import fuse_posed, register_scans
from tests.scenes.surface import bumpy_object, knot_points, partial_scans


def _o3d():
    try:
        import open3d as o3d
        return o3d
    except Exception as err:  # ImportError, or a missing system library (libusb, libGL)
        print(f"  note: Open3D not available ({type(err).__name__}: {err}); our figures alone")
        return None


def _case(make, n=60000, views=6, deg=30.0, frac=0.2, seed=0):
    pts, nrm = make(n)
    surface, surface_normals = make(200000)
    diag = diagonal(pts)
    dirs = [[np.cos(a), np.sin(a), 0.4 * (-1) ** k]
            for k, a in enumerate(np.linspace(0, 2 * np.pi, views, endpoint=False))]
    scans = partial_scans(pts, nrm, dirs, diag / 150, noise=3e-4 * diag, seed=1)
    rng = np.random.default_rng(seed)
    P, N, truth = [], [], []
    for k, (p, q) in enumerate(scans):
        axis, shift = rng.normal(size=3), rng.normal(size=3)
        M = np.eye(4) if k == 0 else rigid(
            rodrigues(np.radians(deg) * axis / np.linalg.norm(axis)),
            frac * diag * shift / np.linalg.norm(shift))
        P.append(transform_points(M, p))
        N.append(q @ M[:3, :3].T)
        truth.append(np.linalg.inv(M))
    return P, N, truth, surface, surface_normals, diag


def _pose_errors(poses, truth, diag):
    rot, tr, missing = [], [], 0
    for P, T in zip(poses, truth):
        if P is None:
            missing += 1
            continue
        E = np.linalg.inv(T) @ P
        rot.append(rotation_angle_deg(E[:3, :3]))
        tr.append(np.linalg.norm(E[:3, 3]) / diag)
    return max(rot), max(tr), missing


def _open3d_register(o3d, points, normals, voxel):
    """Open3D's multiway registration of the scans (its tutorial's recipe, FPFH + RANSAC for
    the pairs, as the scans have no initial alignment). Returns the poses (scan -> scan 0)."""
    reg = o3d.pipelines.registration
    clouds, downs, feats = [], [], []
    for p, n in zip(points, normals):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        pc.normals = o3d.utility.Vector3dVector(n)
        d = pc.voxel_down_sample(voxel)
        f = reg.compute_fpfh_feature(d, o3d.geometry.KDTreeSearchParamHybrid(
            radius=5 * voxel, max_nn=100))
        clouds.append(pc)
        downs.append(d)
        feats.append(f)
    n = len(points)
    fine = 1.5 * voxel
    graph = reg.PoseGraph()
    odometry = np.eye(4)
    graph.nodes.append(reg.PoseGraphNode(odometry))
    pair_results = {}
    for i in range(n):
        for j in range(i + 1, n):
            ran = reg.registration_ransac_based_on_feature_matching(
                downs[i], downs[j], feats[i], feats[j], True, fine,
                reg.TransformationEstimationPointToPoint(False), 3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                 reg.CorrespondenceCheckerBasedOnDistance(fine)],
                reg.RANSACConvergenceCriteria(100000, 0.999))
            icp = reg.registration_icp(clouds[i], clouds[j], fine, ran.transformation,
                                       reg.TransformationEstimationPointToPlane())
            info = reg.get_information_matrix_from_point_clouds(clouds[i], clouds[j], fine,
                                                                icp.transformation)
            pair_results[i, j] = (icp.transformation, info, icp.fitness)
    # odometry along 0-1-2-...: the tutorial's chain; every other pair an uncertain loop edge
    for i in range(n):
        for j in range(i + 1, n):
            T, info, fit = pair_results[i, j]
            if j == i + 1:
                odometry = T @ odometry  # T maps i into j: the node pose is j -> 0
                graph.nodes.append(reg.PoseGraphNode(np.linalg.inv(odometry)))
                graph.edges.append(reg.PoseGraphEdge(i, j, T, info, uncertain=False))
            else:
                graph.edges.append(reg.PoseGraphEdge(i, j, T, info, uncertain=True))
    option = reg.GlobalOptimizationOption(max_correspondence_distance=fine,
                                          edge_prune_threshold=0.25, reference_node=0)
    reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                            reg.GlobalOptimizationConvergenceCriteria(), option)
    return [np.asarray(node.pose) for node in graph.nodes]


def _row(name, seconds, poses, truth, points, normals, surface, surface_normals, diag):
    rot, tr, missing = _pose_errors(poses, truth, diag)
    mesh = fuse_posed(points, normals, poses)
    ac = accuracy_completeness(mesh.vertices, surface, diag, surface_normals=surface_normals)
    t = f"{seconds:6.1f} s" if seconds is not None else "      -"
    print(f"  {name:8s} {t}  worst pose {rot:7.3f} deg {tr * 100:7.3f} % diag  "
          f"{missing} left out   merged {ac['accuracy_rel'] * 100:.4f} % / "
          f"{ac['completeness'] * 100:.1f} %")


def main():
    o3d = _o3d()
    warm = _case(bumpy_object, n=6000, views=3)
    register_scans(warm[0], warm[1])  # numba compilation outside the timings
    for name, make in (("bumpy blob", bumpy_object), ("knotted tube", knot_points)):
        points, normals, truth, surface, surface_normals, diag = _case(make)
        print(f"{name}: six partial scans, {sum(len(p) for p in points)} points, unknown "
              "poses 30 deg / 20 % of the diagonal apart, 0.03 % noise")
        t0 = time.perf_counter()
        reg = register_scans(points, normals)
        t_ours = time.perf_counter() - t0
        _row("ours", t_ours, reg.poses, truth, points, normals, surface, surface_normals, diag)
        print(f"           loop closure {reg.loop_before['rms_m']:.3g} m -> "
              f"{reg.loop_after['rms_m']:.3g} m; pairs used "
              f"{sum(e['used'] for e in reg.pairs)} of {len(reg.pairs)}")
        if o3d is not None:
            t0 = time.perf_counter()
            poses = _open3d_register(o3d, points, normals, reg.voxel)
            t_o3d = time.perf_counter() - t0
            _row("open3d", t_o3d, poses, truth, points, normals, surface, surface_normals,
                 diag)
            print(f"           time ours/open3d {t_ours / t_o3d:.2f}x")
        _row("truth", None, truth, truth, points, normals, surface, surface_normals, diag)
