"""Metrics against hand-computed values (meshedup.depth.metrics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from meshedup.core.config import load_params
from asserts import raises_bug
from meshedup.depth.metrics import MetricAccumulator, MetricsError, Reference, correct, median_reference, nan_to_none

THR = (1.25, 1.25 ** 2, 1.25 ** 3)


def _acc(A: float = 1.0, cap: float = 80.0, edges=()) -> MetricAccumulator:
    return MetricAccumulator(A, THR, cap, edges)


def test_hand_computed_values():
    # laser: planes at 2, 4, 10 m; prediction at 2, 5, 5 m.
    gt = np.array([[0.5, 0.25, 0.1]])
    pred = np.array([[0.5, 0.2, 0.2]])
    acc = _acc()
    frame = acc.add(pred, gt, np.ones_like(gt))
    r = acc.result()["pooled"]
    assert r["rmse"] == pytest.approx(math.sqrt((0 + 0.05 ** 2 + 0.1 ** 2) / 3))
    # ratios 1, 1.25, 2: δ uses a strict "<", so 1.25 fails δ1 and passes δ2
    assert r["delta1"] == pytest.approx(1 / 3)
    assert r["delta2"] == pytest.approx(2 / 3)
    assert r["delta3"] == pytest.approx(2 / 3)
    assert r["abs_rel"] == pytest.approx((0 + 1 / 4 + 5 / 10) / 3)
    assert r["sq_rel"] == pytest.approx((0 + 1 / 4 + 25 / 10) / 3)
    assert r["rmse_m"] == pytest.approx(math.sqrt((0 + 1 + 25) / 3))
    assert r["rmse_log"] == pytest.approx(math.sqrt((math.log(5 / 4) ** 2 + math.log(0.5) ** 2) / 3))
    assert frame["rmse"] == pytest.approx(r["rmse"])


def test_delta_ratio_symmetry():
    gt = np.array([[0.5, 0.25, 0.1, 0.4]])
    pred = np.array([[0.45, 0.3, 0.2, 0.4]])
    a, b = _acc(), _acc()
    a.add(pred, gt, np.ones_like(gt))
    b.add(gt, pred, np.ones_like(gt))
    ra, rb = a.result()["pooled"], b.result()["pooled"]
    for k in ("rmse", "delta1", "delta2", "delta3"):
        assert ra[k] == pytest.approx(rb[k])
    # 2x too far and 2x too close are the same miss
    c = _acc()
    c.add(np.array([[0.25, 1.0]]), np.array([[0.5, 0.5]]), np.ones((1, 2)))
    assert c.frame_values()[0]["delta3"] == 0.0


def test_pooled_vs_per_image_differ():
    acc = _acc()
    acc.add(np.array([[0.7]]), np.array([[0.5]]), np.ones((1, 1)))         # 1 px, error 0.2, δ1 miss
    acc.add(np.full((1, 3), 0.6), np.full((1, 3), 0.5), np.ones((1, 3)))   # 3 px, error 0.1, δ1 hit
    r = acc.result()
    assert r["pooled"]["rmse"] == pytest.approx(math.sqrt((0.04 + 3 * 0.01) / 4))
    assert r["per_image"]["rmse"] == pytest.approx((0.2 + 0.1) / 2)
    assert r["pooled"]["delta1"] == pytest.approx(3 / 4)
    assert r["per_image"]["delta1"] == pytest.approx(1 / 2)
    assert r["pixels"] == 4 and r["frames"] == 2 and r["frames_empty"] == 0


def test_valid_set_is_mask_and_laser_surface_camera_holes_count():
    gt = np.array([[0.5, 0.5, 0.0, 0.5]])
    inv_c = np.array([[0.5, 0.1, 0.5, 0.0]])
    mask = np.array([[1, 0, 1, 1]], np.uint8)        # px 2 has no laser, px 3 no camera surface
    pred, _ = correct(inv_c, np.zeros_like(inv_c), min_invdepth=0.005)   # the baseline
    acc = _acc()
    acc.add(pred, gt, mask, inv_c)
    r = acc.result()
    assert r["pixels"] == 2                          # px 0 and the camera hole px 3
    assert r["pixels_camera_hole"] == 1
    assert r["pooled"]["rmse"] == pytest.approx(math.sqrt((0.5 - 0.005) ** 2 / 2), rel=1e-6)
    assert r["pooled"]["delta1"] == 0.5              # the hole is a miss
    assert r["pixels_dropped"] == 1                  # mask said valid, but no laser surface


def test_empty_frame_is_nan_and_left_out_all_empty_raises():
    acc = _acc()
    f = acc.add(np.full((2, 2), 0.5), np.full((2, 2), 0.5), np.zeros((2, 2)))
    assert math.isnan(f["rmse"]) and math.isnan(f["delta1"]) and f["pixels"] == 0
    with pytest.raises(MetricsError, match="no valid pixel in any of 1 frame"):
        acc.result()
    acc.add(np.full((2, 2), 0.6), np.full((2, 2), 0.5), np.ones((2, 2)))
    r = acc.result()
    assert r["frames_empty"] == 1 and r["frames"] == 2
    assert r["per_image"]["rmse"] == pytest.approx(0.1)   # the empty frame is not a silent 0
    assert nan_to_none(acc.frame_values())[0]["rmse"] is None


def test_inverse_depth_units_divide_out_A():
    a1, a2 = _acc(1.0), _acc(2.0)
    gt, pred = np.array([[0.5, 0.25]]), np.array([[0.4, 0.3]])
    a1.add(pred, gt, np.ones_like(gt))
    a2.add(2 * pred, 2 * gt, np.ones_like(gt))
    for k, v in a1.result()["pooled"].items():
        assert a2.result()["pooled"][k] == pytest.approx(v)


def test_depth_cap_and_per_range():
    gt = np.array([[0.5, 0.01]])        # 2 m and 100 m (beyond the 80 m cap)
    pred = np.array([[0.4, 0.01]])
    acc = _acc(edges=(0.0, 5.0, 200.0))
    acc.add(pred, gt, np.ones_like(gt))
    r = acc.result()
    assert r["pixels"] == 2 and r["pixels_capped"] == 1
    assert r["pooled"]["abs_rel"] == pytest.approx(0.5 / 2)      # only the 2 m pixel: |2.5 - 2| / 2
    assert [b["pixels"] for b in r["per_range"]] == [1, 1]
    assert r["per_range"][0]["rmse"] == pytest.approx(0.1)
    assert r["per_range"][1]["rmse"] == 0.0 and r["per_range"][1]["delta1"] == 1.0


def test_correct_is_invdepth_minus_delta_and_clamps_nonpositive():
    inv_c = np.array([0.5, 0.5, 0.5, 0.0], np.float32)
    delta = np.array([0.1, 0.5, 0.7, 0.3], np.float32)
    out, clamped = correct(inv_c, delta, min_invdepth=0.005)
    np.testing.assert_allclose(out, [0.4, 0.005, 0.005, 0.005])  # d* = A / (A/d_c - Δ*), not d_c - 1/Δ*
    assert clamped.tolist() == [False, True, True, True]        # ≤ 0 -> far plane (a hole too)
    filled, cl = correct(inv_c, np.array([0, 0, 0, -0.25], np.float32), min_invdepth=0.005)
    assert filled[3] == np.float32(0.25) and not cl[3]          # Δ* < 0 fills a camera hole
    acc = _acc()
    acc.add(out[None, :3], np.full((1, 3), 0.5), np.ones((1, 3)), inv_c[None, :3], clamped[None, :3])
    r = acc.result()
    assert r["pixels_clamped"] == 2
    assert r["pooled"]["rmse"] == pytest.approx(math.sqrt((0.01 + 2 * 0.495 ** 2) / 3), rel=1e-5)
    with pytest.raises(MetricsError, match="non-finite"):
        correct(inv_c, np.array([np.nan, 0, 0, 0], np.float32), 0.005)
    with raises_bug("shape"):
        correct(inv_c, delta[:2], 0.005)
    with raises_bug("<= 0"):
        _acc().add(np.array([[0.0]]), np.array([[0.5]]), np.ones((1, 1)), np.array([[0.5]]))


def test_perfect_corrector_gives_zero_rmse_and_delta_one():
    rng = np.random.default_rng(0)
    inv_l = rng.uniform(0.02, 1.0, (4, 5)).astype(np.float32)
    inv_c = (inv_l + rng.normal(0, 0.05, (4, 5))).clip(0.01).astype(np.float32)
    out, clamped = correct(inv_c, inv_c - inv_l, 0.005)
    acc = _acc()
    acc.add(out, inv_l, np.ones_like(inv_l), inv_c, clamped)
    r = acc.result()["pooled"]
    assert r["rmse"] == pytest.approx(0.0, abs=1e-7)
    assert r["delta1"] == r["delta2"] == r["delta3"] == 1.0


def test_median_reference_removes_a_spike_and_ignores_holes():
    inv = np.full((5, 5), 0.5, np.float32)
    inv[2, 2] = 0.9               # a spike
    inv[0, :] = 0.0               # no surface: must not pull the median towards 0
    d = median_reference(inv, 3)
    expected = np.zeros((5, 5), np.float32)
    expected[2, 2] = 0.4
    np.testing.assert_allclose(d, expected, atol=1e-7)
    stack = median_reference(np.stack([inv, inv]), 3)
    assert stack.shape == (2, 5, 5)
    with pytest.raises(MetricsError, match="odd"):
        median_reference(inv, 4)


def test_bad_inputs_are_clear_errors():
    with raises_bug("shape"):
        _acc().add(np.ones((2, 2)), np.ones((2, 3)), np.ones((2, 2)))
    with pytest.raises(MetricsError, match="non-finite"):
        _acc().add(np.array([[np.nan]]), np.array([[0.5]]), np.ones((1, 1)), np.array([[0.5]]))
    with pytest.raises(MetricsError, match="thresholds"):
        MetricAccumulator(1.0, (1.0,), 80.0)
    with pytest.raises(MetricsError, match="range_edges"):
        MetricAccumulator(1.0, THR, 80.0, (5.0, 1.0))


def test_a_shared_reference_scores_like_add():
    # two predictions against one frame's truth: through one shared Reference, the same
    # per-frame and pooled numbers (exactly) as two plain add() calls; a depth cap that drops
    # a pixel and range bins exercise the cached parts
    rng = np.random.default_rng(3)
    gt = rng.uniform(0.01, 1.0, (6, 7))
    gt[0, :3] = 0.0                                   # no laser there
    mask = rng.random((6, 7)) > 0.2
    inv_c = np.where(rng.random((6, 7)) > 0.3, gt, 0.0)
    preds = [rng.uniform(0.01, 1.0, (6, 7)) for _ in range(2)]
    plain = [_acc(cap=50.0, edges=(0, 5, 20, 80)) for _ in preds]
    shared = [_acc(cap=50.0, edges=(0, 5, 20, 80)) for _ in preds]
    ref = Reference(gt, mask, inv_c, 1.0, 50.0)
    assert not ref.cap.all()                         # gt 0.01 is 100 m, beyond the 50 m cap
    for pred, a, b in zip(preds, plain, shared):
        assert a.add(pred, gt, mask, inv_c) == b.add_reference(pred, ref)
        assert a.result() == b.result()
    with raises_bug("depth_cap"):
        _acc(cap=80.0).add_reference(preds[0], ref)
    with raises_bug("shape"):
        shared[0].add_reference(np.ones((2, 2)), ref)


def test_params_thresholds_are_powers_of_1_25():
    ev = load_params("params.yaml").evaluate
    np.testing.assert_allclose(ev.thresholds, THR)
