"""The spread over training seeds (meshedup.eval.seeds, the seeds stage's listing check)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from meshedup.core.config import load_params
from meshedup.core.store import StoreError
from meshedup.eval.seeds import fold_spread, mean_over_folds, spread

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def test_spread_is_the_sample_mean_and_sd():
    s = spread([1.0, 2.0, 3.0])
    assert s == {"n": 3, "mean": pytest.approx(2.0), "sd": pytest.approx(1.0)}
    assert spread([0.5]) == {"n": 1, "mean": 0.5, "sd": None}        # one seed: no spread
    assert spread([0.5, None])["mean"] is None


def _details(ref_rmse: float, ref_d1: float) -> dict:
    return {"s0.25": {"strongest_reference": "guided", "guided": {"pooled": {"rmse": ref_rmse, "delta1": ref_d1}}}}


def _row(rmse: float, d1: float) -> dict:
    return {"s0.25": {"rmse": rmse, "delta1": d1, "surface_rmse": rmse, "surface_delta1": d1}}


def test_a_margin_counts_only_beyond_twice_the_seed_sd():
    rows = {"0": _row(0.020, 0.90), "1": _row(0.022, 0.92)}          # mean 0.021, sd 0.0014142
    far = fold_spread(rows, _details(0.025, 0.80), train_seed=0)["s0.25"]
    assert far["rmse"]["mean"] == pytest.approx(0.021) and far["rmse"]["sd"] == pytest.approx(0.002 / 2 ** 0.5)
    assert far["rmse_vs_reference"]["margin"] == pytest.approx(0.004)
    assert far["rmse_vs_reference"]["beyond_2sd"] is True             # 0.004 > 2 x 0.00141
    assert far["delta1_vs_reference"]["beyond_2sd"] is True            # 0.11 > 2 x 0.0141
    near = fold_spread(rows, _details(0.0235, 0.92), train_seed=0)["s0.25"]
    assert near["rmse_vs_reference"]["margin"] == pytest.approx(0.0025)
    assert near["rmse_vs_reference"]["beyond_2sd"] is False           # 0.0025 < 0.00283
    assert near["delta1_vs_reference"]["margin"] == pytest.approx(-0.01)
    assert near["delta1_vs_reference"]["beyond_2sd"] is False
    one = fold_spread({"0": _row(0.020, 0.9)}, _details(0.025, 0.8), train_seed=0)["s0.25"]
    assert one["rmse_vs_reference"]["beyond_2sd"] is None             # one seed: not decided


def test_mean_over_folds_averages_each_seed_over_folds_first():
    a = fold_spread({"0": _row(0.02, 0.90), "1": _row(0.04, 0.80)}, _details(0.03, 0.8), 0)
    b = fold_spread({"0": _row(0.04, 0.70), "1": _row(0.06, 0.60)}, _details(0.05, 0.8), 0)
    m = mean_over_folds({"06": a, "05": b}, "s0.25")
    assert m["rmse"]["per_seed"] == {"0": pytest.approx(0.03), "1": pytest.approx(0.05)}
    assert m["rmse"]["mean"] == pytest.approx(0.04) and m["rmse"]["sd"] == pytest.approx(0.02 / 2 ** 0.5)
    assert m["reference_rmse"] == pytest.approx(0.04)
    c = fold_spread({"0": _row(0.02, 0.9)}, _details(0.03, 0.8), 0)
    with pytest.raises(ValueError, match="fold 05 has seeds"):
        mean_over_folds({"06": a, "05": c}, "s0.25")


def test_seed_models_from_other_params_are_refused(tmp_path: Path):
    """The evaluate stage reads the seeds stage's listing; one made with other seeds is stale."""
    from pipeline.evaluate import seed_spread

    (tmp_path / "seeds.json").write_text(json.dumps({"fold": "06", "train_seed": 0, "seeds": [1, 2]}))
    args = argparse.Namespace(fold="06", seeds=tmp_path)
    with pytest.raises(StoreError, match="rerun the seeds stage"):
        seed_spread(args, load_params(PARAMS), {}, tmp_path, tmp_path)   # params: seed_spread []
    with pytest.raises(FileNotFoundError, match="run the seeds stage"):
        seed_spread(argparse.Namespace(fold="06", seeds=tmp_path / "none"), load_params(PARAMS), {},
                    tmp_path, tmp_path)
