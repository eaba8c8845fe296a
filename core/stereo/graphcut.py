"""Energy minimisation with graph cuts: alpha-expansion and alpha-beta swap on a 4-connected grid.

Y. Boykov, O. Veksler and R. Zabih, "Fast approximate energy minimization via graph cuts",
PAMI 23(11), 2001; the graph of each binary move after V. Kolmogorov and R. Zabih, "What energy
functions can be minimized via graph cuts?", PAMI 26(2), 2004.

The energy of a labelling ``f`` (one label per pixel) is

    E(f) = sum_p U[p, f_p] + lam * sum_{p~q} w_pq * V(f_p, f_q)

over the 4-connected neighbour pairs ``p~q``, with ``V`` either Potts (``[a != b]``) or truncated
linear (``min(|a - b|, trunc)``), and contrast-sensitive weights ``w_pq`` from the reference image
(:func:`contrast_weights`: 1 across a flat region, down to ``1 / contrast`` across an edge).

Each move is solved exactly by one max-flow (:mod:`.maxflow`); a move is kept only when it does
not raise the energy, so the energy reported after every move decreases monotonically.

Two-view stereo methods ``gc_expansion`` and ``gc_swap`` build ``U`` from the matching cost
volume of :func:`.cost.cost_volume` (truncated), run the moves, and optionally check left-right
consistency (a second run with the right image as the reference) and fill the occlusions.
"""

import numba
import numpy as np

from ..errors import InputError
from ..memory import check_allocation
from ..progress import check_cancelled, report, subrange
from .maxflow import bk_maxflow, grid_topology

SMOOTHNESS = ("potts", "truncated_linear")


# ----------------------------------------------------------------------------------------------
# energy terms


def label_costs(n_labels, smoothness="truncated_linear", trunc=2.0):
    """The (L, L) float32 table V(a, b) of label penalties (without ``lam`` and weights).

    Parameters
    ----------
    n_labels : int
    smoothness : str
        ``"potts"``: 1 when the labels differ; ``"truncated_linear"``: ``min(|a - b|, trunc)``.
    trunc : float
        Truncation (labels) of the linear penalty; ignored by Potts.
    """
    L = int(n_labels)
    if smoothness not in SMOOTHNESS:
        raise InputError(f"unknown smoothness {smoothness!r}; use one of {', '.join(SMOOTHNESS)}")
    a = np.arange(L, dtype=np.float32)
    diff = np.abs(a[:, None] - a[None, :])
    if smoothness == "potts":
        return (diff > 0).astype(np.float32)
    if not trunc > 0:
        raise InputError(f"trunc must be positive, got {trunc}")
    return np.minimum(diff, np.float32(trunc)).astype(np.float32)


def contrast_weights(image, contrast=3.0, sigma=8.0 / 255):
    """Contrast-sensitive weights of the 4-connected neighbour pairs.

    ``w = (1 + (contrast - 1) * exp(-dI^2 / (2 sigma^2))) / contrast`` where ``dI`` is the largest
    channel difference of the two pixels: 1 inside flat regions, ``1 / contrast`` across strong
    edges, so that label changes are cheaper where the image has an edge.

    Parameters
    ----------
    image : (H, W) or (H, W, C) float
        Reference image, values in [0, 1].
    contrast : float
        Ratio of the largest to the smallest weight (>= 1; 1 gives uniform weights).
    sigma : float
        Intensity difference scale (image units).

    Returns
    -------
    right : (H, W - 1) float32
        Weight of the pair ``(y, x)``, ``(y, x + 1)``.
    down : (H - 1, W) float32
        Weight of the pair ``(y, x)``, ``(y + 1, x)``.
    """
    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    if contrast < 1:
        raise InputError(f"contrast must be >= 1, got {contrast}")
    if not sigma > 0:
        raise InputError(f"sigma must be positive, got {sigma}")
    dr = np.abs(img[:, 1:] - img[:, :-1]).max(axis=2)
    dd = np.abs(img[1:] - img[:-1]).max(axis=2)
    c = np.float32(contrast)
    s = np.float32(2.0 * sigma * sigma)

    def w(d):
        return ((1 + (c - 1) * np.exp(-d * d / s)) / c).astype(np.float32)

    return w(dr), w(dd)


@numba.njit(cache=True, nogil=True)
def _energy(unary, labels, V, wr, wd, lam):
    H, W, _ = unary.shape
    e_data = 0.0
    e_smooth = 0.0
    for y in range(H):
        for x in range(W):
            f = labels[y, x]
            e_data += unary[y, x, f]
            if x + 1 < W:
                e_smooth += wr[y, x] * V[f, labels[y, x + 1]]
            if y + 1 < H:
                e_smooth += wd[y, x] * V[f, labels[y + 1, x]]
    return e_data + lam * e_smooth, e_data, lam * e_smooth


def _check_energy(unary, right_w, down_w):
    U = np.ascontiguousarray(unary, dtype=np.float32)
    if U.ndim != 3 or min(U.shape) < 1:
        raise InputError(f"unary costs must be (H, W, L), got shape {U.shape}")
    H, W, L = U.shape
    if not np.all(np.isfinite(U)):
        raise InputError("unary costs contain NaN or inf; replace them by a large finite cost")
    if right_w is None:
        right_w = np.ones((H, W - 1), np.float32)
    if down_w is None:
        down_w = np.ones((H - 1, W), np.float32)
    wr = np.ascontiguousarray(right_w, dtype=np.float32)
    wd = np.ascontiguousarray(down_w, dtype=np.float32)
    if wr.shape != (H, W - 1) or wd.shape != (H - 1, W):
        raise InputError(f"weights must be (H, W - 1) = {(H, W - 1)} and (H - 1, W) = "
                         f"{(H - 1, W)}, got {wr.shape} and {wd.shape}")
    if (wr < 0).any() or (wd < 0).any():
        raise InputError("pairwise weights must be non-negative")
    # numba wants 2-D arrays with at least one element
    if wr.size == 0:
        wr = np.zeros((max(H, 1), 1), np.float32)
    if wd.size == 0:
        wd = np.zeros((1, max(W, 1)), np.float32)
    return U, wr, wd


def _check_table(V, L):
    V = np.ascontiguousarray(V, dtype=np.float32)
    if V.shape != (L, L):
        raise InputError(f"the label cost table must be ({L}, {L}), got {V.shape}")
    if (V < 0).any() or (np.diag(V) != 0).any() or (V != V.T).any():
        raise InputError("the label cost table must be symmetric, non-negative, with a zero "
                         "diagonal")
    return V


def energy(labels, unary, right_w=None, down_w=None, lam=1.0, smoothness="truncated_linear",
           trunc=2.0, table=None):
    """Energy of a labelling.

    Parameters
    ----------
    labels : (H, W) int
        Label per pixel, in ``[0, L)``.
    unary : (H, W, L) float32
        Data cost of each label at each pixel.
    right_w, down_w : (H, W - 1), (H - 1, W) float32, optional
        Pairwise weights (default 1).
    lam : float
        Smoothness weight.
    smoothness, trunc :
        The label penalty (see :func:`label_costs`), or ``table`` (L, L) to give it directly.

    Returns
    -------
    total, data, smooth : float
        ``total = data + smooth`` (float64 sums).
    """
    U, wr, wd = _check_energy(unary, right_w, down_w)
    L = U.shape[2]
    V = label_costs(L, smoothness, trunc) if table is None else _check_table(table, L)
    f = _check_labels(labels, U.shape)
    return _energy(U, f, V, wr, wd, float(lam))


def _check_labels(labels, shape):
    H, W, L = shape
    if labels is None:
        return None
    f = np.ascontiguousarray(labels, dtype=np.int32)
    if f.shape != (H, W):
        raise InputError(f"labels must be (H, W) = {(H, W)}, got {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= L):
        raise InputError(f"labels must be in [0, {L}), got {f.min()}..{f.max()}")
    return f


# ----------------------------------------------------------------------------------------------
# alpha-expansion


@numba.njit(cache=True, nogil=True)
def _expansion_caps(Ut, labels, alpha, V, wr, wd, lam, first, direction, rcap, tr):
    """Capacities of the expansion move of ``alpha`` (x_p = 1, the sink side, takes alpha).

    The pairwise term E(x_p, x_q) with A = V(f_p, f_q), B = V(f_p, alpha), C = V(alpha, f_q),
    D = V(alpha, alpha) is A + (C - A) x_p + (D - C) x_q + (B + C - A - D) (1 - x_p) x_q: the last
    term is the arc p -> q (non-negative for a metric V), the others go to the terminals.
    """
    L, H, W = Ut.shape
    ua = Ut[alpha]
    vd = V[alpha, alpha]
    for y in range(H):
        for x in range(W):
            p = y * W + x
            fp = labels[y, x]
            t = ua[y, x] - Ut[fp, y, x]
            a_cap = np.float32(0.0)
            # pairs with the right and lower neighbours: arc p -> q and the x_p term
            # pairs with the left and upper neighbours: the x_p (q-side) term
            for a in range(first[p], first[p + 1]):
                d = direction[a]
                if d == 0 or d == 1:
                    if d == 0:
                        fq = labels[y, x + 1]
                        lw = lam * wr[y, x]
                    else:
                        fq = labels[y + 1, x]
                        lw = lam * wd[y, x]
                    A = V[fp, fq]
                    B = V[fp, alpha]
                    C = V[alpha, fq]
                    c = lw * (B + C - A - vd)
                    rcap[a] = c if c > 0 else np.float32(0.0)
                    t += lw * (C - A)
                else:
                    if d == 2:
                        fo = labels[y, x - 1]
                        lw = lam * wr[y, x - 1]
                    else:
                        fo = labels[y - 1, x]
                        lw = lam * wd[y - 1, x]
                    # p is the second node q of the pair (o, p): term (D - C) x_p, C = V(alpha, f_p)
                    t += lw * (vd - V[alpha, fp])
                    rcap[a] = a_cap
            tr[p] = t


@numba.njit(cache=True, nogil=True)
def _apply(labels, seg, alpha, out):
    H, W = labels.shape
    changed = 0
    for y in range(H):
        for x in range(W):
            if seg[y * W + x] == 1 and labels[y, x] != alpha:
                out[y, x] = alpha
                changed += 1
            else:
                out[y, x] = labels[y, x]
    return changed


def _init_labels(U, labels):
    if labels is not None:
        return labels.copy()
    return np.ascontiguousarray(np.argmin(U, axis=2).astype(np.int32))


def _prepare_moves(unary, right_w, down_w, lam, smoothness, trunc, labels, table):
    """Checked inputs of expansion and swap: unary, weights, label-cost table, start labels,
    lam, and the unary with labels first (contiguous per label, as the moves read it)."""
    U, wr, wd = _check_energy(unary, right_w, down_w)
    L = U.shape[2]
    V = label_costs(L, smoothness, trunc) if table is None else _check_table(table, L)
    f = _init_labels(U, _check_labels(labels, U.shape))
    lam = float(lam)
    if lam < 0:
        raise InputError(f"lam must be non-negative, got {lam}")
    return U, wr, wd, V, f, lam, np.ascontiguousarray(U.transpose(2, 0, 1))


def alpha_expansion(unary, right_w=None, down_w=None, lam=1.0, smoothness="truncated_linear",
                    trunc=2.0, cycles=3, labels=None, table=None, progress=None, cancelled=None):
    """Minimise the grid energy by alpha-expansion moves.

    Parameters
    ----------
    unary : (H, W, L) float32
        Data costs.
    right_w, down_w : (H, W - 1), (H - 1, W) float32, optional
        Pairwise weights (see :func:`contrast_weights`; default 1).
    lam : float
        Smoothness weight.
    smoothness : str
        ``"potts"`` or ``"truncated_linear"`` (both metrics, as expansion requires).
    trunc : float
        Truncation of the linear penalty (labels).
    cycles : int
        Largest number of cycles over all labels; stops earlier when a cycle changes nothing.
    labels : (H, W) int, optional
        Initial labelling (default: the per-pixel best label).
    table : (L, L) float, optional
        A label penalty table instead of ``smoothness`` / ``trunc``; it must be a metric for
        the moves to be optimal (each move is still kept only if it lowers the energy).

    Returns
    -------
    labels : (H, W) int32
    energies : list of float
        The energy of the initial labelling, then after every move (one entry per label and
        cycle); non-increasing.
    """
    U, wr, wd, V, f, lam, Ut = _prepare_moves(unary, right_w, down_w, lam, smoothness, trunc,
                                              labels, table)
    H, W, L = U.shape
    first, head, sister, direction = grid_topology(H, W)
    rcap = np.empty(head.shape[0], np.float32)
    tr = np.empty(H * W, np.float32)
    seg = np.empty(H * W, np.uint8)
    new = np.empty_like(f)
    e = _energy(U, f, V, wr, wd, lam)[0]
    energies = [e]
    lam32 = np.float32(lam)
    for cycle in range(int(cycles)):
        improved = False
        for alpha in range(L):
            check_cancelled(cancelled)
            _expansion_caps(Ut, f, alpha, V, wr, wd, lam32, first, direction, rcap, tr)
            bk_maxflow(first, head, sister, rcap, tr, seg)
            if _apply(f, seg, alpha, new):
                e_new = _energy(U, new, V, wr, wd, lam)[0]
                if e_new < e:
                    f, new = new, f
                    improved = improved or e_new < e * (1 - 1e-9)
                    e = e_new
            energies.append(e)
            report(progress, (cycle * L + alpha + 1) / (cycles * L),
                   f"expansion cycle {cycle + 1}, label {alpha}: energy {e:.6g}")
        if not improved:
            break
    return f, energies


# ----------------------------------------------------------------------------------------------
# alpha-beta swap


@numba.njit(cache=True, nogil=True)
def _swap_graph(Ut, labels, alpha, beta, V, wr, wd, lam, nodes, index):
    """Compact graph of the pixels labelled alpha or beta (x_p = 0: alpha, 1: beta)."""
    L, H, W = Ut.shape
    n = 0
    for y in range(H):
        for x in range(W):
            f = labels[y, x]
            if f == alpha or f == beta:
                index[y * W + x] = n
                nodes[n] = y * W + x
                n += 1
            else:
                index[y * W + x] = -1
    first = np.empty(n + 1, np.int32)
    c = 0
    for i in range(n):
        p = nodes[i]
        y = p // W
        x = p - y * W
        first[i] = c
        if x + 1 < W and index[p + 1] >= 0:
            c += 1
        if y + 1 < H and index[p + W] >= 0:
            c += 1
        if x > 0 and index[p - 1] >= 0:
            c += 1
        if y > 0 and index[p - W] >= 0:
            c += 1
    first[n] = c
    head = np.empty(c, np.int32)
    sister = np.empty(c, np.int32)
    rcap = np.empty(c, np.float32)
    tr = np.empty(n, np.float32)
    fill = first[:n].copy()
    vab = V[alpha, beta]
    for i in range(n):
        p = nodes[i]
        y = p // W
        x = p - y * W
        t = Ut[beta, y, x] - Ut[alpha, y, x]
        for k in range(4):
            if k == 0:
                if x + 1 >= W:
                    continue
                q = p + 1
                lw = lam * wr[y, x]
            elif k == 1:
                if y + 1 >= H:
                    continue
                q = p + W
                lw = lam * wd[y, x]
            elif k == 2:
                if x == 0:
                    continue
                q = p - 1
                lw = lam * wr[y, x - 1]
            else:
                if y == 0:
                    continue
                q = p - W
                lw = lam * wd[y - 1, x]
            j = index[q]
            if j >= 0:
                if k < 2:  # add the pair once, as two arcs of capacity lam w V(alpha, beta)
                    a = fill[i]
                    fill[i] += 1
                    b = fill[j]
                    fill[j] += 1
                    head[a] = j
                    head[b] = i
                    sister[a] = b
                    sister[b] = a
                    rcap[a] = lw * vab
                    rcap[b] = lw * vab
            else:
                fq = labels[q // W, q - (q // W) * W]
                t += lw * (V[beta, fq] - V[alpha, fq])
        tr[i] = t
    return n, first, head, sister, rcap, tr


@numba.njit(cache=True, nogil=True)
def _apply_swap(labels, nodes, n, seg, alpha, beta, out):
    H, W = labels.shape
    out[:, :] = labels
    changed = 0
    for i in range(n):
        p = nodes[i]
        y = p // W
        x = p - y * W
        lab = beta if seg[i] == 1 else alpha
        if lab != labels[y, x]:
            changed += 1
        out[y, x] = lab
    return changed


def alpha_beta_swap(unary, right_w=None, down_w=None, lam=1.0, smoothness="truncated_linear",
                    trunc=2.0, cycles=2, labels=None, table=None, progress=None, cancelled=None):
    """Minimise the grid energy by alpha-beta swap moves over all label pairs.

    Parameters are those of :func:`alpha_expansion` (swap needs only a semi-metric ``V``).

    Returns
    -------
    labels : (H, W) int32
    energies : list of float
        The initial energy, then the energy after every pair (alpha, beta) with at least one
        pixel; non-increasing.
    """
    U, wr, wd, V, f, lam, Ut = _prepare_moves(unary, right_w, down_w, lam, smoothness, trunc,
                                              labels, table)
    H, W, L = U.shape
    nodes = np.empty(H * W, np.int64)
    index = np.empty(H * W, np.int64)
    new = np.empty_like(f)
    e = _energy(U, f, V, wr, wd, lam)[0]
    energies = [e]
    lam32 = np.float32(lam)
    pairs = [(a, b) for a in range(L) for b in range(a + 1, L)]
    for cycle in range(int(cycles)):
        improved = False
        present = np.bincount(f.ravel(), minlength=L) > 0
        for k, (alpha, beta) in enumerate(pairs):
            if not (present[alpha] or present[beta]):
                continue
            check_cancelled(cancelled)
            n, first, head, sister, rcap, tr = _swap_graph(Ut, f, alpha, beta, V, wr, wd, lam32,
                                                           nodes, index)
            if n == 0:
                continue
            seg = np.empty(n, np.uint8)
            bk_maxflow(first, head, sister, rcap, tr, seg)
            if _apply_swap(f, nodes, n, seg, alpha, beta, new):
                e_new = _energy(U, new, V, wr, wd, lam)[0]
                if e_new < e:
                    f, new = new, f
                    improved = improved or e_new < e * (1 - 1e-9)
                    e = e_new
                    present[alpha] = present[beta] = True
            energies.append(e)
            if k % 16 == 0:
                report(progress, (cycle * len(pairs) + k + 1) / (cycles * len(pairs)),
                       f"swap cycle {cycle + 1}, labels {alpha}/{beta}: energy {e:.6g}")
        if not improved:
            break
    return f, energies


# ----------------------------------------------------------------------------------------------
# two-view stereo


def _stereo_params():
    import dataclasses

    from ..registry import Param
    from .common import POST_PARAMS, RANGE_PARAMS
    from .cost import COSTS
    own = (
        Param("cost", str, "census", "matching cost of the data term", choices=COSTS),
        Param("window", int, 3, "aggregation window of the matching cost (odd, pixels)",
              min=1, max=51),
        Param("census_window", int, 5, "census transform window (odd, pixels)", min=3, max=9),
        Param("data_trunc", float, 1.0, "truncation of the normalised data cost (robust to "
              "occlusions; 1 = the cost of a fully wrong match)", min=0.01, max=100.0),
        Param("lam", float, 0.5, "smoothness weight (per neighbour pair, in units of the "
              "normalised data cost)", min=0.0, max=100.0),
        Param("smoothness", str, "truncated_linear", "label penalty: potts or truncated_linear",
              choices=SMOOTHNESS),
        Param("trunc", float, 2.0, "truncation of the linear label penalty (disparity levels)",
              min=1.0, max=1000.0),
        Param("contrast", float, 3.0, "contrast sensitivity: smoothness across a flat region "
              "over smoothness across an image edge (1 = uniform)", min=1.0, max=20.0),
        Param("contrast_sigma", float, 0.03, "intensity difference (image units, 0..1) that "
              "counts as an edge for the contrast weights", min=1e-4, max=1.0),
        Param("subpixel", bool, False, "parabola sub-pixel refinement of the labels on the data "
              "cost (finer depth on captures; off by default: it raises the Middlebury bad-1 "
              "rates, Tsukuba 2.4 -> 9.0 %)"),
        Param("cycles", int, 3, "largest number of cycles over all labels (swap: over all label "
              "pairs)", min=1, max=50),
    )
    post = tuple(dataclasses.replace(p, default=True) if p.name == "lr_check" else p
                 for p in POST_PARAMS)
    return own + post + RANGE_PARAMS


#: Normalisation of each matching cost to a common scale, about 0.5 - 1 for a wrong match (see
#: cost.py for the units: SSD / SAD per channel-summed sample in [0, 1] images, NCC 1 - r in
#: [0, 2], census Hamming bits (24 for the default 5x5 census), ad_census two terms in [0, 1]).
_COST_SCALE = {"ssd": 1.0 / 0.05, "sad": 1.0 / 0.15, "ncc": 1.0, "census": 1.0 / 16.0,
               "ad_census": 1.0}


def _energy_terms(L, R, dmin, dmax, p, progress, cancelled):
    """Truncated, normalised data costs (H, W, D) and contrast weights of the reference ``L``."""
    from .cost import cost_volume
    opts = {}
    if p["cost"] in ("census", "ad_census"):
        opts["census_window"] = p["census_window"]
    C = cost_volume(L, R, dmin, dmax, p["cost"], p["window"], progress=progress,
                    cancelled=cancelled, **opts)
    # scaled and truncated in place: one (H, W, D) volume, not three at the peak
    U = np.multiply(C, np.float32(_COST_SCALE[p["cost"]]), out=C)
    np.minimum(U, np.float32(p["data_trunc"]), out=U)
    wr, wd = contrast_weights(L, p["contrast"], p["contrast_sigma"])
    return U, wr, wd


def _solve(terms, p, algorithm, progress, cancelled):
    U, wr, wd = terms
    solve = alpha_expansion if algorithm == "expansion" else alpha_beta_swap
    return solve(U, wr, wd, p["lam"], p["smoothness"], p["trunc"], p["cycles"],
                 progress=progress, cancelled=cancelled)


def _disparity(labels, U, dmin, subpixel):
    disp = (labels + dmin).astype(np.float32)
    if subpixel:
        from .postprocess import subpixel_refine
        disp = subpixel_refine(U, disp, dmin)
    return disp


def match(left, right, min_disparity, max_disparity, algorithm="expansion", params=None,
          progress=None, cancelled=None):
    """Graph-cut stereo on a rectified pair.

    The data term is the matching cost of :func:`.cost.cost_volume` (``cost``, ``window``),
    normalised (1 is about a wrong match) and truncated at ``data_trunc``; the smoothness term
    is ``lam`` times the contrast weight of each neighbour pair times Potts or truncated linear
    of the two labels. With ``lr_check`` the right view is solved too (mirrored pair, in a
    second thread: the solver releases the GIL) and the shared post-processing of
    :func:`.common.finish` drops inconsistent pixels and fills them.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) float
        Rectified images, values in [0, 1].
    min_disparity, max_disparity : int
        Inclusive disparity range (pixels); one label per integer disparity.
    algorithm : str
        ``"expansion"`` or ``"swap"``.
    params : dict
        Values of :data:`PARAMS` (missing ones take their defaults).

    Returns
    -------
    disp : (H, W) float32
        Disparity in pixels (x_left - x_right), NaN where none.
    extras : dict
        ``energies`` (list of float: initial energy, then after each move, left view),
        ``disp_raw`` (left disparity before post-processing, after the sub-pixel fit),
        ``disp_right`` (right-view disparity, when the left-right check ran).
    """
    from .common import defaults, finish, prepare
    if algorithm not in ("expansion", "swap"):
        raise InputError(f"algorithm must be 'expansion' or 'swap', got {algorithm!r}")
    p = defaults(PARAMS, **(params or {}))
    L, R, dmin, dmax = prepare(left, right, min_disparity, max_disparity, p)
    two = bool(p["lr_check"])
    # each view solved holds its data costs twice (pixel-major and label-major)
    check_allocation("graph-cut data costs", (2 if two else 1, 2, L.shape[0], L.shape[1],
                                              dmax - dmin + 1), 4,
                     "use a smaller image or a narrower disparity range" +
                     (", or lr_check=false" if two else ""))
    terms = _energy_terms(L, R, dmin, dmax, p, subrange(progress, 0, 0.1 if two else 0.2),
                          cancelled)
    extras = {}
    disp_r = None
    if two:
        # the right view as the reference: mirror both images and swap them
        Lm = np.ascontiguousarray(R[:, ::-1])
        Rm = np.ascontiguousarray(L[:, ::-1])
        terms_r = _energy_terms(Lm, Rm, dmin, dmax, p, subrange(progress, 0.1, 0.2), cancelled)
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(1) as pool:
            job = pool.submit(_solve, terms_r, p, algorithm, None, cancelled)
            labels, energies = _solve(terms, p, algorithm, subrange(progress, 0.2, 0.95),
                                      cancelled)
            labels_r, _ = job.result()
        disp_r = _disparity(labels_r, terms_r[0], dmin, p["subpixel"])
        disp_r = np.ascontiguousarray(disp_r[:, ::-1])
        extras["disp_right"] = disp_r
    else:
        labels, energies = _solve(terms, p, algorithm, subrange(progress, 0.2, 0.95), cancelled)
    disp = _disparity(labels, terms[0], dmin, p["subpixel"])
    extras.update(energies=energies, disp_raw=disp)
    out = finish(disp, disp_r, p, L, R, dmin, dmax, subrange(progress, 0.95, 1.0), cancelled)
    report(progress, 1.0, "graph cuts done")
    return out, extras


def expansion_pair(left, right, min_disparity, max_disparity, params=None, progress=None,
                   cancelled=None):
    """Rectified pair -> (H, W) float32 disparity by alpha-expansion (NaN where none)."""
    return match(left, right, min_disparity, max_disparity, "expansion", params, progress,
                 cancelled)[0]


def swap_pair(left, right, min_disparity, max_disparity, params=None, progress=None,
              cancelled=None):
    """Rectified pair -> (H, W) float32 disparity by alpha-beta swap (NaN where none)."""
    return match(left, right, min_disparity, max_disparity, "swap", params, progress,
                 cancelled)[0]


PARAMS = _stereo_params()


def _expansion_match(left, right, min_disparity, max_disparity, params=None, progress=None,
                     cancelled=None):
    return match(left, right, min_disparity, max_disparity, "expansion", params, progress,
                 cancelled)


def _swap_match(left, right, min_disparity, max_disparity, params=None, progress=None,
                cancelled=None):
    return match(left, right, min_disparity, max_disparity, "swap", params, progress, cancelled)


_registered = False


def register_methods():
    """Register ``gc_expansion`` and ``gc_swap`` (done on import of this module; idempotent)."""
    global _registered
    if _registered:
        return
    from . import register_pair_method
    register_pair_method(
        "gc_expansion", expansion_pair, PARAMS,
        "graph cuts, alpha-expansion (Boykov, Veksler, Zabih): truncated census data term, "
        "contrast-weighted truncated-linear or Potts smoothness, left-right check",
        "Graph cuts (expansion)", match=_expansion_match)
    register_pair_method(
        "gc_swap", swap_pair, PARAMS,
        "graph cuts, alpha-beta swap over all label pairs (slower than expansion)",
        "Graph cuts (swap)", match=_swap_match)
    _registered = True


register_methods()
