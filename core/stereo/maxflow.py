"""Max-flow / min-cut on a directed graph with terminal capacities (Boykov-Kolmogorov).

The solver follows Y. Boykov and V. Kolmogorov, "An experimental comparison of min-cut/max-flow
algorithms for energy minimization in vision", PAMI 26(9), 2004: two search trees grow from the
source and the sink, meet on an augmenting path, the path is saturated, and the orphans it
leaves are re-adopted (with the distance / timestamp heuristics of the paper) or freed.

The graph is stored CSR-like, every arc next to its reverse ("sister") arc:

``first`` (N + 1,) int32
    Arcs leaving node ``i`` are ``first[i] .. first[i + 1] - 1``.
``head`` (M,) int32
    Node an arc points to.
``sister`` (M,) int32
    Index of the reverse arc (an edge with capacities ``cap`` one way and ``rev_cap`` the other
    way is two arcs, each the sister of the other).
``cap`` (M,) float or int
    Arc capacities.
``tr_cap`` (N,) float or int
    Terminal capacity, source capacity minus sink capacity (the common part of both is flow
    that always passes, kept in ``flow0``).

Capacities may be float32, float64, int32 or int64 (numba compiles one solver per type); with
integer capacities the flow is exact. A node is on the source side of the cut (segment 0) or the
sink side (segment 1); nodes reachable from neither terminal in the residual graph go to the
source side, which is still a minimum cut.
"""

from typing import NamedTuple

import numba
import numpy as np

from ..errors import InputError

_NONE = -1       # free node (no tree)
_TERMINAL = -2   # parent is the source or the sink
_ORPHAN = -3     # lost its parent during an augmentation
_INF_DIST = 1 << 30


class Graph(NamedTuple):
    """A flow network ready for :func:`maxflow` (see the module docstring for the fields)."""

    first: np.ndarray
    head: np.ndarray
    sister: np.ndarray
    cap: np.ndarray
    tr_cap: np.ndarray
    flow0: float

    @property
    def n_nodes(self):
        return self.tr_cap.shape[0]

    @property
    def n_arcs(self):
        return self.head.shape[0]


# ----------------------------------------------------------------------------------------------
# the solver


@numba.njit(cache=True, nogil=True, inline="always")
def _set_active(j, queue, inq, st):
    # st: [queue head, queue count, orphan head, orphan count]
    if inq[j] == 0:
        n = queue.shape[0]
        pos = st[0] + st[1]
        if pos >= n:
            pos -= n
        queue[pos] = j
        st[1] += 1
        inq[j] = 1


@numba.njit(cache=True, nogil=True, inline="always")
def _orphan_front(j, parent, orph, st):
    n = orph.shape[0]
    parent[j] = _ORPHAN
    h = st[2] - 1
    if h < 0:
        h += n
    orph[h] = j
    st[2] = h
    st[3] += 1


@numba.njit(cache=True, nogil=True, inline="always")
def _orphan_rear(j, parent, orph, st):
    n = orph.shape[0]
    parent[j] = _ORPHAN
    pos = st[2] + st[3]
    if pos >= n:
        pos -= n
    orph[pos] = j
    st[3] += 1


@numba.njit(cache=True, nogil=True)
def bk_maxflow(first, head, sister, rcap, tr_cap, segment):
    """Boykov-Kolmogorov max-flow, in place on the residual capacities.

    Parameters
    ----------
    first : (N + 1,) int32
    head, sister : (M,) int32
    rcap : (M,) float or int
        Arc capacities on entry, residual capacities on return.
    tr_cap : (N,) same type as ``rcap``
        Source minus sink capacity on entry, residual on return.
    segment : (N,) uint8
        Output: 0 for the source side of the minimum cut, 1 for the sink side.

    Notes
    -----
    The flow value is ``flow0`` plus the decrease of the positive entries of ``tr_cap`` (see
    :func:`maxflow`), so that float32 capacities still give a float64 sum.
    """
    n = tr_cap.shape[0]
    parent = np.full(n, _NONE, np.int32)
    is_sink = np.zeros(n, np.uint8)
    ts = np.zeros(n, np.int32)
    dist = np.zeros(n, np.int32)
    queue = np.empty(max(n, 1), np.int32)
    inq = np.zeros(n, np.uint8)
    orph = np.empty(max(n, 1), np.int32)
    st = np.zeros(4, np.int64)
    if n == 0:
        return
    zero = tr_cap[0] - tr_cap[0]

    for i in range(n):
        if tr_cap[i] > zero:
            parent[i] = _TERMINAL
            dist[i] = 1
            _set_active(i, queue, inq, st)
        elif tr_cap[i] < zero:
            parent[i] = _TERMINAL
            is_sink[i] = 1
            dist[i] = 1
            _set_active(i, queue, inq, st)

    time = 0
    current = -1
    while True:
        i = current
        if i >= 0:
            inq[i] = 0
            if parent[i] == _NONE:
                i = -1
        if i < 0:
            while st[1] > 0:
                i = queue[st[0]]
                st[0] += 1
                if st[0] >= n:
                    st[0] = 0
                st[1] -= 1
                inq[i] = 0
                if parent[i] != _NONE:
                    break
                i = -1
            if i < 0:
                break

        # growth
        middle = -1
        if is_sink[i] == 0:
            for a in range(first[i], first[i + 1]):
                if rcap[a] > zero:
                    j = head[a]
                    if parent[j] == _NONE:
                        is_sink[j] = 0
                        parent[j] = sister[a]
                        ts[j] = ts[i]
                        dist[j] = dist[i] + 1
                        _set_active(j, queue, inq, st)
                    elif is_sink[j] != 0:
                        middle = a
                        break
                    elif ts[j] <= ts[i] and dist[j] > dist[i]:
                        parent[j] = sister[a]
                        ts[j] = ts[i]
                        dist[j] = dist[i] + 1
        else:
            for a in range(first[i], first[i + 1]):
                sa = sister[a]
                if rcap[sa] > zero:
                    j = head[a]
                    if parent[j] == _NONE:
                        is_sink[j] = 1
                        parent[j] = sa
                        ts[j] = ts[i]
                        dist[j] = dist[i] + 1
                        _set_active(j, queue, inq, st)
                    elif is_sink[j] == 0:
                        middle = sa
                        break
                    elif ts[j] <= ts[i] and dist[j] > dist[i]:
                        parent[j] = sa
                        ts[j] = ts[i]
                        dist[j] = dist[i] + 1

        time += 1
        if middle < 0:
            current = -1
            continue

        current = i
        inq[i] = 1  # the current node is not queued again while it is being expanded

        # augmentation: find the bottleneck
        bottleneck = rcap[middle]
        k = head[sister[middle]]
        while True:
            a = parent[k]
            if a == _TERMINAL:
                break
            if rcap[sister[a]] < bottleneck:
                bottleneck = rcap[sister[a]]
            k = head[a]
        if tr_cap[k] < bottleneck:
            bottleneck = tr_cap[k]
        k = head[middle]
        while True:
            a = parent[k]
            if a == _TERMINAL:
                break
            if rcap[a] < bottleneck:
                bottleneck = rcap[a]
            k = head[a]
        if -tr_cap[k] < bottleneck:
            bottleneck = -tr_cap[k]

        # push the flow
        rcap[sister[middle]] += bottleneck
        rcap[middle] -= bottleneck
        k = head[sister[middle]]
        while True:
            a = parent[k]
            if a == _TERMINAL:
                break
            rcap[a] += bottleneck
            rcap[sister[a]] -= bottleneck
            if not rcap[sister[a]] > zero:
                _orphan_front(k, parent, orph, st)
            k = head[a]
        tr_cap[k] -= bottleneck
        if not tr_cap[k] > zero:
            _orphan_front(k, parent, orph, st)
        k = head[middle]
        while True:
            a = parent[k]
            if a == _TERMINAL:
                break
            rcap[sister[a]] += bottleneck
            rcap[a] -= bottleneck
            if not rcap[a] > zero:
                _orphan_front(k, parent, orph, st)
            k = head[a]
        tr_cap[k] += bottleneck
        if not tr_cap[k] < zero:
            _orphan_front(k, parent, orph, st)

        # adoption
        while st[3] > 0:
            o = orph[st[2]]
            st[2] += 1
            if st[2] >= n:
                st[2] = 0
            st[3] -= 1
            o_sink = is_sink[o]
            d_min = _INF_DIST
            a0_min = _NONE
            for a0 in range(first[o], first[o + 1]):
                ok = rcap[a0] > zero if o_sink else rcap[sister[a0]] > zero
                if not ok:
                    continue
                j = head[a0]
                if is_sink[j] != o_sink or parent[j] == _NONE:
                    continue
                d = 0
                while True:
                    if ts[j] == time:
                        d += dist[j]
                        break
                    a = parent[j]
                    d += 1
                    if a == _TERMINAL:
                        ts[j] = time
                        dist[j] = 1
                        break
                    if a == _ORPHAN:
                        d = _INF_DIST
                        break
                    j = head[a]
                if d < _INF_DIST:
                    if d < d_min:
                        a0_min = a0
                        d_min = d
                    j = head[a0]
                    while ts[j] != time:
                        ts[j] = time
                        dist[j] = d
                        d -= 1
                        j = head[parent[j]]
            parent[o] = a0_min
            if a0_min != _NONE:
                ts[o] = time
                dist[o] = d_min + 1
            else:
                for a0 in range(first[o], first[o + 1]):
                    j = head[a0]
                    a = parent[j]
                    if is_sink[j] != o_sink or a == _NONE:
                        continue
                    ok = rcap[a0] > zero if o_sink else rcap[sister[a0]] > zero
                    if ok:
                        _set_active(j, queue, inq, st)
                    if a != _TERMINAL and a != _ORPHAN and head[a] == o:
                        _orphan_rear(j, parent, orph, st)

    for i in range(n):
        segment[i] = is_sink[i] if parent[i] != _NONE else 0


# ----------------------------------------------------------------------------------------------
# builders


@numba.njit(cache=True, nogil=True)
def _build_csr(n, tails, heads, caps, rev_caps):
    m = tails.shape[0]
    deg = np.zeros(n + 1, np.int64)
    for e in range(m):
        if tails[e] != heads[e]:
            deg[tails[e] + 1] += 1
            deg[heads[e] + 1] += 1
    for i in range(n):
        deg[i + 1] += deg[i]
    first = deg.astype(np.int32)
    fill = deg[:n].copy()
    total = deg[n]
    head = np.empty(total, np.int32)
    sister = np.empty(total, np.int32)
    cap = np.empty(total, caps.dtype)
    for e in range(m):
        p = tails[e]
        q = heads[e]
        if p == q:
            continue
        a = fill[p]
        fill[p] += 1
        b = fill[q]
        fill[q] += 1
        head[a] = q
        head[b] = p
        sister[a] = b
        sister[b] = a
        cap[a] = caps[e]
        cap[b] = rev_caps[e]
    return first, head, sister, cap


def _cap_dtype(*arrays):
    dt = np.result_type(*[np.asarray(a).dtype for a in arrays])
    if dt.kind == "b" or dt.kind in "ui":
        return np.dtype(np.int64) if dt.itemsize > 4 or dt.kind == "u" and dt.itemsize >= 4 \
            else np.dtype(np.int32)
    if dt.kind == "f":
        return np.dtype(np.float32) if dt.itemsize <= 4 else np.dtype(np.float64)
    raise InputError(f"capacities must be numbers, got dtype {dt}")


def _terminals(source, sink, dtype):
    source = np.ascontiguousarray(source, dtype=dtype).ravel()
    sink = np.ascontiguousarray(sink, dtype=dtype).ravel()
    if (source < 0).any() or (sink < 0).any():
        raise InputError("terminal capacities must be non-negative")
    common = np.minimum(source, sink)
    if dtype.kind == "f":
        flow0 = float(common.astype(np.float64).sum())
    else:
        flow0 = int(common.astype(np.int64).sum())
    return (source - sink).astype(dtype), flow0


def build_graph(n_nodes, tails, heads, caps, rev_caps, source_caps, sink_caps):
    """A general graph from an edge list.

    Parameters
    ----------
    n_nodes : int
    tails, heads : (E,) int
        Edge end points, node indices in ``[0, n_nodes)``; self loops are ignored.
    caps, rev_caps : (E,) float or int
        Capacity from tail to head and from head to tail (non-negative).
    source_caps, sink_caps : (n_nodes,) float or int
        Capacity from the source to each node and from each node to the sink (non-negative).

    Returns
    -------
    Graph
        Capacities in float32 / float64 / int32 / int64 after the widest input type.
    """
    n = int(n_nodes)
    tails = np.ascontiguousarray(tails, dtype=np.int64).ravel()
    heads = np.ascontiguousarray(heads, dtype=np.int64).ravel()
    if n <= 0:
        raise InputError(f"a graph needs at least one node, got n_nodes={n_nodes}")
    if (tails.shape != heads.shape or np.shape(caps) != tails.shape
            or np.shape(rev_caps) != tails.shape):
        raise InputError("tails, heads, caps and rev_caps must be 1-D arrays of one length")
    if np.shape(source_caps) != (n,) or np.shape(sink_caps) != (n,):
        raise InputError(f"source_caps and sink_caps must have shape ({n},)")
    if tails.size and (min(tails.min(), heads.min()) < 0 or max(tails.max(), heads.max()) >= n):
        raise InputError(f"edge end points must be node indices in [0, {n})")
    dtype = _cap_dtype(caps, rev_caps, source_caps, sink_caps)
    caps = np.ascontiguousarray(caps, dtype=dtype)
    rev_caps = np.ascontiguousarray(rev_caps, dtype=dtype)
    if (caps < 0).any() or (rev_caps < 0).any():
        raise InputError("edge capacities must be non-negative")
    first, head, sister, cap = _build_csr(n, tails, heads, caps, rev_caps)
    tr_cap, flow0 = _terminals(source_caps, sink_caps, dtype)
    return Graph(first, head, sister, cap, tr_cap, flow0)


@numba.njit(cache=True, nogil=True)
def grid_topology(h, w):
    """CSR arrays of a 4-connected ``h`` x ``w`` grid (node ``y * w + x``).

    Arcs of a node are ordered right, down, left, up (those that exist).

    Returns
    -------
    first : (h * w + 1,) int32
    head, sister : (M,) int32
    direction : (M,) uint8
        0 right, 1 down, 2 left, 3 up.
    """
    n = h * w
    first = np.empty(n + 1, np.int32)
    c = 0
    for y in range(h):
        for x in range(w):
            first[y * w + x] = c
            c += (x + 1 < w) + (y + 1 < h) + (x > 0) + (y > 0)
    first[n] = c
    head = np.empty(c, np.int32)
    sister = np.empty(c, np.int32)
    direction = np.empty(c, np.uint8)
    for y in range(h):
        for x in range(w):
            p = y * w + x
            a = first[p]
            if x + 1 < w:
                head[a] = p + 1
                direction[a] = 0
                a += 1
            if y + 1 < h:
                head[a] = p + w
                direction[a] = 1
                a += 1
            if x > 0:
                head[a] = p - 1
                direction[a] = 2
                a += 1
            if y > 0:
                head[a] = p - w
                direction[a] = 3
                a += 1
    # sisters: right of p <-> left of p+1; down of p <-> up of p+w
    for y in range(h):
        for x in range(w):
            p = y * w + x
            a = first[p]
            if x + 1 < w:
                q = p + 1
                b = first[q] + (x + 2 < w) + (y + 1 < h)  # q's left arc
                sister[a] = b
                sister[b] = a
                a += 1
            if y + 1 < h:
                q = p + w
                b = first[q] + (x + 1 < w) + (y + 2 < h) + (x > 0)  # q's up arc
                sister[a] = b
                sister[b] = a
    return first, head, sister, direction


@numba.njit(cache=True, nogil=True)
def _grid_caps(first, head, direction, w, right, right_rev, down, down_rev, cap):
    n = first.shape[0] - 1
    for p in range(n):
        y = p // w
        x = p - y * w
        for a in range(first[p], first[p + 1]):
            d = direction[a]
            if d == 0:
                cap[a] = right[y, x]
            elif d == 1:
                cap[a] = down[y, x]
            elif d == 2:
                cap[a] = right_rev[y, x - 1]
            else:
                cap[a] = down_rev[y - 1, x]


def grid_graph(source, sink, right, down, right_rev=None, down_rev=None):
    """A 4-connected grid graph, node ``(y, x)`` numbered ``y * W + x``.

    Parameters
    ----------
    source, sink : (H, W) float or int
        Terminal capacities (non-negative).
    right : (H, W - 1)
        Capacity of the arc ``(y, x) -> (y, x + 1)``.
    down : (H - 1, W)
        Capacity of the arc ``(y, x) -> (y + 1, x)``.
    right_rev, down_rev : same shapes, optional
        Capacities of the reverse arcs ``(y, x + 1) -> (y, x)`` and ``(y + 1, x) -> (y, x)``;
        by default equal to ``right`` / ``down`` (an undirected grid).

    Returns
    -------
    Graph
    """
    source = np.asarray(source)
    if source.ndim != 2 or min(source.shape) < 1:
        raise InputError(f"grid terminal capacities must be (H, W), got shape {source.shape}")
    h, w = source.shape
    right_rev = right if right_rev is None else right_rev
    down_rev = down if down_rev is None else down_rev
    for name, arr, shape in (("sink", sink, (h, w)), ("right", right, (h, w - 1)),
                             ("down", down, (h - 1, w)), ("right_rev", right_rev, (h, w - 1)),
                             ("down_rev", down_rev, (h - 1, w))):
        if np.shape(arr) != shape:
            raise InputError(f"grid_graph: {name} must have shape {shape}, got {np.shape(arr)}")
    dtype = _cap_dtype(source, sink, right, down, right_rev, down_rev)
    edges = [np.ascontiguousarray(a, dtype=dtype) for a in (right, right_rev, down, down_rev)]
    if any((e < 0).any() for e in edges):
        raise InputError("edge capacities must be non-negative")
    first, head, sister, direction = grid_topology(h, w)
    cap = np.empty(head.shape[0], dtype)
    # reshape empty edge arrays so numba sees 2-D arrays of at least one row
    e2 = [e if e.size else np.zeros((1, 1), dtype) for e in edges]
    _grid_caps(first, head, direction, w, e2[0], e2[1], e2[2], e2[3], cap)
    tr_cap, flow0 = _terminals(source, sink, dtype)
    return Graph(first, head, sister, cap, tr_cap, flow0)


def maxflow(graph):
    """Maximum flow and minimum cut of ``graph`` (which is left unchanged).

    Parameters
    ----------
    graph : Graph
        From :func:`build_graph` or :func:`grid_graph`.

    Returns
    -------
    flow : float or int
        The maximum flow value (= the capacity of the minimum cut); int for integer capacities.
    segment : (N,) uint8
        0 for nodes on the source side of the cut, 1 for the sink side.
    """
    rcap = graph.cap.copy()
    tr = graph.tr_cap.copy()
    segment = np.empty(graph.n_nodes, np.uint8)
    bk_maxflow(graph.first, graph.head, graph.sister, rcap, tr, segment)
    pos = graph.tr_cap > 0
    if graph.cap.dtype.kind == "f":
        pushed = (graph.tr_cap[pos].astype(np.float64) - tr[pos].astype(np.float64)).sum()
        return float(pushed) + float(graph.flow0), segment
    pushed = (graph.tr_cap[pos].astype(np.int64) - tr[pos].astype(np.int64)).sum()
    return int(pushed) + int(graph.flow0), segment


def cut_capacity(graph, segment, source_caps=None, sink_caps=None):
    """Capacity of the cut given by ``segment`` (0 source side, 1 sink side), in float64.

    The terminal part is taken from ``graph.tr_cap`` and ``graph.flow0`` unless the original
    ``source_caps`` / ``sink_caps`` are given.
    """
    seg = np.asarray(segment).astype(bool)
    tails = np.repeat(np.arange(graph.n_nodes), np.diff(graph.first))
    cut_arcs = ~seg[tails] & seg[graph.head]
    total = graph.cap[cut_arcs].astype(np.float64).sum()
    if source_caps is not None:
        src = np.asarray(source_caps, np.float64).ravel()
        snk = np.asarray(sink_caps, np.float64).ravel()
        return total + src[seg].sum() + snk[~seg].sum()
    tr = graph.tr_cap.astype(np.float64)
    return total + float(graph.flow0) + tr[seg & (tr > 0)].sum() - tr[~seg & (tr < 0)].sum()
