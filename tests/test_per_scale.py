"""A network per evaluated scale (``train.per_scale``, meshedup.learn.train.train_fold): the
networks of the other scales are trained on their own scale's frames, shipped inside the
training scale's ``model.pt`` and run on frames of their scale (meshedup.learn.predict.Predictor.at)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fixtures_learning import TINY_OVERRIDES, learnable_frames, write_feature_store
from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.learn import train as mt
from meshedup.learn.predict import Predictor, load_checkpoint
from meshedup.targets.groundtruth import build_groundtruth

PER_SCALE = ["train.per_scale=true", "evaluate.scales=[0.25,0.5]"]


def two_scale_sequences(root: Path, n: int = 4, h: int = 36, w: int = 44) -> tuple[Path, Path]:
    """Stores of sequences 00, 05, 06 with groups s0.25 (h x w) and s0.5 (2h x 2w, other frames)."""
    fdir, gdir = root / "features", root / "gt"
    for k, s in enumerate(("00", "05", "06")):
        frames = {0.25: learnable_frames(n, h, w, seed=k), 0.5: learnable_frames(n, 2 * h, 2 * w, seed=10 + k)}
        write_feature_store(fdir / f"{s}.zarr", frames)
        build_groundtruth(fdir / f"{s}.zarr", gdir / f"{s}.zarr", 1.0)
    return fdir, gdir


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return two_scale_sequences(tmp_path_factory.mktemp("two_scales"))


def frames_at(fdir: Path, seq: str, scale: float) -> tuple[np.ndarray, list[str]]:
    g = store.open_group(fdir / f"{seq}.zarr", store.scale_group(scale))
    return np.asarray(g["features"][:2]), list(g["features"].attrs["channels"])


def test_each_scale_has_its_own_network(stores, tmp_path):
    fdir, gdir = stores
    p = load_params("params.yaml", TINY_OVERRIDES + PER_SCALE)
    res = mt.train_fold(p, "06", fdir, gdir, tmp_path / "m", checkpoint_dir=tmp_path / "ck")
    ckpt = load_checkpoint(res.model_path)
    assert ckpt["scale"] == 0.25 and set(ckpt["per_scale"]) == {"s0.5"}
    sub = ckpt["per_scale"]["s0.5"]
    assert sub["scale"] == 0.5 and sub["params"]["train"]["scale"] == 0.5
    assert sub["per_scale"] == {} and sub["train_sequences"] == ckpt["train_sequences"]
    # normalised on its own scale's frames (other frames here), not the training scale's
    assert not np.allclose(sub["norm"]["mean"], ckpt["norm"]["mean"])
    assert not (tmp_path / "ck").exists()  # the scale networks' folders go with the checkpoints

    pred = Predictor.load(res.model_path)
    own = Predictor.from_checkpoint(sub, "s0.5 network")
    assert pred.scales == [0.25, 0.5] and pred.at(0.5) is pred.nets["s0.5"] and pred.at(0.25) is pred
    x, ch = frames_at(fdir, "06", 0.5)
    at_half = pred.predict_all(x, ch, scale=0.5)
    np.testing.assert_array_equal(at_half.delta, own.predict(x, ch))
    assert pred.gate_at(0.5) == own.gate_at(None)
    # the training scale's network on the same frames is another function
    main_only = Predictor.from_checkpoint({**ckpt, "per_scale": {}}, "main")
    assert not np.allclose(main_only.predict_all(x, ch).raw, at_half.raw)
    y, ch25 = frames_at(fdir, "06", 0.25)
    np.testing.assert_array_equal(pred.predict(y, ch25, scale=0.25), main_only.predict(y, ch25))


def test_off_or_a_scale_the_stores_lack_trains_one_network(stores, tmp_path):
    fdir, gdir = stores
    off = load_params("params.yaml", TINY_OVERRIDES + ["evaluate.scales=[0.25,0.5]"])
    assert load_checkpoint(mt.train_fold(off, "06", fdir, gdir, tmp_path / "off").model_path)["per_scale"] == {}
    lacking = load_params("params.yaml", TINY_OVERRIDES + ["train.per_scale=true", "evaluate.scales=[0.25,1.0]"])
    pt = mt.train_fold(lacking, "06", fdir, gdir, tmp_path / "lack").model_path
    assert load_checkpoint(pt)["per_scale"] == {} and Predictor.load(pt).at(1.0).scale == 0.25
