"""Feature tracking: Shi-Tomasi corners followed by pyramidal Lucas-Kanade (KLT).

Each frame, the live tracks are followed into the next frame by ``cv2.calcOpticalFlowPyrLK``
and back again; a track whose backward position misses its start by more than ``fb_max_px``
(the forward-backward check) dies. When the live tracks thin out, new corners
(``cv2.goodFeaturesToTrack``) are seeded away from the live ones. The result is the track
matrix of the factorization and bundle-adjustment steps.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError
from ..progress import check_cancelled, report


@dataclass
class Tracks:
    """Tracked features.

    Attributes
    ----------
    uv : (F, T, 2) float64
        Pixel positions (OpenCV convention) of T tracks in F frames, NaN where missing.
    start, end : (T,) int
        First frame and one past the last frame of each track.
    stats : dict
        ``lengths`` (T,) frames per track, ``alive`` (F,) tracks alive per frame, ``born``
        (F,) tracks seeded per frame, ``died`` (F,) tracks lost per frame, ``mean_length``,
        ``median_length``.
    """

    uv: np.ndarray
    start: np.ndarray
    end: np.ndarray
    stats: dict

    def visibility(self):
        """(F, T) bool: where each track is seen."""
        return np.all(np.isfinite(self.uv), axis=2)


def to_uint8(image):
    """A float image (linear, [0, 1]) or uint8 image -> (H, W) uint8 gray for OpenCV."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[..., :3].mean(axis=2) if img.shape[2] >= 3 else img[..., 0]
    if img.dtype == np.uint8:
        return img
    if not np.all(np.isfinite(img)):
        raise InputError("an image contains NaN or inf; tracking needs finite images")
    img = np.clip(img.astype(np.float64), 0.0, 1.0)
    img = img ** (1.0 / 2.2)                 # linear radiance -> display-like contrast
    return (img * 255.0 + 0.5).astype(np.uint8)


def presmooth(images, sigma_px=1.0):
    """Gaussian-smoothed copies of the frames (float32), or the frames as they are if sigma is 0.

    Renders with few samples per pixel carry white noise, and fine texture aliases at small
    image sizes; both make corners jitter and descriptors differ between frames. A blur of
    about one pixel removes most of it.

    Parameters
    ----------
    images : sequence of (H, W) arrays
    sigma_px : float
        Standard deviation of the Gaussian (pixels).

    Returns
    -------
    list of (H, W) arrays: uint8 frames stay uint8, others become float32
    """
    if sigma_px <= 0:
        return list(images)
    return [cv2.GaussianBlur(im if np.asarray(im).dtype == np.uint8 else
                             np.asarray(im, np.float32), (0, 0), float(sigma_px))
            for im in images]


def track_features(images, max_corners=800, quality=0.005, min_distance=7, window=21,
                   levels=3, fb_max_px=0.7, reseed_fraction=0.8, mask=None, progress=None,
                   cancelled=None):
    """Track corners through an image sequence (KLT with a forward-backward check).

    Parameters
    ----------
    images : sequence of (H, W) or (H, W, 3) arrays
        Frames in order (float linear in [0, 1] or uint8).
    max_corners : int
        Upper bound on live tracks; new corners are seeded when fewer than
        ``reseed_fraction * max_corners`` survive.
    quality : float
        Shi-Tomasi quality level (fraction of the best corner's response).
    min_distance : float
        Minimum distance between corners (pixels); also keeps new corners off live tracks.
    window : int
        KLT window size (pixels).
    levels : int
        Pyramid levels beyond the full resolution.
    fb_max_px : float
        Largest forward-backward error a track survives (pixels).
    mask : (H, W) bool, optional
        Where corners may be seeded.

    Returns
    -------
    Tracks
    """
    frames = [to_uint8(im) for im in images]
    if len(frames) < 2:
        raise InputError(f"tracking needs at least 2 frames, got {len(frames)}")
    h, w = frames[0].shape
    if any(f.shape != (h, w) for f in frames):
        raise InputError("all frames must have the same size to be tracked")
    F = len(frames)
    lk = dict(winSize=(int(window), int(window)), maxLevel=int(levels),
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    seed_mask = np.full((h, w), 255, np.uint8) if mask is None else \
        np.where(np.asarray(mask, bool), 255, 0).astype(np.uint8)
    cols = []                                  # per track: (start frame, list of positions)
    live_ids = np.zeros(0, dtype=np.int64)
    live_pts = np.zeros((0, 2), dtype=np.float32)
    born = np.zeros(F, dtype=np.int64)
    died = np.zeros(F, dtype=np.int64)
    positions = {}                             # frame -> (ids, pts)

    def seed(frame_idx, img, live):
        m = seed_mask.copy()
        if len(live):                          # keep new corners off the live tracks
            near = np.full((h, w), 255, np.uint8)
            xi = np.clip(np.rint(live[:, 0]).astype(int), 0, w - 1)
            yi = np.clip(np.rint(live[:, 1]).astype(int), 0, h - 1)
            near[yi, xi] = 0
            r = int(min_distance)
            near = cv2.erode(near, cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                             (2 * r + 1, 2 * r + 1)))
            m = np.minimum(m, near)
        want = int(max_corners) - len(live)
        if want <= 0:
            return np.zeros((0, 2), np.float32)
        c = cv2.goodFeaturesToTrack(img, maxCorners=want, qualityLevel=float(quality),
                                    minDistance=float(min_distance), mask=m, blockSize=7)
        if c is None:
            return np.zeros((0, 2), np.float32)
        c = c.reshape(-1, 2).astype(np.float32)
        cv2.cornerSubPix(img, c, (5, 5), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01))
        return c

    def add_new(frame_idx, pts):
        nonlocal live_ids, live_pts
        start_id = len(cols)
        cols.extend([frame_idx] * len(pts))
        live_ids = np.concatenate([live_ids, np.arange(start_id, start_id + len(pts))])
        live_pts = np.concatenate([live_pts, pts]).astype(np.float32)
        born[frame_idx] += len(pts)

    add_new(0, seed(0, frames[0], live_pts))
    positions[0] = (live_ids.copy(), live_pts.copy())
    for f in range(1, F):
        check_cancelled(cancelled)
        prev, cur = frames[f - 1], frames[f]
        if len(live_pts):
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, cur, live_pts.reshape(-1, 1, 2), None, **lk)
            p0, st0, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **lk)
            p1, p0 = p1.reshape(-1, 2), p0.reshape(-1, 2)
            fb = np.linalg.norm(p0 - live_pts, axis=1)
            ok = (st1.ravel() == 1) & (st0.ravel() == 1) & (fb <= fb_max_px) & \
                (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
            died[f] = int((~ok).sum())
            live_ids, live_pts = live_ids[ok], p1[ok].astype(np.float32)
        if len(live_pts) < reseed_fraction * max_corners:
            add_new(f, seed(f, cur, live_pts))
        positions[f] = (live_ids.copy(), live_pts.copy())
        report(progress, f / (F - 1), f"tracking frame {f + 1}/{F}: {len(live_pts)} tracks")
    T = len(cols)
    uv = np.full((F, T, 2), np.nan)
    for f, (ids, pts) in positions.items():    # loop over frames, vectorized over tracks
        uv[f, ids] = pts
    vis = np.all(np.isfinite(uv), axis=2)
    start = np.asarray(cols, dtype=np.int64)
    lengths = vis.sum(axis=0)
    end = start + lengths
    stats = {"lengths": lengths, "alive": vis.sum(axis=1), "born": born, "died": died,
             "mean_length": float(lengths.mean()) if T else 0.0,
             "median_length": float(np.median(lengths)) if T else 0.0, "tracks": int(T)}
    return Tracks(uv, start, end, stats)


def filter_tracks(tracks, min_length=3):
    """Keep tracks seen in at least ``min_length`` frames; returns a new :class:`Tracks`."""
    keep = tracks.stats["lengths"] >= min_length
    uv = tracks.uv[:, keep]
    vis = np.all(np.isfinite(uv), axis=2)
    lengths = vis.sum(0)
    stats = dict(tracks.stats, lengths=lengths, alive=vis.sum(1), tracks=int(keep.sum()),
                 mean_length=float(lengths.mean()) if keep.any() else 0.0,
                 median_length=float(np.median(lengths)) if keep.any() else 0.0)
    return Tracks(uv, tracks.start[keep], tracks.end[keep], stats)


def drop_shared_observations(tracks, tol_px=0.5):
    """One track per image feature: where tracks meet within ``tol_px`` in one frame, only the
    longest keeps its observation there.

    Two tracks on one image position would become two 3D points sharing one 2D observation
    (SIFT gives a keypoint once per dominant orientation; two KLT tracks can slide onto one
    corner). Returns a new :class:`Tracks`; ``stats["shared_observations_dropped"]`` counts the
    observations removed.
    """
    from scipy.spatial import cKDTree
    uv = tracks.uv.copy()
    vis = np.all(np.isfinite(uv), axis=2)
    lengths = vis.sum(axis=0)
    dropped = 0
    for f in range(uv.shape[0]):                   # loop over frames; pairs found by a k-d tree
        ids = np.nonzero(vis[f])[0]
        if len(ids) < 2:
            continue
        pairs = cKDTree(uv[f, ids]).query_pairs(float(tol_px), output_type="ndarray")
        if not len(pairs):
            continue
        a, b = ids[pairs[:, 0]], ids[pairs[:, 1]]
        # the shorter of each pair loses this observation (ties: the later track)
        lose = np.where((lengths[a] > lengths[b]) | ((lengths[a] == lengths[b]) & (a < b)), b, a)
        lose = np.unique(lose)
        uv[f, lose] = np.nan
        dropped += len(lose)
    vis = np.all(np.isfinite(uv), axis=2)
    lengths = vis.sum(axis=0)
    stats = dict(tracks.stats, lengths=lengths, alive=vis.sum(1),
                 shared_observations_dropped=int(dropped),
                 mean_length=float(lengths.mean()) if len(lengths) else 0.0,
                 median_length=float(np.median(lengths)) if len(lengths) else 0.0)
    return Tracks(uv, tracks.start, tracks.end, stats)


def track_plot_rows(tracks, every=1):
    """Rows for the lecture's track plot: (frame, track index, u, v) of every ``every``-th frame.

    Returns
    -------
    (K, 4) float64
    """
    F = tracks.uv.shape[0]
    fr = np.arange(0, F, max(1, int(every)))
    sub = tracks.uv[fr]
    ok = np.all(np.isfinite(sub), axis=2)
    fi, ti = np.nonzero(ok)
    return np.column_stack([fr[fi], ti, sub[fi, ti, 0], sub[fi, ti, 1]]).astype(np.float64)


def track_plot_image(uv, width, height, every=1, background=None):
    """The lecture's track plot as an image: each track as a line through its positions in
    every ``every``-th frame, coloured by how many frames it lasts (blue short, red long).

    Parameters
    ----------
    uv : (F, T, 2) track matrix (pixels, NaN missing)
    width, height : int
        Image size (pixels).
    every : int
        Frame step of the plot (the lecture's: every 50th frame of 800).
    background : (H, W) or (H, W, 3) float image in [0, 1], optional
        Drawn dimmed under the tracks (e.g. the first frame).

    Returns
    -------
    (H, W, 3) float32 RGB image in [0, 1]
    """
    uv = np.asarray(uv, dtype=np.float64)
    canvas = np.zeros((int(height), int(width), 3), np.uint8)
    if background is not None:
        bg = np.asarray(background, np.float64)
        bg = bg[..., :3].mean(axis=2) if bg.ndim == 3 else bg
        canvas[:] = (np.clip(bg, 0, 1) ** (1 / 2.2) * 80).astype(np.uint8)[..., None]
    sub = uv[::max(1, int(every))]
    seen = np.all(np.isfinite(sub), axis=2)
    lengths = np.all(np.isfinite(uv), axis=2).sum(axis=0)
    bins = np.minimum((8 * lengths / max(1, lengths.max())).astype(int), 7)
    colors = cv2.applyColorMap(np.linspace(0, 255, 8).astype(np.uint8)[:, None],
                               cv2.COLORMAP_JET)[:, 0]
    for b in range(8):                                    # one polyline call per colour
        lines = [np.rint(sub[seen[:, t], t] * 4).astype(np.int32)
                 for t in np.nonzero((bins == b) & (seen.sum(axis=0) >= 2))[0]]
        if lines:
            cv2.polylines(canvas, lines, False, tuple(int(c) for c in colors[b]), 1,
                          cv2.LINE_AA, shift=2)
    return canvas[..., ::-1].astype(np.float32) / 255.0
