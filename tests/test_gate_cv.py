"""The gate and the fallback chosen by cross-validation over the training sequences
(``train.gate_on: sequences``, meshedup.learn.train.cross_validate): each training sequence held
out in turn, a network trained on the others and scored on it, the scores pooled
(meshedup.learn.validation.validate_pooled)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from fixtures_learning import TINY_OVERRIDES, write_sequences
from meshedup.core.config import ConfigError, load_params
from meshedup.learn import train as mt
from meshedup.learn import validation as mv
from meshedup.learn.data import DataError, FrameDataset, SequenceFrames, collate
from meshedup.learn.predict import Predictor, load_checkpoint
from test_fallback import NET_WINS, PRIOR_WINS

CV = ["train.gate_on=sequences"]


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return write_sequences(tmp_path_factory.mktemp("stores"), n=4, h=36, w=44)


def test_pooled_scores_count_every_pixel_once(stores, tmp_path):
    """Two parts pooled score exactly as one loader over both parts' frames."""
    fdir, gdir = stores
    p = load_params("params.yaml", TINY_OVERRIDES)
    feats, gts = mt.fold_stores(p, "06", fdir, gdir)
    res = mt.train_model(p, feats, gts, tmp_path / "m")
    ch = list(load_checkpoint(res.model_path)["channels"])
    srcs = [SequenceFrames(f, g, 0.25, ch, 0.0, res.prior) for f, g in zip(feats, gts)]
    frames = [list(range(s.n_frames)) for s in srcs]

    def loader(ss, ff):
        return DataLoader(FrameDataset(ss, ff, res.stats), batch_size=2, collate_fn=collate)

    ks = list(p.train.gate)
    dev = torch.device("cpu")
    one = mv.validate(res.model, loader(srcs, frames), dev, p.train.berhu_c, res.val_depth, ks)
    pooled = mv.validate_pooled([(res.model, loader([s], [f]), res.val_depth) for s, f in zip(srcs, frames)],
                                dev, p.train.berhu_c, ks)
    assert res.val_depth is not None and "val/delta1_surface" in one
    assert set(pooled) == set(one)
    for key in one:
        if key != "gates":
            assert pooled[key] == pytest.approx(one[key], rel=1e-9), key
    for a, b in zip(pooled["gates"], one["gates"]):
        assert a == pytest.approx(b, rel=1e-9)
    # and a part alone is not the pool: the pooling is not a no-op
    alone = mv.validate(res.model, loader(srcs[:1], frames[:1]), dev, p.train.berhu_c, res.val_depth, ks)
    assert alone["val/rmse_zero"] != pytest.approx(one["val/rmse_zero"], rel=1e-6)
    with pytest.raises(ValueError, match="every part or for none"):
        mv.validate_pooled([(res.model, loader(srcs[:1], frames[:1]), res.val_depth),
                            (res.model, loader(srcs[1:], frames[1:]), None)], dev, p.train.berhu_c)


def test_the_choice_follows_the_held_out_training_sequences(stores, tmp_path, monkeypatch):
    """The shipped network's own validation frames say it wins; the networks that did not see a
    training sequence say the prior wins there: with gate_on=sequences the model falls back,
    with gate_on=frames it ships itself."""
    fdir, gdir = stores
    monkeypatch.setattr(mt, "validate", lambda *a, **k: dict(NET_WINS))
    monkeypatch.setattr(mt, "validate_pooled", lambda *a, **k: dict(PRIOR_WINS))
    shipped = {}
    for on in ("frames", "sequences"):
        p = load_params("params.yaml", TINY_OVERRIDES + ["model.prior=nearest", f"train.gate_on={on}"])
        feats, gts = mt.fold_stores(p, "06", fdir, gdir)
        res = mt.train_model(p, feats, gts, tmp_path / on, checkpoint_dir=tmp_path / f"ck_{on}")
        shipped[on] = Predictor.load(res.model_path).meta
        assert not (tmp_path / f"ck_{on}").exists()  # the cross-validation's networks go with the checkpoints
    assert shipped["frames"]["fallback"] is None and shipped["frames"]["gate"]["on"] == "frames"
    assert "rmse 0.05 vs the prior's 0.04" in shipped["sequences"]["fallback"]
    assert shipped["sequences"]["gate"]["on"] == "sequences"
    assert shipped["sequences"]["gate"]["scores"]["val/rmse_zero"] == PRIOR_WINS["val/rmse_zero"]


def test_cross_validation_never_reads_the_held_out_sequence(stores, tmp_path):
    """Fold 06 with its stores corrupted: the cross-validation trains without each of 00 and 05,
    scores each on the one it left out, and the shipped k is the choice on the pooled scores."""
    src_f, src_g = stores
    fdir, gdir = tmp_path / "features", tmp_path / "gt"
    shutil.copytree(src_f, fdir)
    shutil.copytree(src_g, gdir)
    for d in (fdir / "06.zarr", gdir / "06.zarr"):
        shutil.rmtree(d)
        d.mkdir()
        (d / "zarr.json").write_text("garbage")
    p = load_params("params.yaml", TINY_OVERRIDES + CV)
    res = mt.train_fold(p, "06", fdir, gdir, tmp_path / "m06")
    gate = load_checkpoint(res.model_path)["gate"]
    assert gate["on"] == "sequences"
    feats, _ = mt.fold_stores(p, "06", fdir, gdir)
    assert [s["held"] for s in gate["sequences"]] == [f.stem for f in feats] and len(feats) == 2
    for s in gate["sequences"]:
        assert 0 <= s["delta1_zero"] <= 1 and s["rmse_zero"] > 0
        assert [r["k"] for r in s["gates"]] == list(p.train.gate)
    scores = {**gate["scores"], "gates": gate["rows"]}
    k, why = mv.choose_gate(scores, p.train.fallback)
    assert (gate["k"], load_checkpoint(res.model_path)["fallback"]) == (k, why)
    # each held sequence's prior error lies between the pool's extremes (a pooled RMSE)
    zeros = [s["rmse_zero"] for s in gate["sequences"]]
    assert min(zeros) - 1e-12 <= scores["val/rmse_zero"] <= max(zeros) + 1e-12


def test_cross_validation_needs_two_training_sequences(stores, tmp_path):
    fdir, gdir = stores
    p = load_params("params.yaml", TINY_OVERRIDES + CV)
    with pytest.raises(DataError, match="train.gate_on=sequences needs two or more training sequences"):
        mt.train_model(p, [fdir / "05.zarr"], [gdir / "05.zarr"], tmp_path / "m")
    assert not (tmp_path / "m").exists()


def test_an_unknown_gate_on_is_a_config_error():
    with pytest.raises(ConfigError, match="train.gate_on must be one of"):
        load_params("params.yaml", ["train.gate_on=tails"])
