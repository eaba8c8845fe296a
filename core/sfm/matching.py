"""Feature re-identification: SIFT matches between frames join, verify and extend KLT tracks.

KLT follows a corner from one frame to the next and loses it at an occlusion, a large step or a
change of appearance; and at large steps a track can slide onto other texture while passing the
forward-backward check. The same surface point is seen again frames later (after an occlusion,
from the other side of the object, across the seam of a closed orbit). Here every frame gets
SIFT keypoints (RootSIFT descriptors); a keypoint on a KLT observation stands for it. Keypoints
are matched between frames close in the sequence and between key frames all around it (Lowe's
ratio test, mutual best matches). Each frame pair's matches, together with its frame-to-frame
KLT steps, are verified by the epipolar geometry (essential matrix when the intrinsics are
known, fundamental matrix otherwise; RANSAC). The verified links are the edges of a
graph over observations; its connected components (union-find in numba) are the new tracks. A
component that holds two observations in one frame is ambiguous there and loses both.
"""

import cv2
import numba
import numpy as np

from ..errors import InputError
from ..progress import check_cancelled, report
from .tracking import Tracks, to_uint8


def frame_pairs(frames, window=3, key_every=0):
    """Frame pairs to match: neighbours up to ``window`` apart, and all pairs of key frames.

    Parameters
    ----------
    frames : int
        Sequence length F.
    window : int
        Every pair (f, g) with ``0 < g - f <= window``.
    key_every : int
        Every ``key_every``-th frame is a key frame; all key-frame pairs are matched too (this
        finds points seen again after long gaps and closes an orbit). 0 = about 30 key frames
        (every frame of a short sequence: all pairs).

    Returns
    -------
    (P, 2) int64 array of (f, g), f < g, without repeats.
    """
    F = int(frames)
    f, g = np.triu_indices(F, 1)
    near = (g - f) <= int(window)
    every = int(key_every) if key_every and key_every > 0 else max(1, -(-F // 30))
    near |= (f % every == 0) & (g % every == 0)
    return np.stack([f[near], g[near]], axis=1).astype(np.int64)


def detect_features(image, max_features=600, contrast=0.01, extractor=None):
    """SIFT keypoints (own scale and orientation) and RootSIFT descriptors of one frame.

    Parameters
    ----------
    image : (H, W) uint8
    max_features : int
        Strongest keypoints kept.
    contrast : float
        SIFT contrast threshold (low: renders of fine texture have low contrast).

    Returns
    -------
    pts : (N, 2) float64 pixel positions (OpenCV convention)
    desc : (N, 128) float32 RootSIFT descriptors (Arandjelovic and Zisserman: L1-normalized,
        square-rooted, so that L2 distances compare like the Hellinger kernel)
    """
    sift = extractor or cv2.SIFT_create(nfeatures=int(max_features), contrastThreshold=contrast)
    kps, d = sift.detectAndCompute(image, None)
    if d is None or not kps:
        return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
    pts = np.array([k.pt for k in kps], np.float64)
    d = np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12))
    return pts, d.astype(np.float32)


def match_descriptors(da, db, ratio=0.8):
    """Mutual nearest neighbours that pass Lowe's ratio test.

    Parameters
    ----------
    da : (Na, D) float32, db : (Nb, D) float32

    Returns
    -------
    (M, 2) int64 pairs of row indices (into da, db).
    """
    if len(da) < 2 or len(db) < 2:
        return np.zeros((0, 2), np.int64)
    bf = cv2.BFMatcher(cv2.NORM_L2)
    ab = bf.knnMatch(da, db, k=2)
    ba = bf.match(db, da)
    back = np.full(len(db), -1, np.int64)
    for m in ba:                                   # loop over matches (one per descriptor)
        back[m.queryIdx] = m.trainIdx
    out = [(m[0].queryIdx, m[0].trainIdx) for m in ab
           if len(m) == 2 and m[0].distance < ratio * m[1].distance and
           back[m[0].trainIdx] == m[0].queryIdx]
    return np.array(out, np.int64).reshape(-1, 2)


def verify_pair(xa, xb, K=None, threshold_px=1.0):
    """Inliers of point matches under the epipolar geometry of two views (RANSAC).

    Parameters
    ----------
    xa, xb : (N, 2) matching pixel positions
    K : (3, 3), optional
        Intrinsics: essential matrix (5 points); without them the fundamental matrix (7 points).
    threshold_px : float
        Largest distance to the epipolar line (pixels).

    Returns
    -------
    (N,) bool inlier mask (all False when N is below 8 or no model is found).
    """
    n = len(xa)
    if n < 8:
        return np.zeros(n, bool)
    xa = np.ascontiguousarray(xa, np.float64)
    xb = np.ascontiguousarray(xb, np.float64)
    try:
        # plain RANSAC: OpenCV's USAC is several times faster and keeps more inliers, but on
        # the 160 x 120 demo orbit those extra links broke the reconstruction (6 of 24 frames)
        if K is not None:
            model, mask = cv2.findEssentialMat(xa, xb, np.asarray(K, np.float64),
                                               method=cv2.RANSAC, prob=0.999,
                                               threshold=float(threshold_px))
        else:
            model, mask = cv2.findFundamentalMat(xa, xb, cv2.FM_RANSAC, float(threshold_px),
                                                 0.999)
    except cv2.error:           # degenerate matches (all points alike) may make OpenCV assert
        return np.zeros(n, bool)
    if model is None or model.shape != (3, 3) or mask is None:
        return np.zeros(n, bool)
    return mask.ravel() > 0


@numba.njit(cache=True, nogil=True)
def _find(parent, i):
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:                       # path compression
        nxt = parent[i]
        parent[i] = root
        i = nxt
    return root


@numba.njit(cache=True, nogil=True)
def connected_components(n, edges):
    """Union-find labels of ``n`` nodes joined by ``edges`` (E, 2); labels are 0..C-1.

    Returns
    -------
    (n,) int64 component label of every node.
    """
    parent = np.arange(n)
    rank = np.zeros(n, np.int64)
    for e in range(edges.shape[0]):
        a = _find(parent, edges[e, 0])
        b = _find(parent, edges[e, 1])
        if a == b:
            continue
        if rank[a] < rank[b]:
            a, b = b, a
        parent[b] = a
        if rank[a] == rank[b]:
            rank[a] += 1
    label = -np.ones(n, np.int64)
    out = np.empty(n, np.int64)
    count = 0
    for i in range(n):
        r = _find(parent, i)
        if label[r] < 0:
            label[r] = count
            count += 1
        out[i] = label[r]
    return out


def link_tracks(tracks, images, K=None, window=3, key_every=0, ratio=0.8, threshold_px=1.0,
                max_features=600, contrast=0.01, merge_px=1.0, min_inliers=15,
                min_inlier_ratio=0.25, progress=None, cancelled=None):
    """Join, verify and extend KLT tracks by SIFT matching (see the module docstring).

    Parameters
    ----------
    tracks : Tracks
        KLT tracks of the sequence (:func:`core.sfm.tracking.track_features`); may hold no
        track (then the result is SIFT tracks alone).
    images : sequence of (H, W) or (H, W, 3) arrays
        The same frames.
    K : (3, 3), optional
        Intrinsics (pixels) for the essential-matrix check; None = fundamental matrix.
    window, key_every : int
        Which frame pairs are matched (:func:`frame_pairs`).
    ratio : float
        Lowe's ratio test threshold.
    threshold_px : float
        RANSAC threshold on the epipolar distance (pixels).
    max_features : int
        SIFT keypoints per frame.
    contrast : float
        SIFT contrast threshold (:func:`detect_features`).
    merge_px : float
        A SIFT keypoint this close to a KLT observation of the same frame is that observation
        (its descriptor re-identifies the KLT track in other frames).
    min_inliers, min_inlier_ratio : int, float
        A frame pair's matches count only when the epipolar model has this many inliers and
        this fraction of the candidate links (otherwise only its KLT steps are kept, unchecked).

    Returns
    -------
    Tracks
        The linked tracks (a track may skip frames). ``stats`` holds the statistics of the
        linked tracks, the KLT statistics under ``klt``, and ``links`` (verified links),
        ``joined`` (KLT tracks merged into another), ``klt_steps_rejected`` (frame-to-frame KLT
        steps the epipolar check refused).
    """
    F, T, _ = tracks.uv.shape
    frames = [to_uint8(im) for im in images]
    if len(frames) != F:
        raise InputError(f"link_tracks: {len(frames)} images for tracks over {F} frames")
    vis = tracks.visibility()
    obs_f, obs_t = np.nonzero(vis)                 # nodes 0..n_klt-1: the KLT observations
    n_klt = len(obs_f)
    node_of_obs = -np.ones((F, T), np.int64)
    node_of_obs[obs_f, obs_t] = np.arange(n_klt)
    node_frame = [obs_f]
    node_uv = [tracks.uv[obs_f, obs_t]]
    n_nodes = n_klt
    sift = cv2.SIFT_create(nfeatures=int(max_features), contrastThreshold=float(contrast))
    per_frame = []                                 # per frame: node of each keypoint, descriptors
    for f in range(F):                             # loop over frames
        check_cancelled(cancelled)
        pts, desc = detect_features(frames[f], max_features, extractor=sift)
        ids = np.empty(len(pts), np.int64)
        fresh = np.ones(len(pts), bool)
        live = np.nonzero(vis[f])[0]
        if len(live) and len(pts):
            d = np.linalg.norm(pts[:, None, :] - tracks.uv[f, live][None], axis=2)
            near = np.argmin(d, axis=1)
            hit = d[np.arange(len(pts)), near] <= merge_px
            # one keypoint per KLT observation: the nearest
            order = np.argsort(d[np.arange(len(pts)), near])
            _, first = np.unique(near[order], return_index=True)
            taken = np.zeros(len(pts), bool)
            taken[order[first]] = True
            hit &= taken
            ids[hit] = node_of_obs[f, live[near[hit]]]
            fresh = ~hit
        # SIFT gives a keypoint once per dominant orientation: one node per image position
        _, first, inv = np.unique(np.round(pts[fresh] * 64.0), axis=0, return_index=True,
                                  return_inverse=True)
        ids[fresh] = n_nodes + inv.ravel()
        n_nodes += len(first)
        node_frame.append(np.full(len(first), f))
        node_uv.append(pts[fresh][first])
        per_frame.append((ids, desc))
        report(progress, 0.3 * (f + 1) / F, f"features of frame {f + 1}/{F}")
    node_frame = np.concatenate(node_frame).astype(np.int64)
    node_uv = np.concatenate(node_uv)
    node_track = np.concatenate([obs_t, -np.ones(n_nodes - n_klt, np.int64)])
    pairs = frame_pairs(F, window, key_every)
    edges, rejected = [], 0
    for n, (f, g) in enumerate(pairs):              # loop over frame pairs
        check_cancelled(cancelled)
        ia, da = per_frame[f]
        ib, db = per_frame[g]
        m = match_descriptors(da, db, ratio)
        ea, eb = ia[m[:, 0]], ib[m[:, 1]]
        if g == f + 1:                              # KLT steps, checked with the matches
            klt = np.nonzero(vis[f] & vis[g])[0]
            ea = np.concatenate([node_of_obs[f, klt], ea])
            eb = np.concatenate([node_of_obs[g, klt], eb])
        cand = np.unique(np.stack([ea, eb], axis=1), axis=0) if len(ea) else \
            np.zeros((0, 2), np.int64)
        if not len(cand):
            continue
        step = (node_track[cand[:, 0]] >= 0) & (node_track[cand[:, 0]] == node_track[cand[:, 1]])
        inl = verify_pair(node_uv[cand[:, 0]], node_uv[cand[:, 1]], K, threshold_px) \
            if len(cand) >= 8 else np.zeros(len(cand), bool)
        # a model that few matches support may fit chance matches: trust no match then, and
        # keep the KLT steps unchecked
        if inl.sum() < max(int(min_inliers), 8) or inl.mean() < min_inlier_ratio:
            inl = step
        else:
            rejected += int((step & ~inl).sum())
        edges.append(cand[inl])
        report(progress, 0.3 + 0.7 * (n + 1) / len(pairs), f"matching frames {f}-{g}")
    edges = np.concatenate(edges) if edges else np.zeros((0, 2), np.int64)
    label = connected_components(n_nodes, np.ascontiguousarray(edges, np.int64))
    # a component with two observations in one frame: the links disagree there, drop both
    C = int(label.max()) + 1 if n_nodes else 0
    _, inv, cnt = np.unique(label * F + node_frame, return_inverse=True, return_counts=True)
    keep = cnt[inv] == 1
    uv = np.full((F, C, 2), np.nan)
    uv[node_frame[keep], label[keep]] = node_uv[keep]
    new_vis = np.all(np.isfinite(uv), axis=2)
    good = new_vis.sum(axis=0) >= 2
    uv, new_vis = uv[:, good], new_vis[:, good]
    lengths = new_vis.sum(axis=0)
    start = np.argmax(new_vis, axis=0)
    end = F - np.argmax(new_vis[::-1], axis=0)
    # KLT tracks per linked track (distinct KLT ids among its kept observations)
    kk = keep[:n_klt]
    joined = 0
    if kk.any():
        pairs_ct = np.unique(np.stack([label[:n_klt][kk], obs_t[kk]], axis=1), axis=0)
        per = np.bincount(pairs_ct[:, 0], minlength=C)[good]
        joined = int(np.maximum(per - 1, 0).sum())
    stats = {"lengths": lengths, "alive": new_vis.sum(axis=1), "born": tracks.stats["born"],
             "died": tracks.stats["died"], "tracks": int(uv.shape[1]),
             "mean_length": float(lengths.mean()) if len(lengths) else 0.0,
             "median_length": float(np.median(lengths)) if len(lengths) else 0.0,
             "klt": {k: tracks.stats[k] for k in ("tracks", "mean_length", "median_length")},
             "links": int(len(edges)), "joined": joined, "klt_steps_rejected": int(rejected)}
    return Tracks(uv, start.astype(np.int64), end.astype(np.int64), stats)
