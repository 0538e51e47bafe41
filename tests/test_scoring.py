"""The split scoring (meshedup.depth.scoring): sets partition X, known per-set errors, truth sets,
fills where no reference surface exists."""

from __future__ import annotations


import numpy as np
import pytest

from meshedup.depth.scoring import Scoreboard

THR = (1.25, 1.25 ** 2, 1.25 ** 3)
MIN_INV = 1.0 / 200.0


def _frame():
    """6 x 8 frame: laser plane at 2 m below row 0 (row 0: sky, no laser); the camera has the
    plane at 2.5 m (0.4) with a hole in rows 1-2, columns 0-3 (8 hole pixels in X)."""
    h, w = 6, 8
    inv_l = np.full((h, w), 0.5, np.float32)
    inv_l[0] = 0
    inv_c = np.full((h, w), 0.4, np.float32)
    inv_c[1:3, :4] = 0
    mask = inv_l > 0
    return inv_c, inv_l, mask


def _base(inv_c):
    return np.maximum(inv_c, MIN_INV), inv_c < MIN_INV


def test_sets_partition_X_and_have_the_known_errors():
    inv_c, inv_l, mask = _frame()
    perfect = (np.where(mask, inv_l, MIN_INV), ~mask)
    b = Scoreboard(["baseline", "perfect"], 1.0, THR, 80.0)
    b.add({"baseline": _base(inv_c), "perfect": perfect}, inv_c, inv_l, mask, MIN_INV)
    r = b.result()
    base = r["correctors"]["baseline"]
    n_all, n_s, n_h = (base[s]["pixels"] for s in ("all", "surface", "holes"))
    assert (n_all, n_s, n_h) == (40, 32, 8)
    assert n_s + n_h == n_all
    assert base["surface"]["pooled"]["rmse"] == pytest.approx(0.1)
    assert base["holes"]["pooled"]["rmse"] == pytest.approx(0.5 - MIN_INV)
    # squared-error shares add up to 1 and match the hand computation
    sq_s, sq_h = 32 * 0.1 ** 2, 8 * (0.5 - MIN_INV) ** 2
    assert r["shares"]["holes"]["baseline_sq_error_share"] == pytest.approx(sq_h / (sq_s + sq_h))
    assert (r["shares"]["holes"]["baseline_sq_error_share"]
            + r["shares"]["surface"]["baseline_sq_error_share"]) == pytest.approx(1.0)
    assert r["correctors"]["perfect"]["all"]["pooled"]["rmse"] == 0.0


def test_truth_sets_leave_out_moving_cars_and_score_the_laser():
    inv_c, inv_l, mask = _frame()
    inv_t = np.full_like(inv_l, 0.5)          # truth: the plane at 2 m everywhere ...
    inv_t[0, :4] = 0                          # ... except sky in the top-left
    dynamic = np.zeros(inv_l.shape, bool)
    dynamic[4:, :] = True                     # a moving car covers the bottom two rows
    inv_l_err = inv_l.copy()
    inv_l_err[mask] = 0.45                    # laser off by 0.05 1/m
    b = Scoreboard(["baseline"], 1.0, THR, 80.0, truth=True)
    b.add({"baseline": _base(inv_c)}, inv_c, inv_l_err, mask, MIN_INV, inv_t, dynamic)
    r = b.result()
    t = r["correctors"]["baseline"]["truth"]
    assert t["pixels"] == 40 - 16              # X minus the car's rows
    assert r["correctors"]["laser"]["truth"]["pooled"]["rmse"] == pytest.approx(0.05)
    assert r["correctors"]["baseline"]["truth_surface"]["pooled"]["rmse"] == pytest.approx(0.1)


def test_fills_where_no_reference_exists():
    inv_c, inv_l, mask = _frame()
    inv_t = np.full_like(inv_l, 0.5)
    inv_t[0, :4] = 0                          # sky (no truth) in the top-left of row 0
    dynamic = np.zeros(inv_l.shape, bool)
    everywhere = (np.full_like(inv_l, 0.3), np.zeros(inv_l.shape, bool))
    b = Scoreboard(["baseline", "fill_all"], 1.0, THR, 80.0, truth=True)
    b.add({"baseline": _base(inv_c), "fill_all": everywhere}, inv_c, inv_l, mask, MIN_INV, inv_t, dynamic)
    f = b.result()["fill_no_reference"]
    assert f["fill_all"]["pixels"] == 8 and f["fill_all"]["filled_fraction"] == 1.0
    assert f["fill_all"]["truth_empty_pixels"] == 4 and f["fill_all"]["filled_where_truth_empty"] == 1.0
    assert f["fill_all"]["filled_where_truth_surface"] == 1.0
    # the camera mesh has a surface on row 0 too (0.4 everywhere but the hole)
    assert f["baseline"]["filled_fraction"] == 1.0
    inv_c2 = inv_c.copy()
    inv_c2[0] = 0
    b2 = Scoreboard(["baseline"], 1.0, THR, 80.0)
    b2.add({"baseline": _base(inv_c2)}, inv_c2, inv_l, mask, MIN_INV)
    assert b2.result()["fill_no_reference"]["baseline"]["filled_fraction"] == 0.0
    assert "filled_where_truth_empty" not in b2.result()["fill_no_reference"]["baseline"]  # no truth given


def test_truth_scoring_needs_truth_frames():
    inv_c, inv_l, mask = _frame()
    b = Scoreboard(["baseline"], 1.0, THR, 80.0, truth=True)
    with pytest.raises(ValueError, match="inv_t"):
        b.add({"baseline": _base(inv_c)}, inv_c, inv_l, mask, MIN_INV)
