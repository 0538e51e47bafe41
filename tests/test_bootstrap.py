"""Paired bootstrap over frames (meshedup.depth.bootstrap) against analytic cases."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from meshedup.depth.bootstrap import frame_stats, paired_bootstrap
from meshedup.depth.metrics import MetricAccumulator

NAN = math.nan


def _frames(rmse, delta1, pixels) -> list[dict[str, float]]:
    return [{"pixels": float(n), "rmse": float(r) if n else NAN, "delta1": float(d) if n else NAN}
            for r, d, n in zip(rmse, delta1, pixels)]


def _noisy(seed: int, frames: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heterogeneous frames: per-frame RMSE lognormal (easy and hard frames), pixels vary."""
    rng = np.random.default_rng(seed)
    rmse = np.exp(rng.normal(-2.0, 1.0, frames))
    delta1 = rng.uniform(0.6, 0.99, frames)
    pixels = rng.integers(500, 5000, frames).astype(float)
    return rmse, delta1, pixels


def test_identical_correctors_give_a_zero_interval():
    rmse, d1, n = _noisy(1)
    n[[3, 17]] = 0  # empty frames are kept in the resampling
    a = _frames(rmse, d1, n)
    r = paired_bootstrap(a, [dict(f) for f in a], samples=1000, seed=5)
    for key in ("rmse", "delta1"):
        m = r[key]
        assert m["a"] == m["b"]
        assert m["diff"] == 0.0 and m["lo"] == 0.0 and m["hi"] == 0.0, m
        assert m["excludes_zero"] is False
    assert r["rmse"]["rel"] == 0.0
    assert (r["frames"], r["samples"], r["seed"], r["level"]) == (60, 1000, 5, 0.95)


@pytest.mark.parametrize("data_seed", [2, 3, 4])
def test_equal_in_distribution_interval_contains_zero(data_seed):
    # B's per-frame errors are A's, dealt to the frames in another random order (same pixels)
    rng = np.random.default_rng(100 + data_seed)
    rmse, d1, _ = _noisy(data_seed)
    n = np.full(60, 2000.0)
    perm = rng.permutation(60)
    a, b = _frames(rmse, d1, n), _frames(rmse[perm], d1[perm], n)
    r = paired_bootstrap(a, b, samples=2000, seed=data_seed)
    for key in ("rmse", "delta1"):
        m = r[key]
        assert m["diff"] == pytest.approx(0.0, abs=1e-12)  # same multiset of frame sums
        assert m["lo"] < 0.0 < m["hi"], m  # a real (non-degenerate) interval, around 0
        assert m["excludes_zero"] is False


def test_constant_improvement_excludes_zero():
    rmse, d1, n = _noisy(7)
    n[10] = 0
    a = _frames(rmse, d1, n)
    b = _frames(rmse * math.sqrt(0.8), d1, n)  # squared error 0.8x A's on every frame
    r = paired_bootstrap(a, b, samples=2000, seed=11)
    m = r["rmse"]
    assert m["rel"] == pytest.approx(1.0 - math.sqrt(0.8), abs=1e-12)
    assert m["diff"] == pytest.approx((math.sqrt(0.8) - 1.0) * m["a"], rel=1e-12)
    assert m["lo"] <= m["diff"] <= m["hi"] < 0.0
    assert m["excludes_zero"] is True
    # paired: every resample's difference is (sqrt(0.8) - 1) x its RMSE of A, so the interval
    # is that factor times A's own bootstrap interval -- which is wide: frames differ a lot
    assert m["hi"] / m["lo"] < 0.8
    # δ1 unchanged: exactly zero
    assert r["delta1"]["diff"] == r["delta1"]["lo"] == r["delta1"]["hi"] == 0.0
    assert r["delta1"]["excludes_zero"] is False


def test_delta1_improvement_is_positive():
    rmse, d1, n = _noisy(8)
    a = _frames(rmse, d1, n)
    b = _frames(rmse, np.minimum(d1 + 0.01, 1.0), n)
    r = paired_bootstrap(a, b, samples=1000, seed=0)
    assert 0.0 < r["delta1"]["lo"] <= r["delta1"]["diff"] <= r["delta1"]["hi"]
    assert r["delta1"]["excludes_zero"] is True
    assert r["rmse"]["diff"] == 0.0 and r["rmse"]["excludes_zero"] is False


def test_pooled_values_on_a_hand_made_example():
    a = _frames([0.5, 0, 1.0], [0.75, 0, 0.5], [4, 0, 2])
    b = _frames([0.25, 0, 0.5], [1.0, 0, 1.0], [4, 0, 2])
    sq, hit, n = frame_stats(a)
    np.testing.assert_array_equal(sq, [1.0, 0.0, 2.0])
    np.testing.assert_array_equal(hit, [3.0, 0.0, 1.0])
    np.testing.assert_array_equal(n, [4.0, 0.0, 2.0])
    r = paired_bootstrap(a, b, samples=100, seed=0)
    # A: sqrt((0.25*4 + 1*2) / 6), (3 + 1) / 6;  B: sqrt((0.0625*4 + 0.25*2) / 6), 6 / 6
    assert r["rmse"]["a"] == pytest.approx(math.sqrt(0.5), rel=1e-15)
    assert r["rmse"]["b"] == pytest.approx(math.sqrt(0.125), rel=1e-15)
    assert r["rmse"]["diff"] == pytest.approx(math.sqrt(0.125) - math.sqrt(0.5), rel=1e-15)
    assert r["rmse"]["rel"] == pytest.approx(0.5, rel=1e-15)
    assert r["delta1"]["a"] == pytest.approx(2 / 3, rel=1e-15)
    assert r["delta1"]["b"] == 1.0
    assert r["frames"] == 3
    json.dumps(r, allow_nan=False)  # plain, strict JSON


def test_pooled_values_match_the_metric_accumulator():
    rng = np.random.default_rng(3)
    accs = [MetricAccumulator(1.0, (1.25,), 80.0), MetricAccumulator(1.0, (1.25,), 80.0)]
    for i in range(5):
        gt = rng.uniform(0.02, 0.5, (6, 7))
        mask = rng.random((6, 7)) < 0.7
        if i == 2:
            mask[:] = False  # an empty frame
        for k, acc in enumerate(accs):
            acc.add(gt * rng.uniform(0.7, 1.4 - 0.2 * k, gt.shape), gt, mask)
    a, b = (acc.frame_values() for acc in accs)
    r = paired_bootstrap(a, b, samples=200, seed=1)
    for key, acc in zip("ab", accs):
        pooled = acc.result()["pooled"]
        assert r["rmse"][key] == pytest.approx(pooled["rmse"], rel=1e-12)
        assert r["delta1"][key] == pytest.approx(pooled["delta1"], rel=1e-12)


def test_interval_equals_a_plain_loop_over_resamples():
    rmse, d1, n = _noisy(9, frames=20)
    n[4] = 0
    rmse_b, d1_b = rmse * np.random.default_rng(0).uniform(0.7, 1.2, 20), d1[::-1]
    a, b = _frames(rmse, d1, n), _frames(rmse_b, d1_b, n)
    r = paired_bootstrap(a, b, samples=300, seed=42, level=0.9)
    sq_a, hit_a, _ = frame_stats(a)
    sq_b, hit_b, _ = frame_stats(b)
    idx = np.random.default_rng(42).integers(0, 20, size=(300, 20))
    dr, dd = [], []
    for row in idx:
        ns = n[row].sum()
        dr.append(math.sqrt(sq_b[row].sum() / ns) - math.sqrt(sq_a[row].sum() / ns))
        dd.append(hit_b[row].sum() / ns - hit_a[row].sum() / ns)
    for key, d in (("rmse", dr), ("delta1", dd)):
        lo, hi = np.percentile(d, [5.0, 95.0])
        assert r[key]["lo"] == pytest.approx(lo, rel=1e-12, abs=1e-15)
        assert r[key]["hi"] == pytest.approx(hi, rel=1e-12, abs=1e-15)
    assert r["level"] == 0.9


def test_resamples_without_pixels_are_left_out():
    a = _frames([0.5, 0, 0], [0.5, 0, 0], [10, 0, 0])
    b = _frames([0.4, 0, 0], [0.6, 0, 0], [10, 0, 0])
    r = paired_bootstrap(a, b, samples=1000, seed=0)
    # a resample misses frame 0 with probability (2/3)**3 = 0.296
    assert 200 < r["samples_empty"] < 400
    assert r["rmse"]["lo"] == pytest.approx(-0.1) and r["rmse"]["hi"] == pytest.approx(-0.1)
    json.dumps(r, allow_nan=False)


def test_same_seed_same_result_other_seed_other_interval():
    rmse, d1, n = _noisy(12)
    a = _frames(rmse, d1, n)
    b = _frames(rmse * np.random.default_rng(1).uniform(0.8, 1.1, 60), d1, n)
    r1 = paired_bootstrap(a, b, samples=500, seed=3)
    r2 = paired_bootstrap(a, b, samples=500, seed=3)
    r3 = paired_bootstrap(a, b, samples=500, seed=4)
    assert r1 == r2
    assert (r1["rmse"]["lo"], r1["rmse"]["hi"]) != (r3["rmse"]["lo"], r3["rmse"]["hi"])
    assert r1["rmse"]["diff"] == r3["rmse"]["diff"]  # pooled values do not depend on the seed


def test_mismatched_pixel_counts_name_the_frame():
    a = _frames([0.1, 0.2, 0.3], [0.9, 0.9, 0.9], [5, 6, 7])
    b = _frames([0.1, 0.2, 0.3], [0.9, 0.9, 0.9], [5, 8, 7])
    with pytest.raises(ValueError, match=r"frame 1\b"):
        paired_bootstrap(a, b, samples=100, seed=0)
    with pytest.raises(ValueError, match="frame 2"):
        paired_bootstrap(a, a[:2] + [{"pixels": 0.0, "rmse": NAN, "delta1": NAN}],
                         samples=100, seed=0)
    with pytest.raises(ValueError, match="3 frames.*2"):
        paired_bootstrap(a, b[:2], samples=100, seed=0)


def test_bad_arguments_and_inputs():
    a = _frames([0.1, 0.2], [0.9, 0.8], [5, 6])
    for samples in (99, 0, -5, 100.0, True):
        with pytest.raises(ValueError, match="samples"):
            paired_bootstrap(a, a, samples=samples, seed=0)
    for level in (0.0, 1.0, -0.5, 1.5, NAN):
        with pytest.raises(ValueError, match="level"):
            paired_bootstrap(a, a, samples=100, seed=0, level=level)
    with pytest.raises(ValueError, match="no frame"):
        paired_bootstrap([], [], samples=100, seed=0)
    empty = _frames([0, 0], [0, 0], [0, 0])
    with pytest.raises(ValueError, match="no valid pixel"):
        paired_bootstrap(empty, empty, samples=100, seed=0)
    with pytest.raises(ValueError, match="frame 1.*rmse"):
        frame_stats([a[0], {"pixels": 4.0, "rmse": NAN, "delta1": 0.5}])
    with pytest.raises(ValueError, match="frame 0.*delta1"):
        frame_stats([{"pixels": 4.0, "rmse": 0.1}])


def test_fast_enough_for_a_sequence():
    rmse, d1, n = _noisy(13, frames=150)
    a, b = _frames(rmse, d1, n), _frames(rmse * 0.95, d1, n)
    paired_bootstrap(a, b, samples=100, seed=0)  # warm up
    t0 = time.perf_counter()
    r = paired_bootstrap(a, b, samples=2000, seed=0)
    assert time.perf_counter() - t0 < 1.0
    assert r["rmse"]["excludes_zero"] is True
