"""Bundle adjustment: Levenberg-Marquardt with the sparse Schur complement over the points.

Model (OpenCV convention, pixels)::

    P = R X + t,   x = P_x / P_z,  y = P_y / P_z,   r2 = x^2 + y^2,   d = 1 + k1 r2 + k2 r2^2
    u = f d x + cx,   v = a f d y + cy                 (a = fy / fx, fixed)

Unknowns: per camera a rotation (updated by an angle-axis increment, ``R <- exp([w]_x) R``) and
a translation; optionally the focal length f and the radial distortion k1, k2 (shared by all
cameras, or one set per camera as in the BAL problems); and every point X. The normal equations

    [U   W] [dc]   [-g_c]
    [W^T V] [dp] = [-g_p]

have a block-diagonal V (one 3x3 block per point). The points are eliminated: each V_j is
inverted in numba, the reduced camera system ``S = U - W V^-1 W^T`` (small: 6 to 9 unknowns per
camera) is accumulated point by point in numba and solved densely (Cholesky), and the point
steps follow by back-substitution. A Huber loss on the reprojection error (per observation, in
pixels) is applied by iteratively reweighted least squares.
"""

import time
from dataclasses import dataclass, field

import numba
import numpy as np

from ..errors import InputError
from ..progress import check_cancelled, report
from .geometry import rodrigues


@dataclass
class BundleResult:
    """Refined cameras and points.

    Attributes
    ----------
    Rs : (C, 3, 3), ts : (C, 3)
        World-to-camera rotations and translations.
    points : (P, 3)
        Points (same units as the input translations).
    K : (C, 3, 3)
        Intrinsics of every camera (focal length refined when asked).
    dist : (C, 2)
        Radial distortion (k1, k2) of every camera.
    cost : float
        Final robust cost ``sum rho(|r|^2) / 2`` (pixels^2).
    rms : float
        Root mean square reprojection error per image coordinate (pixels, no loss):
        ``sqrt(mean(r_u^2, r_v^2))``, comparable with the per-coordinate noise level.
    residuals : (M, 2)
        Final reprojection errors in the order of the input observations (pixels).
    iterations : int
    history : list of float
        Cost after each accepted step (the first entry is the initial cost).
    seconds : float
    """

    Rs: np.ndarray
    ts: np.ndarray
    points: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    cost: float
    rms: float
    residuals: np.ndarray
    iterations: int
    history: list = field(default_factory=list)
    seconds: float = 0.0


# --------------------------------------------------------------------------------------------
# numba kernels
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True, nogil=True)
def _project_one(R, t, X, f, a, cx, cy, k1, k2):
    Px = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + t[0]
    Py = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + t[1]
    Pz = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + t[2]
    return Px, Py, Pz


@numba.njit(cache=True, nogil=True)
def _residuals(Rs, ts, X, intr, pp, cam_intr, cam_idx, pt_idx, obs):
    """(M, 2) reprojection errors (pixels): projection minus observation."""
    M = len(cam_idx)
    r = np.empty((M, 2))
    for o in range(M):
        i, j, q = cam_idx[o], pt_idx[o], cam_intr[cam_idx[o]]
        f, k1, k2 = intr[q, 0], intr[q, 1], intr[q, 2]
        Px, Py, Pz = _project_one(Rs[i], ts[i], X[j], f, 0.0, 0.0, 0.0, k1, k2)
        x, y = Px / Pz, Py / Pz
        r2 = x * x + y * y
        d = 1.0 + k1 * r2 + k2 * r2 * r2
        r[o, 0] = f * d * x + pp[i, 0] - obs[o, 0]
        r[o, 1] = pp[i, 2] * f * d * y + pp[i, 1] - obs[o, 1]
    return r


@numba.njit(cache=True, nogil=True)
def _robust(r, huber):
    """Per-observation squared error s, robust cost sum rho(s)/2 and IRLS weights sqrt(rho')."""
    M = len(r)
    sw = np.ones(M)
    cost = 0.0
    d2 = huber * huber
    for o in range(M):
        s = r[o, 0] * r[o, 0] + r[o, 1] * r[o, 1]
        if huber > 0 and s > d2:
            e = np.sqrt(s)
            cost += 2.0 * huber * e - d2
            sw[o] = np.sqrt(huber / e)
        else:
            cost += s
    return 0.5 * cost, sw


@numba.njit(cache=True, nogil=True)
def _linearize(Rs, ts, X, intr, pp, cam_intr, cam_idx, pt_idx, obs, free, shared, sw):
    """Weighted residuals (M, 2), camera-side Jacobians (M, 2, m) and point Jacobians (M, 2, 3).

    Camera-side columns: 3 rotation increment, 3 translation, then the free intrinsics among
    (f, k1, k2) in that order.
    """
    M = len(cam_idx)
    nfree = 0
    for k in range(3):
        if free[k]:
            nfree += 1
    m = 6 + nfree
    r = np.empty((M, 2))
    Jc = np.zeros((M, 2, m))
    Jp = np.empty((M, 2, 3))
    for o in range(M):
        i, j, q = cam_idx[o], pt_idx[o], cam_intr[cam_idx[o]]
        f, k1, k2 = intr[q, 0], intr[q, 1], intr[q, 2]
        a = pp[i, 2]
        R = Rs[i]
        Px, Py, Pz = _project_one(R, ts[i], X[j], f, a, 0.0, 0.0, k1, k2)
        iz = 1.0 / Pz
        x, y = Px * iz, Py * iz
        r2 = x * x + y * y
        d = 1.0 + k1 * r2 + k2 * r2 * r2
        dd = 2.0 * (k1 + 2.0 * k2 * r2)          # d(d)/d(r2) * 2
        w = sw[o]
        r[o, 0] = w * (f * d * x + pp[i, 0] - obs[o, 0])
        r[o, 1] = w * (a * f * d * y + pp[i, 1] - obs[o, 1])
        # d(u, v) / d(x, y)
        a00 = f * (d + x * dd * x)
        a01 = f * x * dd * y
        a10 = a * f * y * dd * x
        a11 = a * f * (d + y * dd * y)
        # d(x, y) / dP
        # dx/dP = (iz, 0, -x iz), dy/dP = (0, iz, -y iz)
        B = np.empty((2, 3))
        B[0, 0] = w * a00 * iz
        B[0, 1] = w * a01 * iz
        B[0, 2] = -w * (a00 * x + a01 * y) * iz
        B[1, 0] = w * a10 * iz
        B[1, 1] = w * a11 * iz
        B[1, 2] = -w * (a10 * x + a11 * y) * iz
        # point: dP/dX = R
        for rr in range(2):
            for c in range(3):
                Jp[o, rr, c] = B[rr, 0] * R[0, c] + B[rr, 1] * R[1, c] + B[rr, 2] * R[2, c]
        # rotation increment: dP/dw = -[R X]_x ;  R X = P - t
        qx, qy, qz = Px - ts[i, 0], Py - ts[i, 1], Pz - ts[i, 2]
        for rr in range(2):
            b0, b1, b2 = B[rr, 0], B[rr, 1], B[rr, 2]
            # -[q]_x = [[0, qz, -qy], [-qz, 0, qx], [qy, -qx, 0]]
            Jc[o, rr, 0] = -b1 * qz + b2 * qy
            Jc[o, rr, 1] = b0 * qz - b2 * qx
            Jc[o, rr, 2] = -b0 * qy + b1 * qx
            Jc[o, rr, 3] = b0
            Jc[o, rr, 4] = b1
            Jc[o, rr, 5] = b2
        c = 6
        if free[0]:
            Jc[o, 0, c] = w * d * x
            Jc[o, 1, c] = w * a * d * y
            c += 1
        if free[1]:
            Jc[o, 0, c] = w * f * r2 * x
            Jc[o, 1, c] = w * a * f * r2 * y
            c += 1
        if free[2]:
            Jc[o, 0, c] = w * f * r2 * r2 * x
            Jc[o, 1, c] = w * a * f * r2 * r2 * y
    return r, Jc, Jp


@numba.njit(cache=True, nogil=True)
def _normal_blocks(r, Jc, Jp, cols, pt_ptr, ncols):
    """Gradient and Hessian blocks: U (n, n) dense, g_c (n,), V (P, 3, 3), g_p (P, 3),
    W (M, m, 3). Observations are sorted by point (``pt_ptr`` is the CSR pointer)."""
    M, _, m = Jc.shape
    P = len(pt_ptr) - 1
    U = np.zeros((ncols, ncols))
    gc = np.zeros(ncols)
    V = np.zeros((P, 3, 3))
    gp = np.zeros((P, 3))
    W = np.empty((M, m, 3))
    for j in range(P):
        for o in range(pt_ptr[j], pt_ptr[j + 1]):
            A = Jc[o]
            B = Jp[o]
            for a in range(m):
                ca = cols[o, a]
                gc[ca] += A[0, a] * r[o, 0] + A[1, a] * r[o, 1]
                for b in range(m):
                    U[ca, cols[o, b]] += A[0, a] * A[0, b] + A[1, a] * A[1, b]
                for b in range(3):
                    W[o, a, b] = A[0, a] * B[0, b] + A[1, a] * B[1, b]
            for a in range(3):
                gp[j, a] += B[0, a] * r[o, 0] + B[1, a] * r[o, 1]
                for b in range(3):
                    V[j, a, b] += B[0, a] * B[0, b] + B[1, a] * B[1, b]
    return U, gc, V, gp, W


@numba.njit(cache=True, nogil=True)
def _inv3(A):
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, k = A[2, 0], A[2, 1], A[2, 2]
    co0 = e * k - f * h
    co1 = f * g - d * k
    co2 = d * h - e * g
    det = a * co0 + b * co1 + c * co2
    out = np.empty((3, 3))
    idet = 1.0 / det
    out[0, 0] = co0 * idet
    out[1, 0] = co1 * idet
    out[2, 0] = co2 * idet
    out[0, 1] = (c * h - b * k) * idet
    out[1, 1] = (a * k - c * g) * idet
    out[2, 1] = (b * g - a * h) * idet
    out[0, 2] = (b * f - c * e) * idet
    out[1, 2] = (c * d - a * f) * idet
    out[2, 2] = (a * e - b * d) * idet
    return out


@numba.njit(cache=True, nogil=True)
def _schur(U, gc, V, gp, W, cols, pt_ptr, lam, dmin, dmax):
    """Damped reduced camera system.

    Returns S (n, n), rhs (n,), Vinv (P, 3, 3) of the damped point blocks, and the damping
    diagonals Dc (n,), Dp (P, 3) (``lam * clip(diag)``)."""
    n = len(gc)
    M, m, _ = W.shape
    P = len(pt_ptr) - 1
    S = U.copy()
    Dc = np.empty(n)
    for a in range(n):
        Dc[a] = lam * min(max(U[a, a], dmin), dmax)
        S[a, a] += Dc[a]
    rhs = -gc.copy()
    Vinv = np.empty((P, 3, 3))
    Dp = np.empty((P, 3))
    Y = np.empty((m, 3))
    for j in range(P):
        Vj = V[j].copy()
        for a in range(3):
            Dp[j, a] = lam * min(max(V[j, a, a], dmin), dmax)
            Vj[a, a] += Dp[j, a]
        Vi = _inv3(Vj)
        Vinv[j] = Vi
        for oa in range(pt_ptr[j], pt_ptr[j + 1]):
            for a in range(m):
                for b in range(3):
                    Y[a, b] = W[oa, a, 0] * Vi[0, b] + W[oa, a, 1] * Vi[1, b] + \
                        W[oa, a, 2] * Vi[2, b]
            for a in range(m):
                rhs[cols[oa, a]] += Y[a, 0] * gp[j, 0] + Y[a, 1] * gp[j, 1] + Y[a, 2] * gp[j, 2]
            for ob in range(pt_ptr[j], pt_ptr[j + 1]):
                for a in range(m):
                    ca = cols[oa, a]
                    for b in range(m):
                        S[ca, cols[ob, b]] -= Y[a, 0] * W[ob, b, 0] + Y[a, 1] * W[ob, b, 1] + \
                            Y[a, 2] * W[ob, b, 2]
    return S, rhs, Vinv, Dc, Dp


@numba.njit(cache=True, nogil=True)
def _back_substitute(dc, gp, W, Vinv, cols, pt_ptr):
    """Point steps dp_j = V_j^-1 (-g_p,j - sum_o W_o^T dc_o)  -> (P, 3)."""
    P = len(pt_ptr) - 1
    M, m, _ = W.shape
    dp = np.empty((P, 3))
    for j in range(P):
        b = -gp[j].copy()
        for o in range(pt_ptr[j], pt_ptr[j + 1]):
            for a in range(m):
                v = dc[cols[o, a]]
                b[0] -= W[o, a, 0] * v
                b[1] -= W[o, a, 1] * v
                b[2] -= W[o, a, 2] * v
        for a in range(3):
            dp[j, a] = Vinv[j, a, 0] * b[0] + Vinv[j, a, 1] * b[1] + Vinv[j, a, 2] * b[2]
    return dp


@numba.njit(cache=True, nogil=True)
def _cholesky_solve(L, b):
    """x with ``L L^T x = b`` for a lower-triangular L (forward then back substitution).

    In numba rather than ``np.linalg.solve``: LAPACK's general solver on a small system costs
    a multi-threaded BLAS call whose threads contend badly on a loaded machine."""
    n = len(b)
    y = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x


@numba.njit(cache=True, nogil=True)
def _apply_rotations(Rs, dw):
    out = np.empty_like(Rs)
    for i in range(len(Rs)):
        out[i] = rodrigues(dw[i]) @ Rs[i]
    return out


# --------------------------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------------------------

def _check_inputs(Rs, ts, points, cam_idx, pt_idx, obs):
    Rs = np.ascontiguousarray(Rs, dtype=np.float64)
    ts = np.ascontiguousarray(ts, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    cam_idx = np.ascontiguousarray(cam_idx, dtype=np.int64)
    pt_idx = np.ascontiguousarray(pt_idx, dtype=np.int64)
    obs = np.ascontiguousarray(obs, dtype=np.float64)
    C, P, M = len(Rs), len(points), len(cam_idx)
    if Rs.shape != (C, 3, 3) or ts.shape != (C, 3) or points.shape != (P, 3):
        raise InputError("bundle_adjust: Rs must be (C, 3, 3), ts (C, 3) and points (P, 3)")
    if pt_idx.shape != (M,) or obs.shape != (M, 2):
        raise InputError("bundle_adjust: cam_idx, pt_idx must be (M,) and obs (M, 2)")
    if C < 2 or P < 3:
        raise InputError(f"bundle_adjust needs at least 2 cameras and 3 points, got {C} and {P}")
    for a, what in ((Rs, "rotations"), (ts, "translations"), (points, "points"),
                    (obs, "observations")):
        if not np.all(np.isfinite(a)):
            raise InputError(f"bundle_adjust: the {what} contain NaN or inf; drop them first")
    if M and (cam_idx.min() < 0 or cam_idx.max() >= C or pt_idx.min() < 0 or pt_idx.max() >= P):
        raise InputError("bundle_adjust: an observation refers to a camera or point that does "
                         "not exist")
    counts = np.bincount(pt_idx, minlength=P)
    if counts.min() < 2:
        raise InputError(f"bundle_adjust: {int((counts < 2).sum())} point(s) are seen in fewer "
                         "than two cameras; drop them before the adjustment")
    return Rs, ts, points, cam_idx, pt_idx, obs


def bundle_adjust(Rs, ts, points, cam_idx, pt_idx, obs, K, dist=None, refine_focal=False,
                  refine_distortion=False, shared_intrinsics=True, huber_px=1.0,
                  max_iterations=50, tolerance=1e-9, fixed_cameras=(), progress=None,
                  cancelled=None):
    """Refine cameras and points by Levenberg-Marquardt on the reprojection error.

    Parameters
    ----------
    Rs : (C, 3, 3), ts : (C, 3)
        Initial world-to-camera poses (``x_cam = R X + t``).
    points : (P, 3)
        Initial points.
    cam_idx, pt_idx : (M,) int
        Camera and point of each observation; every point needs two or more.
    obs : (M, 2)
        Observed pixel coordinates (OpenCV convention, pixels).
    K : (3, 3) or (C, 3, 3)
        Intrinsics; cx, cy and fy / fx stay fixed.
    dist : (2,) or (C, 2), optional
        Initial radial distortion (k1, k2); default zero.
    refine_focal, refine_distortion : bool
        Also estimate f (fx, with fy / fx fixed) and (k1, k2).
    shared_intrinsics : bool
        One focal length and distortion for all cameras (one physical camera); otherwise one set
        per camera (the BAL model).
    huber_px : float
        Huber threshold on the reprojection error (pixels); 0 = plain least squares.
    max_iterations : int
        Maximum number of linearizations.
    tolerance : float
        Stop when a step lowers the cost by less than this fraction, or the step is this small
        relative to the parameters.
    fixed_cameras : sequence of int
        Cameras whose pose stays fixed (fix one to remove the gauge freedom of a rigid motion).

    Returns
    -------
    BundleResult
    """
    t0 = time.perf_counter()
    Rs, ts, X, cam_idx, pt_idx, obs = _check_inputs(Rs, ts, points, cam_idx, pt_idx, obs)
    C, P = len(Rs), len(X)
    K = np.asarray(K, dtype=np.float64)
    Ks = np.broadcast_to(K, (C, 3, 3)).copy() if K.shape == (3, 3) else K.copy()
    if Ks.shape != (C, 3, 3) or not np.all(np.isfinite(Ks)) or np.any(Ks[:, 0, 0] <= 0):
        raise InputError("bundle_adjust: K must be (3, 3) or (C, 3, 3), finite, with fx > 0")
    pp = np.stack([Ks[:, 0, 2], Ks[:, 1, 2], Ks[:, 1, 1] / Ks[:, 0, 0]], axis=1)
    dist0 = np.zeros(2) if dist is None else np.asarray(dist, dtype=np.float64)
    dists = np.broadcast_to(dist0, (C, 2)).copy()
    free = np.array([bool(refine_focal), bool(refine_distortion), bool(refine_distortion)])
    nfree = int(free.sum())
    shared = bool(shared_intrinsics)
    if shared:
        intr = np.array([[Ks[0, 0, 0], dists[0, 0], dists[0, 1]]])
        cam_intr = np.zeros(C, dtype=np.int64)
    else:
        intr = np.concatenate([Ks[:, 0, 0][:, None], dists], axis=1)
        cam_intr = np.arange(C, dtype=np.int64)

    # observations sorted by point -> CSR pointer
    order = np.argsort(pt_idx, kind="stable")
    ci, pi, ob = cam_idx[order], pt_idx[order], obs[order]
    pt_ptr = np.zeros(P + 1, dtype=np.int64)
    np.cumsum(np.bincount(pi, minlength=P), out=pt_ptr[1:])
    # column map of each observation's camera-side Jacobian into the reduced system
    cb = 6 if shared else 6 + nfree
    gb = nfree if shared else 0
    ncols = C * cb + gb
    m = 6 + nfree
    cols = np.empty((len(ci), m), dtype=np.int64)
    cols[:, :cb] = ci[:, None] * cb + np.arange(cb)
    if gb:
        cols[:, cb:] = C * cb + np.arange(gb)
    fixed_cols = np.zeros(ncols, dtype=bool)
    for i in fixed_cameras:
        fixed_cols[int(i) * cb:int(i) * cb + 6] = True

    def evaluate(Rs_, ts_, X_, intr_):
        r = _residuals(Rs_, ts_, X_, intr_, pp, cam_intr, ci, pi, ob)
        cost, sw = _robust(r, float(huber_px))
        return r, cost, sw

    r, cost, sw = evaluate(Rs, ts, X, intr)
    history = [cost]
    lam, nu = 1e-4, 2.0
    it = 0
    for it in range(1, int(max_iterations) + 1):
        check_cancelled(cancelled)
        rw, Jc, Jp = _linearize(Rs, ts, X, intr, pp, cam_intr, ci, pi, ob, free, shared, sw)
        U, gc, V, gp, W = _normal_blocks(rw, Jc, Jp, cols, pt_ptr, ncols)
        if fixed_cols.any():
            U[fixed_cols, :] = 0.0
            U[:, fixed_cols] = 0.0
            U[fixed_cols, fixed_cols] = 1.0
            gc[fixed_cols] = 0.0
            W[fixed_cols[cols]] = 0.0
        accepted = False
        while not accepted:
            S, rhs, Vinv, Dc, Dp = _schur(U, gc, V, gp, W, cols, pt_ptr, lam, 1e-6, 1e32)
            try:
                L = np.linalg.cholesky(S)
                dc = _cholesky_solve(L, rhs)
            except np.linalg.LinAlgError:
                lam *= nu
                nu *= 2.0
                if lam > 1e16:
                    break
                continue
            dp = _back_substitute(dc, gp, W, Vinv, cols, pt_ptr)
            # predicted decrease of the (reweighted) quadratic model
            pred = 0.5 * (dc @ (Dc * dc) + np.sum(Dp * dp * dp) - dc @ gc - np.sum(dp * gp))
            cam_step = dc[:C * cb].reshape(C, cb)
            Rs_n = _apply_rotations(Rs, np.ascontiguousarray(cam_step[:, :3]))
            ts_n = ts + cam_step[:, 3:6]
            X_n = X + dp
            intr_n = intr.copy()
            d_intr = dc[C * cb:].reshape(1, gb) if shared else cam_step[:, 6:]
            intr_n[:, free] += d_intr
            r_n, cost_n, sw_n = evaluate(Rs_n, ts_n, X_n, intr_n)
            rho = (cost - cost_n) / pred if pred > 0 else -1.0
            if np.isfinite(cost_n) and rho > 0:
                accepted = True
                step = np.sqrt(dc @ dc + np.sum(dp * dp))
                scale = np.sqrt(np.sum(ts * ts) + np.sum(X * X)) + 1e-12
                rel = (cost - cost_n) / max(cost, 1e-300)
                Rs, ts, X, intr, r, cost, sw = Rs_n, ts_n, X_n, intr_n, r_n, cost_n, sw_n
                history.append(cost)
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
            else:
                lam *= nu
                nu *= 2.0
                if lam > 1e16:
                    break
        report(progress, it / max_iterations, f"bundle adjustment: cost {cost:.4g}")
        if not accepted or rel < tolerance or step < tolerance * scale:
            break
    # outputs in the caller's observation order
    res = np.empty_like(r)
    res[order] = r
    Kout = Ks.copy()
    fo = intr[cam_intr, 0]
    Kout[:, 1, 1] = Kout[:, 1, 1] / Kout[:, 0, 0] * fo
    Kout[:, 0, 0] = fo
    return BundleResult(Rs, ts, X, Kout, intr[cam_intr, 1:3].copy(), float(cost),
                        float(np.sqrt(np.mean(r * r))), res, it, history,
                        time.perf_counter() - t0)


def reprojection_errors(Rs, ts, points, cam_idx, pt_idx, obs, K, dist=None):
    """(M,) reprojection error norms (pixels) of observations under the given cameras."""
    C = len(Rs)
    K = np.asarray(K, dtype=np.float64)
    Ks = np.broadcast_to(K, (C, 3, 3)) if K.shape == (3, 3) else K
    pp = np.ascontiguousarray(np.stack([Ks[:, 0, 2], Ks[:, 1, 2], Ks[:, 1, 1] / Ks[:, 0, 0]], 1))
    d = np.zeros((C, 2)) if dist is None else np.broadcast_to(np.asarray(dist, float), (C, 2))
    intr = np.ascontiguousarray(np.concatenate([Ks[:, 0, 0][:, None], d], axis=1))
    r = _residuals(np.ascontiguousarray(Rs, dtype=np.float64),
                   np.ascontiguousarray(ts, dtype=np.float64),
                   np.ascontiguousarray(points, dtype=np.float64), intr, pp,
                   np.arange(C, dtype=np.int64), np.asarray(cam_idx, np.int64),
                   np.asarray(pt_idx, np.int64), np.ascontiguousarray(obs, dtype=np.float64))
    return np.sqrt(np.sum(r * r, axis=1))
