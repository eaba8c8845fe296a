"""Photometric methods: speed and accuracy on numpy-rendered scenes, side by side with plain
numpy / scipy baselines on the same input (``python -m bench photometric``).

Figures: photometric stereo on 1024x1024 x 12 lights (target < 0.5 s on 2 cores) against a
numpy pseudo-inverse; Poisson integration at 512x512 (target < 1 s), its multigrid-CG solver
against sparse LU (nested dissection, and scipy's default ``spsolve``); Frankot-Chellappa;
accuracy of every method on its synthetic scene. Run on a quiet machine: the figures are
wall-clock times on 2 cores.
"""

import os
import time

os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".cache",
                                                      "numba"))

import numpy as np  # noqa: E402


#: CPU time (all threads of this process) of the best run of the last :func:`_best`: on a
#: shared, overloaded machine the wall clock waits for other processes, CPU time does not.
_last_cpu = [np.nan]


def _best(fn, repeat=3):
    out, best = None, np.inf
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall = time.perf_counter() - t
        if wall < best:
            best, _last_cpu[0] = wall, time.process_time() - c
    return best, out


def _row(label, seconds, extra=""):
    print(f"  {label:<46} {seconds * 1000:9.1f} ms  (cpu {_last_cpu[0] * 1000:7.1f} ms)  {extra}",
          flush=True)


def bench_lambertian():
    from tests.scenes import photometric as S
    from scanlab.core.photometric.lambertian import angular_error, photometric_stereo
    from scanlab.core.photometric.lights import dome_stack

    print("photometric stereo, 1024x1024, 12 suns (sphere fills 66 % of the frame)")
    cap = S.lambertian_sphere(1024, 12)
    I, L, _ = dome_stack(cap)
    m = cap.gt("cam", "mask")
    gt = cap.gt("cam", "normals")
    photometric_stereo(I[:, :64, :64], L, m[:64, :64] | True)  # compile / load cache
    for w in ("none", "shadow", "robust"):
        t, (n, a, v) = _best(lambda: photometric_stereo(I, L, m, weighting=w))
        _row(f"scanlab photometric_stereo weighting={w}", t,
             f"mean error {np.nanmean(angular_error(n, gt, m)):.3f} deg")
    full = np.ones_like(m)
    t, _ = _best(lambda: photometric_stereo(I, L, full, weighting="shadow"))
    _row("scanlab shadow, every pixel (1,048,576)", t)

    S_ = L.direction * (L.strength / np.pi)[:, None]

    def numpy_pinv():
        G = np.linalg.pinv(S_) @ I[:, m]
        rho = np.linalg.norm(G, axis=0)
        return G / np.maximum(rho, 1e-12), rho
    t, (G, _) = _best(numpy_pinv)
    n = np.zeros(m.shape + (3,))
    n[m] = G.T
    _row("numpy pinv(L) @ I (no shadow handling)", t,
         f"mean error {np.nanmean(angular_error(n, gt, m)):.3f} deg")


def bench_integrate():
    from tests.scenes import photometric as S
    from scanlab.core.photometric.integrate import align_depth, integrate_normals

    print("depth from normals, 512x512")
    for label, model, full in (("sphere, orthographic", "orthographic", False),
                               ("sphere, perspective", "perspective", False),
                               ("bumpy plane, every pixel", "orthographic", True)):
        if full:
            cam = S.top_down_camera(512, 1.0)
            depth, _, nrm = S.heightfield_gbuffer(cam, S.DEFAULT_BUMPS, 1.0)
            unit = float(np.nanmax(depth) - np.nanmin(depth))
            what = "of the relief"
        else:
            cam = S.top_down_camera(512, 1.1, model=model, height=8.0)
            depth, _, nrm = S.sphere_gbuffer(cam, (0, 0, 0), 1.0)
            unit, what = 1.0, "of the radius"
        mask = np.isfinite(depth)
        nrm = np.where(mask[..., None], nrm, 0)
        for method in ("poisson", "frankot_chellappa"):
            t, z = _best(lambda: integrate_normals(nrm, mask, cam, method), 2)
            za = align_depth(z, depth, mask, cam.model == "perspective")
            e = np.abs(za - depth)[mask]
            _row(f"scanlab {method:<18} {label}", t,
                 f"max {100 * e.max() / unit:.4f} %, "
                 f"rms {100 * np.sqrt(np.mean(e ** 2)) / unit:.4f} "
                 f"% {what} ({int(mask.sum())} px)")
    _spsolve_baseline()


def _spsolve_baseline():
    """The least-squares system of the full 512x512 bumpy plane (every pixel unknown, the same
    matrix and right-hand side ``integrate`` builds) solved by scipy: ``spsolve`` (SuperLU,
    COLAMD order) and sparse LU in our nested-dissection order, against ``solve_laplacian``
    (multigrid-preconditioned CG); plus a Frankot-Chellappa numpy FFT of the same gradients.
    Depth errors against the true relief after removing the free offset. (Unpreconditioned
    scipy ``cg`` took 55 s here under load 20, so it is left out.)"""
    import scipy.sparse.linalg as spla
    from tests.scenes import photometric as S
    from scanlab.core.photometric.integrate import (align_depth, nested_dissection,
                                                    normals_to_camera, poisson_system,
                                                    solve_laplacian)
    n = 512
    cam = S.top_down_camera(n, 1.0)
    depth, _, nrm = S.heightfield_gbuffer(cam, S.DEFAULT_BUMPS, 1.0)
    mask = np.isfinite(depth)
    unit = float(np.nanmax(depth) - np.nanmin(depth))
    print(f"the same Poisson system, full {n}x{n} mask ({int(mask.sum())} unknowns), solvers "
          "side by side")
    nc = normals_to_camera(np.where(mask[..., None], nrm, 0), cam)
    t_build, (A, b, pix) = _best(lambda: poisson_system(nc, mask, cam), 2)
    _row("scanlab poisson_system (build the matrix)", t_build)
    py, px = np.divmod(pix, n)

    def report(label, t, x):
        z = np.full(n * n, np.nan)
        z[pix] = x
        za = align_depth(z.reshape(n, n), depth, mask, False)
        e = np.abs(za - depth)[mask]
        _row(label, t, f"max {100 * e.max() / unit:.4f} %, rms "
             f"{100 * np.sqrt(np.mean(e ** 2)) / unit:.4f} % of the relief")

    t, x = _best(lambda: solve_laplacian(A, b, py, px, mask), 2)
    report("scanlab solve_laplacian (multigrid-CG)", t, x)
    perm = nested_dissection(mask)
    inv = np.empty(len(perm), np.int64)
    inv[perm] = np.arange(len(perm))
    Ap = A.tocsc()[perm][:, perm].tocsc()
    t, x = _best(lambda: spla.splu(Ap, permc_spec="NATURAL",
                                   options=dict(SymmetricMode=True)).solve(b[perm])[inv], 1)
    report("scipy splu, nested-dissection order", t, x)
    Acsc = A.tocsc()
    t, x = _best(lambda: spla.spsolve(Acsc, b), 1)
    report("scipy spsolve (SuperLU, default COLAMD order)", t, x)
    # Frankot-Chellappa in plain numpy on the same (orthographic) gradients
    nz = np.minimum(nc[..., 2], -0.05)
    p = -(nc[..., 0] / cam.K[0, 0]) / nz
    q = -(nc[..., 1] / cam.K[1, 1]) / nz
    pe, qe = np.zeros_like(p), np.zeros_like(q)
    pe[:, :-1] = 0.5 * (p[:, :-1] + p[:, 1:])
    qe[:-1, :] = 0.5 * (q[:-1, :] + q[1:, :])

    def fc_numpy():
        wx = 2 * np.pi * np.fft.fftfreq(n)[None, :]
        wy = 2 * np.pi * np.fft.fftfreq(n)[:, None]
        dx, dy = np.exp(1j * wx) - 1, np.exp(1j * wy) - 1
        den = np.abs(dx) ** 2 + np.abs(dy) ** 2
        den[0, 0] = 1.0
        Z = (np.conj(dx) * np.fft.fft2(pe) + np.conj(dy) * np.fft.fft2(qe)) / den
        Z[0, 0] = 0.0
        return np.real(np.fft.ifft2(Z)).ravel()[pix]
    t, x = _best(fc_numpy, 2)
    report("numpy Frankot-Chellappa (FFT) of the same gradients", t, x)


def bench_calibration():
    from tests.scenes import photometric as S
    from scanlab.core.photometric.calibration import calibrate_lights
    from scanlab.core.photometric.lights import LightArrays

    print("chrome-sphere calibration, 12 suns, spheres of ~58 px radius in 256x256")
    for model in ("perspective", "orthographic"):
        cap = S.chrome_scene(256, 12, model=model)
        t, (L, info) = _best(lambda: calibrate_lights(cap))
        true = LightArrays.from_dicts(cap.meta["true_lights"])
        ang = np.degrees(np.arccos(np.clip(np.sum(L.direction * true.direction, 1), -1, 1)))
        _row(f"scanlab calibrate_lights {model}", t,
             f"direction error max {ang.max():.3f} mean {ang.mean():.3f} deg, strength error "
             f"max {100 * np.abs(L.strength / true.strength - 1).max():.2f} %")


def bench_example_based():
    from scanlab.core import registry
    from tests.scenes import photometric as S
    from scanlab.core.photometric.lambertian import angular_error

    print("glossy bumpy plane (Blinn-Phong ks 0.5, m 30), 12 suns, 256x448 with reference sphere")
    cap = S.bumpy_plane(256, 12, cast_shadows=False, brdf="blinn_phong", ks=0.5,
                        shininess=30.0, reference_sphere=True, elevation=(30.0, 65.0))
    gt, m = cap.gt("cam", "normals"), cap.gt("cam", "mask")
    for name, over in (("example_based", {}), ("photometric_stereo", {"weighting": "shadow"}),
                       ("photometric_stereo", {"weighting": "none"}),
                       ("photometric_stereo", {"weighting": "robust"})):
        meth = registry.get(name)
        p = meth.resolve({"integration": "none", **over})
        meth.run(cap, p)
        t, r = _best(lambda: meth.run(cap, p), 2)
        e = angular_error(r.normals, gt, m)
        _row(f"scanlab {name} {over or ''}", t, f"mean error {np.nanmean(e):.2f} deg, "
             f"median {np.nanmedian(e):.2f}")


def bench_helmholtz():
    from scanlab.core import registry
    from scanlab.core.metrics import worst_view_cosine
    from tests.scenes import photometric as S
    from scanlab.core.photometric.lambertian import angular_error

    meth = registry.get("helmholtz")
    p = meth.resolve({})
    print(f"Helmholtz: textured glossy bumpy sphere, 6 cameras, 7 reciprocal pairs, "
          f"{p['n_depths']} depths, window {p['window']}")
    cap = S.helmholtz_scene(128, 3)
    meth.run(cap, p)
    t, r = _best(lambda: meth.run(cap, p), 1)
    cam = cap.camera()
    gd, gn, m = cap.gt(cam.name, "depth"), cap.gt(cam.name, "normals"), cap.gt(cam.name, "mask")
    vis = worst_view_cosine(cam.backproject(gd), gn, [c.center for c in cap.cameras])
    near, far = r.extras["depth_range"]
    en = angular_error(r.normals, gn, m)
    ed = np.abs(r.depth - gd) / (far - near)
    for label, sel in (("all object pixels", m), ("seen by all (n.v > 0.2)", m & (vis > 0.2))):
        _row(f"scanlab helmholtz, {label}", t,
             f"normal mean {np.nanmean(en[sel]):.2f} median {np.nanmedian(en[sel]):.2f} deg; "
             f"depth mean {100 * np.nanmean(ed[sel]):.3f} median {100 * np.nanmedian(ed[sel]):.3f} "
             f"% of range ({int(sel.sum())} px)")


def main():
    import numba
    print(f"numba threads: {numba.get_num_threads()}; load average "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    bench_lambertian()
    bench_integrate()
    bench_calibration()
    bench_example_based()
    bench_helmholtz()


if __name__ == "__main__":
    main()
