"""KLT tracking on a synthetic sequence: a noise texture shifted and rotated by cv2.warpAffine."""

import cv2
import numpy as np
import pytest

from scanlab.core.errors import InputError
from scanlab.core.sfm.tracking import (filter_tracks, presmooth, track_features,
                                       track_plot_image, track_plot_rows)


@pytest.fixture(scope="module")
def sequence():
    rng = np.random.default_rng(0)
    big = cv2.GaussianBlur(rng.random((600, 600)).astype(np.float32), (0, 0), 2.0)
    big = (big - big.min()) / (big.max() - big.min())
    As, imgs = [], []
    for f in range(30):       # 0.5 deg and (1.5, 0.7) px more per frame
        A = cv2.getRotationMatrix2D((300.0, 300.0), 0.5 * f, 1.0)
        A[:, 2] += (1.5 * f - 140.0, 0.7 * f - 180.0)
        As.append(A)
        imgs.append(cv2.warpAffine(big, A, (320, 240), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REFLECT))
    return imgs, As


def test_tracks_follow_the_known_motion(sequence):
    imgs, As = sequence
    tr = track_features(imgs, max_corners=300)
    vis = tr.visibility()
    errs = []
    for f in range(1, len(imgs)):
        sel = vis[f] & (tr.start < f)
        p0 = tr.uv[tr.start[sel], np.nonzero(sel)[0]]
        inv = np.array([cv2.invertAffineTransform(As[k]) for k in tr.start[sel]])
        texture = np.einsum("nij,nj->ni", inv[:, :, :2], p0) + inv[:, :, 2]
        pred = texture @ As[f][:, :2].T + As[f][:, 2]      # where the start point moved to
        errs.append(np.linalg.norm(pred - tr.uv[f, sel], axis=1))
    e = np.concatenate(errs)
    assert len(e) > 3000
    assert np.median(e) < 0.3                               # pixels
    assert np.quantile(e, 0.95) < 1.0


def test_reseeding_and_statistics(sequence):
    imgs, _ = sequence
    tr = track_features(imgs, max_corners=300, reseed_fraction=0.99)
    st = tr.stats
    assert st["born"][0] > 100 and st["born"][1:].sum() > 0          # re-seeded as they die
    assert st["alive"].min() >= 0.5 * 300
    assert st["lengths"].sum() == np.isfinite(tr.uv[..., 0]).sum()
    np.testing.assert_array_equal(tr.end - tr.start, st["lengths"])   # contiguous tracks
    long = filter_tracks(tr, 10)
    assert long.stats["lengths"].min() >= 10
    rows = track_plot_rows(tr, every=10)
    assert set(np.unique(rows[:, 0])) <= {0.0, 10.0, 20.0}


def test_bad_sequences_raise():
    with pytest.raises(InputError, match="at least 2 frames"):
        track_features([np.zeros((20, 20))])
    with pytest.raises(InputError, match="same size"):
        track_features([np.zeros((20, 20)), np.zeros((21, 20))])
    bad = np.zeros((20, 20))
    bad[3, 3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        track_features([bad, bad])


def test_presmooth_removes_white_noise_and_keeps_the_type():
    rng = np.random.default_rng(3)
    noise = rng.normal(0.5, 0.1, (64, 64)).astype(np.float32)
    out = presmooth([noise], 1.0)[0]
    assert out.dtype == np.float32
    # a unit Gaussian blur passes 1 / (4 pi sigma^2) of white noise's variance
    assert out[8:-8, 8:-8].std() == pytest.approx(0.1 / np.sqrt(4 * np.pi), rel=0.15)
    u8 = presmooth([(noise * 255).astype(np.uint8)], 1.0)[0]
    assert u8.dtype == np.uint8 and abs(float(u8.mean()) - 127.5) < 3
    assert presmooth([noise], 0.0)[0] is noise


def test_track_plot_image_draws_the_tracks_through_the_sampled_frames():
    uv = np.full((5, 2, 2), np.nan)
    uv[:, 0] = [[10.0, 10.0], [20.0, 10.0], [30.0, 10.0], [40.0, 10.0], [50.0, 10.0]]
    uv[1:3, 1] = [[10.0, 30.0], [12.0, 30.0]]             # seen in frames 1, 2 only
    img = track_plot_image(uv, 64, 40, every=2)
    assert img.shape == (40, 64, 3) and img.dtype == np.float32
    assert img[10, 15:45].sum(axis=1).min() > 0.3          # frames 0, 2, 4 joined by a line
    assert img[30].max() == 0                              # one sampled point: no line
    assert img[20].max() == 0 and img[:, 58:].max() == 0
    long_red = img[10, 30]
    assert long_red[0] > long_red[2]                       # the long track is red
