"""Do no harm: a trained network that does not beat its prior on the validation frames ships as
the prior (meshedup.learn.validation.fallback_reason, ``train.fallback``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fixtures_learning import TINY_OVERRIDES, write_sequences
from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.depth.fillers import fill
from meshedup.learn import train as mt
from meshedup.learn import validation as mv
from meshedup.learn.predict import Predictor

PRIOR_WINS = {"val/loss": 1.0, "val/rmse": 0.05, "val/rmse_zero": 0.04, "val/delta1": 0.80,
              "val/delta1_zero": 0.85, "val/delta1_surface": 0.90, "val/delta1_surface_zero": 0.90}
NET_WINS = {"val/loss": 1.0, "val/rmse": 0.03, "val/rmse_zero": 0.04, "val/delta1": 0.90,
            "val/delta1_zero": 0.85, "val/delta1_surface": 0.91, "val/delta1_surface_zero": 0.90}


def test_reason_names_every_failed_check():
    why = mv.fallback_reason(PRIOR_WINS)
    assert "rmse 0.05 vs the prior's 0.04 (must be lower)" in why
    assert "delta1 0.8 vs the prior's 0.85" in why
    assert "delta1_surface" not in why          # equal surface δ1 is "not lower": passes
    assert mv.fallback_reason(NET_WINS) is None
    # an equal RMSE does not beat the prior; checks without a value are skipped
    assert mv.fallback_reason({"val/rmse": 0.04, "val/rmse_zero": 0.04}) is not None
    assert mv.fallback_reason({"val/loss": 1.0}) is None


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return write_sequences(tmp_path_factory.mktemp("stores"), n=4, h=36, w=44)


def _train(stores, tmp_path, monkeypatch, metrics, *extra):
    fdir, gdir = stores
    monkeypatch.setattr(mt, "validate", lambda *a, **k: dict(metrics))
    p = load_params("params.yaml", TINY_OVERRIDES + ["model.prior=nearest", *extra])
    feats, gts = mt.fold_stores(p, "06", fdir, gdir)
    res = mt.train_model(p, feats, gts, tmp_path / "m", checkpoint_dir=tmp_path / "ck")
    return Predictor.load(res.model_path)


def _frames(stores):
    fdir, _ = stores
    arr = store.open_group(fdir / "06.zarr", "s0.25")["features"]
    frames, channels = np.asarray(arr[:2]), list(arr.attrs["channels"])
    inv_c = frames[:, channels.index("invdepth")]
    inv_c[:, 5:9, 5:9] = 0  # a camera hole for the filler to fill
    return frames, channels, inv_c


def test_a_network_that_loses_to_its_prior_ships_the_prior(stores, tmp_path, monkeypatch):
    pred = _train(stores, tmp_path, monkeypatch, PRIOR_WINS)
    assert "rmse 0.05" in pred.meta["fallback"]
    frames, channels, inv_c = _frames(stores)
    delta = pred.predict(frames, channels)
    # exactly the filler's correction: Δ* = A/d_c - filled
    filled = fill("nearest", inv_c, pred.prior.references)
    np.testing.assert_array_equal(delta, (inv_c - filled).astype(np.float32))


def test_a_network_that_beats_its_prior_ships_itself(stores, tmp_path, monkeypatch):
    pred = _train(stores, tmp_path, monkeypatch, NET_WINS)
    assert pred.meta["fallback"] is None
    frames, channels, inv_c = _frames(stores)
    assert not np.allclose(inv_c - pred.predict(frames, channels), fill("nearest", inv_c, pred.prior.references))


def test_fallback_can_be_switched_off(stores, tmp_path, monkeypatch):
    pred = _train(stores, tmp_path, monkeypatch, PRIOR_WINS, "train.fallback=false")
    assert pred.meta["fallback"] is None


@pytest.mark.parametrize("name", ["shifted", "guided", "guided_fill"])
def test_a_one_number_prior_that_falls_back_ships_that_reference(stores, tmp_path, monkeypatch, name):
    # model.prior: shifted / guided / guided_fill: the offset is learnt from the training
    # sequences at train.scale, recorded in model.pt, and a model that falls back predicts
    # exactly the evaluation's one-number reference of that offset (the leave-one-out check
    # off: these random fixtures' offsets do not transfer between sequences, tests/test_shift.py)
    from meshedup.depth.shift import surface_offset
    from meshedup.eval.evaluate import Batch, learnt_reference_functions

    fdir, gdir = stores
    unchecked = [f"model.prior={name}", "references.offset_check=[]"]
    pred = _train(stores, tmp_path, monkeypatch, PRIOR_WINS, *unchecked)
    p = load_params("params.yaml", TINY_OVERRIDES + unchecked)
    feats, gts = mt.fold_stores(p, "06", fdir, gdir)
    assert all("06" not in str(f) for f in feats)
    offset = surface_offset(feats, gts, p.train.scale)
    assert offset != 0 and pred.prior.offset == pytest.approx(offset, abs=0)
    assert pred.prior.min_inv == pytest.approx(p.data.A / p.render.zfar)
    frames, channels, inv_c = _frames(stores)
    min_inv = p.data.A / p.render.zfar
    zeros = np.zeros_like(inv_c)
    batch = Batch(slice(0, 2), frames, channels, inv_c, zeros, zeros, zeros.astype(bool), zeros)
    ref = dict(learnt_reference_functions(p, min_inv, offset))[name](batch)[0]
    np.testing.assert_allclose(inv_c - pred.predict(frames, channels), ref, atol=1e-6)


def test_the_guided_prior_needs_the_colour(stores, tmp_path, monkeypatch):
    from meshedup.learn.data import DataError

    # the network does not see the colour, but its prior is guided by it
    pred = _train(stores, tmp_path, monkeypatch, PRIOR_WINS, "model.prior=guided",
                  "data.features=[invdepth,area,normal]")
    assert not any(c.startswith("rgb") for c in pred.channels)
    frames, channels, _ = _frames(stores)
    pred.predict(frames, channels)
    keep = [j for j, c in enumerate(channels) if c != "rgb.G"]
    with pytest.raises(DataError, match="rgb.G"):
        pred.predict(frames[:, keep], [channels[j] for j in keep])
