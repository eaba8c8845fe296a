"""Mesh clean-up: degenerate and duplicate faces, small connected components, unreferenced
vertices; holes found as boundary loops (edges used by one face only) and reported."""

from dataclasses import dataclass, field

import numba
import numpy as np

from ..errors import InputError
from ..results import Mesh


@dataclass
class CleanReport:
    """What :func:`clean_mesh` did and found.

    Attributes
    ----------
    components : int
        Connected components before clean-up.
    components_removed : int
    faces_removed : int
        Degenerate, duplicate and small-component faces removed.
    vertices_removed : int
    holes : list of (K_i,) int64 arrays
        Boundary loops of the cleaned mesh, as vertex indices in order.
    hole_perimeters : list of float
        Length of each loop (metres).
    """

    components: int
    components_removed: int
    faces_removed: int
    vertices_removed: int
    holes: list = field(default_factory=list)
    hole_perimeters: list = field(default_factory=list)

    @property
    def watertight(self):
        return not self.holes


def _check_mesh(vertices, faces):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"mesh vertices must have shape (N, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"mesh faces must have shape (M, 3), got {f.shape}")
    f = f.astype(np.int64)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise InputError("mesh faces index vertices that do not exist")
    if not np.all(np.isfinite(v)):
        raise InputError("mesh vertices contain NaN or inf")
    return v, f


def face_components(faces, n_vertices):
    """Connected components of a mesh (faces sharing a vertex are connected).

    Returns
    -------
    count : int
    labels : (M,) int64
        Component of each face.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return 0, np.zeros(0, np.int64)
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    g = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    _, vlab = connected_components(g, directed=False)
    _, flab = np.unique(vlab[f[:, 0]], return_inverse=True)
    return int(flab.max()) + 1, flab.astype(np.int64)


@numba.njit(cache=True, nogil=True)
def _trace_loops(start, end, n_vertices):
    m = start.shape[0]
    nxt = -np.ones(n_vertices, np.int64)
    edge_of = -np.ones(n_vertices, np.int64)
    for e in range(m):
        nxt[start[e]] = end[e]
        edge_of[start[e]] = e
    used = np.zeros(m, np.bool_)
    order = np.empty(m, np.int64)
    offsets = [0]
    pos = 0
    for e in range(m):
        if used[e]:
            continue
        v = start[e]
        first = v
        steps = 0
        while True:
            ee = edge_of[v]
            if ee < 0 or used[ee]:
                break
            used[ee] = True
            order[pos] = v
            pos += 1
            v = nxt[v]
            steps += 1
            if v == first or steps > m:
                break
        offsets.append(pos)
    return order[:pos], np.array(offsets, np.int64)


def boundary_loops(faces, n_vertices=None):
    """Holes of a mesh: chains of boundary edges (edges used by exactly one face).

    Parameters
    ----------
    faces : (M, 3) int
    n_vertices : int, optional

    Returns
    -------
    list of (K_i,) int64
        Vertex indices around each loop, in the order of the faces' winding.
    """
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return []
    n_vertices = int(f.max()) + 1 if n_vertices is None else int(n_vertices)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(e, axis=1)
    _, inv, cnt = np.unique(key[:, 0] * n_vertices + key[:, 1], return_inverse=True,
                            return_counts=True)
    b = e[cnt[inv] == 1]
    if len(b) == 0:
        return []
    order, offsets = _trace_loops(b[:, 0].copy(), b[:, 1].copy(), n_vertices)
    return [order[offsets[i]:offsets[i + 1]] for i in range(len(offsets) - 1)
            if offsets[i + 1] - offsets[i] >= 3]


def clean_mesh(mesh, min_faces=None, min_fraction=0.01, keep_largest=False):
    """Remove degenerate / duplicate faces and small components; report holes.

    Parameters
    ----------
    mesh : Mesh
    min_faces : int, optional
        Components with fewer faces are removed (default ``min_fraction`` of the largest).
    min_fraction : float
        Used when ``min_faces`` is None.
    keep_largest : bool
        Keep only the largest component.

    Returns
    -------
    mesh : Mesh
        The cleaned mesh (vertex colours, normals and attributes carried along).
    report : CleanReport
    """
    v, f = _check_mesh(mesh.vertices, mesh.faces)
    m0, n0 = len(f), len(v)
    # degenerate (repeated index or zero area) and duplicate faces
    area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]) & (area2 > 0)
    f = f[ok]
    if len(f):
        _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
        f = f[np.sort(first)]
    count, lab = face_components(f, len(v))
    removed = 0
    if count > 1:
        sizes = np.bincount(lab, minlength=count)
        if keep_largest:
            keep_c = sizes == sizes.max()
            keep_c[np.argmax(sizes):][1:] = False
        else:
            if min_faces is not None:
                thr = int(min_faces)
            else:
                thr = max(1, int(min_fraction * sizes.max()))
            keep_c = sizes >= thr
        removed = int(count - keep_c.sum())
        f = f[keep_c[lab]]
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    kept = np.flatnonzero(used)
    remap = -np.ones(len(v), np.int64)
    remap[kept] = np.arange(len(kept))
    f = remap[f]
    V = v[kept]

    def sl(a):
        return None if a is None else np.asarray(a)[kept]

    attrs = {k: np.asarray(a)[kept] for k, a in (mesh.attributes or {}).items()
             if np.asarray(a).shape[:1] == (n0,)}
    out = Mesh(V, f, sl(mesh.colors), sl(mesh.normals), attrs)
    loops = boundary_loops(f, len(V))
    per = [float(np.linalg.norm(V[lp] - V[np.roll(lp, -1)], axis=1).sum()) for lp in loops]
    rep = CleanReport(count, removed, m0 - len(f), n0 - len(V), loops, per)
    return out, rep
