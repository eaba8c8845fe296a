"""Deliberate breakages of the core, one a family or more, for ``make mutants``.

Each mutant replaces one exact piece of source text (it must occur exactly once) in one
module of the package and names the tests of its family that should catch it. The text is
replaced as the module is imported (:mod:`tests.mutants.plugin`), so the files on disk stay
as they are; the replaced lines are plain Python (not numba kernels), so the kernels' numba
cache stays valid.
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class Mutant:
    name: str
    module: str   # dotted name under the package, e.g. "core.stereo.local"
    old: str
    new: str
    what: str
    tests: tuple  # pytest arguments: files, ``-k`` expressions


MUTANTS = (
    Mutant("stereo-disparity-off-by-one", "core.stereo.local",
           '    extras["disp_raw"] = disp\n',
           '    disp = disp + 1\n    extras["disp_raw"] = disp\n',
           "window stereo: every disparity one pixel too large",
           ("tests/core/test_stereo.py",)),
    Mutant("stereo-projection-sign", "core.stereo.triangulate",
           "(v - cy) * z / fy", "(cy - v) * z / fy",
           "rectified triangulation: y of each point with the wrong sign",
           ("tests/core/test_stereo.py", "tests/core/test_stereo_synth.py")),
    Mutant("gc-expansion-one-label", "core.stereo.graphcut",
           "        for alpha in range(L):\n",
           "        for alpha in range(min(L, 1)):\n",
           "graph-cut expansion: only the first label's move tried (a skipped pass)",
           ("tests/core/test_graphcut.py",)),
    Mutant("camera-projection-sign", "core.camera",
           "        uv = xy @ self.K[:2, :2].T + self.K[:2, 2]\n",
           "        uv = (xy * [1.0, -1.0]) @ self.K[:2, :2].T + self.K[:2, 2]\n",
           "Camera.project: v with the wrong sign",
           ("tests/core/test_capture.py",)),
    Mutant("multiview-dropped-view", "core.multiview.views",
           "    for cam in capture.cameras:\n",
           "    for cam in capture.cameras[:-1]:\n",
           "volumetric views: the last camera left out",
           ("tests/core/test_multiview.py", "-k", "visual_hull")),
    Mutant("carving-one-pass", "core.multiview.carving",
           "    for p in range(int(max_passes)):\n",
           "    for p in range(min(1, int(max_passes))):\n",
           "space carving: stops after its first pass",
           ("tests/core/test_multiview.py", "-k", "space_carving")),
    Mutant("pmvs-no-expansion", "core.multiview.pmvs",
           '    iters = int(params["iterations"])\n',
           '    iters = 0\n',
           "pmvs: the expansion and filtering passes skipped (seed patches only)",
           ("tests/core/test_pmvs.py", "-k", "true_surface")),
    Mutant("photometric-flipped-normal", "core.photometric.lambertian",
           "    return normals.reshape(h, w, 3), albedo, valid.reshape(h, w)\n",
           "    return -normals.reshape(h, w, 3), albedo, valid.reshape(h, w)\n",
           "photometric stereo: normals flipped",
           ("tests/core/test_photometric.py",)),
    Mutant("chrome-sphere-reflection-sign", "core.photometric.calibration",
           "        l = 2 * np.sum(n * v) * n - v\n",
           "        l = 2 * np.sum(n * v) * n + v\n",
           "chrome-sphere calibration: the reflected ray with the wrong sign of the view vector",
           ("tests/core/test_photometric.py", "-k", "chrome")),
    Mutant("gray-code-off-by-one", "core.active.patterns",
           "    return code, valid, margin\n",
           "    return code + 1, valid, margin\n",
           "Gray-code decoding: every column one too large",
           ("tests/core/test_active.py", "-k", "gray")),
    Mutant("tof-one-way-time", "core.active.tof",
           "    return C * dt / 2.0\n",
           "    return C * dt\n",
           "time of flight: the round trip read as a one-way time",
           ("tests/core/test_active.py", "-k", "tof")),
    Mutant("icp-one-iteration", "core.surface.icp",
           '        max_iterations = 30 if method == "point_to_plane" else 100\n',
           '        max_iterations = 1\n',
           "ICP: stops after one iteration",
           ("tests/core/test_surface_icp.py",)),
    Mutant("poisson-flipped-normals", "core.surface.poisson",
           '    nrm = as_normals(normals, len(pts), "poisson normals")\n',
           '    nrm = -as_normals(normals, len(pts), "poisson normals")\n',
           "Poisson: the input normals flipped",
           ("tests/core/test_surface_poisson.py",)),
    Mutant("bundle-adjustment-skipped", "core.sfm.bundle",
           "    for it in range(1, int(max_iterations) + 1):\n",
           "    for it in range(1, min(1, int(max_iterations)) + 1):\n",
           "bundle adjustment: no iteration (the initial cameras returned)",
           ("tests/core/test_sfm_bundle.py",)),
)

BY_NAME = {m.name: m for m in MUTANTS}
