"""Non-learnt hole fillers (meshedup.depth.fillers) and the network prior (meshedup.learn.prior) on
hand-made frames with known answers."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from meshedup.core.config import load_params
from meshedup.learn.prior import PRIOR_CHANNELS, Prior, input_channels
from asserts import raises_bug
from meshedup.depth.fillers import FILLERS, FillerError, fill

CFG = load_params(Path(__file__).resolve().parents[1] / "params.yaml").references


def _two_planes() -> np.ndarray:
    """Left half a plane at 2 m (0.5 1/m), right half at 5 m (0.2 1/m); a hole of 3 columns
    inside each half, away from the seam."""
    inv = np.zeros((20, 40), np.float32)
    inv[:, :20], inv[:, 20:] = 0.5, 0.2
    inv[5:15, 4:7] = 0          # hole inside the 2 m plane
    inv[5:15, 30:33] = 0        # hole inside the 5 m plane
    return inv


@pytest.mark.parametrize("name", sorted(FILLERS))
def test_filler_fills_a_hole_inside_a_plane_with_the_plane(name):
    inv = _two_planes()
    out = fill(name, inv, CFG)
    surface = inv > 0
    assert np.array_equal(out[surface], inv[surface])            # surface untouched
    assert np.allclose(out[5:15, 4:7], 0.5, atol=1e-4)
    assert np.allclose(out[5:15, 30:33], 0.2, atol=1e-4)


def test_nearest_takes_the_nearest_surface_pixel():
    inv = np.zeros((1, 10), np.float32)
    inv[0, 0], inv[0, 9] = 0.5, 0.1
    out = fill("nearest", inv, CFG)
    assert np.allclose(out[0, 1:5], 0.5) and np.allclose(out[0, 5:9], 0.1)


def test_ipbasic_prefers_the_nearer_surface_and_extends_to_the_top():
    # a hole between a near (2 m) and a far (20 m) surface, 1 px from each: IP-Basic's
    # dilation of inverted depth takes the nearer one; rows above the top surface get its value
    inv = np.zeros((12, 9), np.float32)
    inv[4:, :4] = 0.5
    inv[4:, 5:] = 0.05
    out = fill("ipbasic", inv, CFG)
    assert out[8, 4] == pytest.approx(0.5, rel=1e-4)
    assert np.all(out[:4] > 0)                        # extended to the image top (sky filled)
    cfg = replace(CFG, ipbasic_extend_top=False, ipbasic_large_fill=1, ipbasic_small_fill=1,
                  ipbasic_close=1, ipbasic_dilate=1)
    out2 = fill("ipbasic", inv, cfg)
    assert np.all(out2[:3] == 0)                      # nothing invents the sky without those steps


def test_inpaint_stays_inside_the_data_range_with_border_holes():
    # the case that ruled out OpenCV's Telea method: holes touching the image border
    inv = np.full((94, 310), 0.5, np.float32)
    inv[40:50, 100:120] = 0
    inv[:10] = 0
    out = fill("inpaint", inv, CFG)
    assert np.allclose(out, 0.5, atol=1e-4)


def test_frames_without_surface_and_batches():
    empty = np.zeros((2, 6, 8), np.float32)
    for name in FILLERS:
        assert np.array_equal(fill(name, empty, CFG), empty)
    batch = np.stack([_two_planes(), _two_planes()[:, ::-1].copy()])
    out = fill("nearest", batch, CFG)
    assert out.shape == batch.shape
    assert np.array_equal(out[1], fill("nearest", batch[1], CFG))


def test_bad_inputs_are_named():
    with pytest.raises(FillerError, match="unknown filler 'bogus'"):
        fill("bogus", _two_planes(), CFG)
    bad = _two_planes()
    bad[0, 0] = np.nan
    with raises_bug("finite"):  # the fillers' callers hand them rendered inverse depth: a bug
        fill("nearest", bad, CFG)
    with pytest.raises(FillerError, match="ipbasic_dilate"):
        fill("ipbasic", _two_planes(), replace(CFG, ipbasic_dilate=4))


def test_prior_offset_makes_a_zero_residual_equal_the_filler():
    inv = _two_planes()[None]
    pri, offset, scale = Prior("nearest", CFG, 1.0).inputs(inv)
    assert pri.shape == (1, len(PRIOR_CHANNELS), 20, 40)
    filled = fill("nearest", inv[0], CFG)
    assert np.array_equal(pri[0, 0], filled)
    assert np.array_equal(pri[0, 1], (inv[0] == 0).astype(np.float32))
    # Δ* = offset + r with r = 0: corrected = inv_c - Δ* = the filled image
    assert np.allclose(inv[0] - offset[0], filled)
    assert np.all(offset[0][inv[0] > 0] == 0) and np.all(scale == 1)
    # relative: the output is scaled by the filled inverse depth
    _, offset_r, scale_r = Prior("nearest", CFG, 1.0, relative=True).inputs(inv)
    assert np.array_equal(offset_r, offset) and np.array_equal(scale_r[0], filled)
    assert input_channels(["invdepth"], Prior("nearest", CFG)) == ["invdepth", *PRIOR_CHANNELS]
    assert input_channels(["invdepth"], None) == ["invdepth"]


def test_config_filler_names_match_the_filler_functions():
    from meshedup.core.config import FILLER_NAMES

    assert tuple(FILLERS) == FILLER_NAMES
