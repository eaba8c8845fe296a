"""Scanline DP on an object against a flat black world, as a render of an untextured scene is.

Most pixels of such a pair cost the same at every disparity; the automatic occlusion cost must
come from the pixels that carry information, or it drops to zero and the whole object is
declared occluded (it was: 0 % of Suzanne within 1 % of the diagonal through the operators).
"""

import numpy as np

from scanlab.core.stereo import dp


def _pair(d=27, h=120, w=160):
    rng = np.random.default_rng(3)
    L = np.zeros((h, w), np.float32)
    L[40:80, 60:110] = rng.random((40, 50), dtype=np.float32) * 0.8 + 0.1
    R = np.zeros_like(L)
    R[:, :w - d] = L[:, d:]
    return L, R


def test_object_on_a_black_world_is_matched():
    L, R = _pair()
    disp = dp.pair(L, R, 20, 38, {"fill": "none"})
    inner = disp[42:78, 62:108]
    # measured: 100 % of the inner patch at 27 exactly; the old automatic cost gave 0 %
    assert np.mean(np.abs(inner - 27) <= 1) > 0.95


def test_automatic_occlusion_cost_ignores_flat_pixels():
    L, R = _pair()
    from scanlab.core.stereo.cost import cost_volume
    vol = cost_volume(L, R, 20, 38, "ad_census", 5)
    occ = dp.auto_occlusion(vol)
    patch = vol[45:75, 65:105].reshape(-1, vol.shape[2])
    # a fifth of the typical spread of the patch's costs above their typical best (0.2 default)
    expected = np.median(patch.min(1)) + 0.2 * np.median(patch.max(1) - patch.min(1))
    assert 0.5 * expected < occ < 2.0 * expected
