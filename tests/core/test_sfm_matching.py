"""Re-identification: SIFT matches verified by the epipolar geometry join and check KLT tracks."""

import numpy as np
import pytest

from scanlab.core import registry
from scanlab.core.sfm.matching import connected_components, frame_pairs, link_tracks, verify_pair
from ..scenes.sfm import orbit_scene, render_orbit_capture
from scanlab.core.sfm.tracking import track_features


def test_frame_pairs_cover_the_window_and_close_the_loop():
    p = {tuple(x) for x in frame_pairs(60, window=3, key_every=5)}
    assert all((f, f + k) in p for f in range(57) for k in (1, 2, 3))
    assert (0, 55) in p and (5, 50) in p                     # key frames: loop closure
    assert (1, 56) not in p and all(f < g for f, g in p)
    assert len(frame_pairs(24)) == 24 * 23 // 2              # short sequences: all pairs


def test_connected_components_match_scipy():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as peer
    rng = np.random.default_rng(0)
    n = 500
    edges = rng.integers(0, n, size=(300, 2))
    lab = connected_components(n, edges)
    k, ref = peer(coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), (n, n)),
                  directed=False)
    assert lab.max() + 1 == k
    # the same partition: a one-to-one map between the two labellings
    pairs = np.unique(np.stack([lab, ref], 1), axis=0)
    assert len(pairs) == k


def test_verify_pair_rejects_wrong_matches():
    sc = orbit_scene(frames=12, points=400, noise_px=0.3, seed=5)
    both = np.isfinite(sc.uv[0, :, 0]) & np.isfinite(sc.uv[1, :, 0])
    xa, xb = sc.uv[0, both], sc.uv[1, both].copy()
    rng = np.random.default_rng(1)
    wrong = rng.random(len(xa)) < 0.2
    xb[wrong] = rng.uniform([0, 0], [sc.width, sc.height], size=(int(wrong.sum()), 2))
    for K in (sc.K, None):                                   # essential and fundamental matrix
        inl = verify_pair(xa, xb, K, threshold_px=1.5)
        assert inl[~wrong].mean() > 0.9            # a minimal-sample model misses a few
        assert inl[wrong].mean() < 0.05
        same = np.tile([[10.0, 20.0]], (20, 1))              # degenerate: a mask, no error
        assert verify_pair(same, same + 1.0, K).shape == (20,)


@pytest.fixture(scope="module")
def wide_steps():
    """24 frames around a textured sphere: 15 degrees between frames, too far for KLT alone."""
    return render_orbit_capture(frames=24, width=200, height=150, focal_px=300.0, seed=3)


def test_linked_tracks_are_right_under_the_true_cameras(wide_steps):
    cap = wide_steps
    images = [cap.image(i, gray=True) for i in range(len(cap.frames))]
    K = cap.cameras[0].K
    klt = track_features(images)
    linked = link_tracks(klt, images, K)
    st = linked.stats
    assert st["klt_steps_rejected"] > 0 and st["links"] > 0
    assert st["lengths"].min() >= 2 and st["alive"].sum() == st["lengths"].sum()
    # the rays of one track meet the true sphere (radius 0.6 m) at one point when its links
    # are right: the spread of the ray-sphere hits of each track
    F, T, _ = linked.uv.shape
    hits = np.full((F, T, 3), np.nan)
    for f in range(F):                                       # loop over frames
        seen = np.isfinite(linked.uv[f, :, 0])
        o, d = cap.cameras[f].pixel_rays(linked.uv[f, seen])
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        b = np.sum(o * d, axis=1)
        disc = b * b - np.sum(o * o, axis=1) + 0.36
        hits[f, seen] = o + (-b - np.sqrt(np.where(disc > 0, disc, np.nan)))[:, None] * d
    on_sphere = np.isfinite(hits[..., 0]).sum(axis=0) >= 3
    h = hits[:, on_sphere]
    spread = np.nanmax(np.linalg.norm(h - np.nanmean(h, axis=0), axis=2), axis=0)
    n_long = int(on_sphere.sum())
    assert n_long > 500                                      # KLT alone: about 350
    assert np.median(spread) < 0.01                          # metres (radius 0.6 m)
    assert np.quantile(spread, 0.9) < 0.035                  # KLT alone: 0.045


def test_bundle_adjustment_places_every_frame_of_wide_steps(wide_steps):
    m = registry.get("bundle_adjustment")
    res = m.run(wide_steps, m.resolve({}))
    met = res.extras["metrics"]
    assert met["frames_placed"] == 24
    assert met["rotation_error_deg_max"] < 2.0               # KLT alone: 12 degrees
    assert met["center_error_max_frac_diameter"] < 0.02
    assert met["reprojection_rms_per_axis_px"] < 0.6
    assert res.extras["track_stats"]["klt"]["tracks"] > 0


def test_perspective_factorization_places_every_frame_of_wide_steps(wide_steps):
    # Sturm-Triggs on the largest complete block (3 frames here), upgraded with the known
    # intrinsics, then resection, intersection and short adjustments (measured 0.56 / 1.1 deg)
    m = registry.get("factorization")
    res = m.run(wide_steps, m.resolve({"camera_model": "perspective"}))
    met = res.extras["metrics"]
    assert met["frames_placed"] == 24
    assert met["rotation_error_deg_mean"] < 1.0
    assert met["rotation_error_deg_max"] < 2.5
    assert met["center_error_max_frac_diameter"] < 0.02
    assert met["reprojection_rms_per_axis_px"] < 0.6
