"""Out of its training domain a model abstains (meshedup.learn.domain): a synthetic-trained
model on real frames keeps the camera surface exactly and fills holes by its prior without the
learnt offset; in its own domain it is the model as it ships. On frames of another camera
calibration than its training sequences' the learnt offset is withheld (for the references too)."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import zarr

from fixtures_learning import TINY_OVERRIDES, plane_frames, write_feature_store, write_sequences
from meshedup.core import store
from meshedup.core.channels import CHANNELS
from meshedup.core.config import load_params
from meshedup.eval.evaluate import evaluate_fold
from meshedup.learn import train as mt
from meshedup.learn.domain import (OutOfDomain, for_calibration, for_domain, model_domains, store_calibration,
                                   store_domain)
from meshedup.learn.predict import Predictor
from meshedup.targets.groundtruth import build_groundtruth

SYN = {"data": {"source": "synthetic", "inputs": {}}}
REAL_INPUTS = {"13a": {"source": "kitti_raw"}, "04": {"source": "kitti"}}


def test_model_domains_from_its_training_sequences() -> None:
    assert model_domains({"params": SYN, "train_sequences": ["data/features/05.zarr", "00"]}) == {"synthetic"}
    real = {"data": {"source": "synthetic", "inputs": REAL_INPUTS}}
    assert model_domains({"params": real, "train_sequences": ["data/features/13a.zarr", "04"]}) == {"real"}
    assert model_domains({"params": real, "train_sequences": ["13a", "00"]}) == {"real", "synthetic"}
    assert model_domains({"params": {"data": {"source": "kitti"}}, "train_sequences": ["00"]}) == {"real"}
    # not recorded, or a source it does not know: unknown, so nothing is held back
    assert model_domains({"train_sequences": ["00"]}) is None
    assert model_domains({"params": SYN, "train_sequences": []}) is None
    assert model_domains({"params": {"data": {"source": "colmap"}}, "train_sequences": ["00"]}) is None


def _mark(path: Path, source: str) -> Path:
    """Give a fixture store the render stage's ``source`` attribute of a ``source`` sequence."""
    g = zarr.open_group(str(path), mode="r+")
    g.attrs["source"] = {"source": source, "seq": path.stem}
    return path


def test_store_domain(tmp_path: Path) -> None:
    x = plane_frames(1, 8, 8, 0.5, 0.5)
    assert store_domain(write_feature_store(tmp_path / "hand.zarr", {0.25: x})) is None
    assert store_domain(_mark(write_feature_store(tmp_path / "r.zarr", {0.25: x}), "kitti_raw")) == "real"
    assert store_domain(_mark(write_feature_store(tmp_path / "s.zarr", {0.25: x}), "synthetic")) == "synthetic"


@pytest.fixture(scope="module")
def synthetic_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """A tiny model trained on stores of the default ``data.source`` (synthetic), with the
    default guided prior, whose learnt offset is not 0."""
    root = tmp_path_factory.mktemp("domain")
    fdir, gdir = write_sequences(root, n=4)
    p = load_params("params.yaml", TINY_OVERRIDES)
    res = mt.train_fold(p, "06", fdir, gdir, root / "m", checkpoint_dir=root / "ck")
    return res.model_path, fdir, gdir


def test_out_of_domain_keeps_the_surface_and_fills_holes_without_the_offset(synthetic_model) -> None:
    pt, _, _ = synthetic_model
    p = Predictor.load(pt)
    assert for_domain(p, "synthetic") is p and for_domain(p, None) is p
    q = for_domain(p, "real")
    assert isinstance(q, OutOfDomain) and q.gate_at(0.25) is None and q.scale == p.scale
    assert "synthetic" in q.abstains and "real" in q.abstains
    # a plane at 2 m (inverse depth 0.5) with a square hole in the middle
    x = plane_frames(2, 32, 40, 0.5, 0.5, seed=3, camera_hole=(slice(12, 20), slice(16, 24)))
    hole = x[:, CHANNELS.index("invdepth")] <= 0
    inner, out = p.predict_all(x, CHANNELS), q.predict_all(x, CHANNELS)
    assert np.abs(inner.delta[~hole]).max() > 1e-5  # in its domain the model changes the surface
    np.testing.assert_array_equal(out.delta[~hole], 0.0)  # out of it, not at all
    # the hole filled from the plane around it, unshifted: corrected inverse depth 0.5 there
    np.testing.assert_allclose(-out.delta[hole], 0.5, atol=1e-4)
    assert not out.applied.any()
    np.testing.assert_array_equal(out.raw, inner.raw)  # the network's own output is still reported
    np.testing.assert_array_equal(q.predict(x, CHANNELS), out.delta)


def test_evaluate_fold_scores_an_out_of_domain_model_as_the_uncorrected_surface(synthetic_model, tmp_path) -> None:
    pt, fdir, gdir = synthetic_model
    p = load_params("params.yaml", TINY_OVERRIDES + ["evaluate.scales=[0.25]"])
    m = Predictor.load(pt)
    real = _mark(write_feature_store(tmp_path / "real.zarr",
                                     {0.25: plane_frames(2, 36, 44, 0.5, 0.45, seed=1,
                                                         camera_hole=(slice(10, 18), slice(10, 20)))}), "kitti_raw")
    build_groundtruth(real, tmp_path / "real_gt.zarr", 1.0)
    got = evaluate_fold(m, "real", real, tmp_path / "real_gt.zarr", p, tmp_path / "e", ablation=False, outputs=[])
    assert got["model"]["abstains"] and "real" in got["model"]["abstains"]
    sets = got["s0.25"]["sets"]
    assert sets["corrected"]["surface"]["rmse"] == sets["baseline"]["surface"]["rmse"]
    assert sets["corrected"]["surface"]["delta1"] == sets["baseline"]["surface"]["delta1"]
    # asked to apply it anyway (to measure the transfer itself), the correction changes the surface
    ap = evaluate_fold(m, "real", real, tmp_path / "real_gt.zarr", p, tmp_path / "e3", ablation=False,
                       outputs=[], out_of_domain="apply")
    assert ap["model"]["abstains"] is None
    assert ap["s0.25"]["sets"]["corrected"]["surface"]["rmse"] != sets["baseline"]["surface"]["rmse"]
    with pytest.raises(ValueError, match="out_of_domain"):
        evaluate_fold(m, "real", real, tmp_path / "real_gt.zarr", p, tmp_path / "e4", outputs=[], out_of_domain="x")
    # its own domain: the model's correction, and no abstention recorded
    own = evaluate_fold(m, "06", fdir / "06.zarr", gdir / "06.zarr", p, tmp_path / "e2", ablation=False, outputs=[])
    assert own["model"]["abstains"] is None


def _recalibrate(path: Path, focal: float) -> Path:
    """Give every scale group of a fixture store other rectified intrinsics (focal ``focal``)."""
    g = zarr.open_group(str(path), mode="r+")
    for grp in g.group_keys():
        K = np.asarray(g[grp].attrs["K"], np.float64)
        K[0, 0] = K[1, 1] = focal
        g[grp].attrs["K"] = K.tolist()
    return path


def _with_offset(p: Predictor, offset: float) -> Predictor:
    """The model as if its training sequences' checked median surface error were ``offset``."""
    return replace(p, prior=replace(p.prior, offset=offset),
                   meta=dict(p.meta, surface_offset={k: offset for k in p.meta["surface_offset"]}))


def test_the_offset_applies_only_on_the_calibrations_it_was_learnt_on(synthetic_model, tmp_path) -> None:
    pt, fdir, _ = synthetic_model
    p = _with_offset(Predictor.load(pt), 0.02)
    K = store_calibration(fdir / "06.zarr", 0.25)
    # the fixture stores' K at 0.25 (focal 100 * 0.25, centre at half the 44 x 36 frame), one calibration
    np.testing.assert_array_equal(K, [[25.0, 0, 22.0], [0, 25.0, 18.0], [0, 0, 1]])
    assert p.meta["calibrations"] == [K.tolist()]
    assert store_calibration(fdir / "06.zarr", 0.5) is None  # no such scale group
    assert for_calibration(p, K) is p and for_calibration(p, None) is p
    other = K.copy()
    other[0, 0] = other[1, 1] = 26.0
    q = for_calibration(p, other)
    assert q.prior.offset == 0.0
    assert set(q.meta["surface_offset"]) == set(p.meta["surface_offset"]) and not any(q.meta["surface_offset"].values())
    assert "25" in q.meta["offset_withheld"] and "26" in q.meta["offset_withheld"]
    assert p.meta.get("offset_withheld") is None and p.prior.offset == 0.02  # the model itself is unchanged
    assert for_calibration(q, other) is q  # withheld once: a subclass's own fields survive a second check
    # shipping its prior (no gate): the shifted surface, or with the offset withheld the surface as it is
    shipped, withheld = (replace(m, meta=dict(m.meta, fallback="test")) for m in (p, q))
    x = plane_frames(2, 32, 40, 0.5, 0.5, seed=3, camera_hole=(slice(12, 20), slice(16, 24)))
    hole = x[:, CHANNELS.index("invdepth")] <= 0
    a, b = shipped.predict_all(x, CHANNELS).delta, withheld.predict_all(x, CHANNELS).delta
    np.testing.assert_allclose(a[~hole], p.prior.offset, rtol=1e-5)  # Δ* = the offset on the surface
    np.testing.assert_array_equal(b[~hole], 0.0)
    np.testing.assert_allclose(-b[hole], 0.5, atol=1e-4)  # holes filled from the unshifted plane
    np.testing.assert_allclose(-a[hole], 0.5 - p.prior.offset, atol=1e-4)


def test_evaluate_fold_withholds_the_offset_on_another_calibration(synthetic_model, tmp_path) -> None:
    pt, fdir, gdir = synthetic_model
    p = load_params("params.yaml", TINY_OVERRIDES + ["evaluate.scales=[0.25]"])
    m = _with_offset(Predictor.load(pt), 0.02)
    own = evaluate_fold(m, "06", fdir / "06.zarr", gdir / "06.zarr", p, tmp_path / "e", ablation=False, outputs=[])
    assert own["model"]["offset_withheld"] is None and own["one_number_offset"] == {"s0.25": 0.02}
    shutil.copytree(fdir / "06.zarr", tmp_path / "06.zarr")
    other = _recalibrate(tmp_path / "06.zarr", 26.0)
    got = evaluate_fold(m, "06", other, gdir / "06.zarr", p, tmp_path / "e2", ablation=False, outputs=[])
    assert got["model"]["offset_withheld"] and got["one_number_offset"] == {"s0.25": 0.0}
    # the shifted reference is then the camera surface itself there, its holes filled
    x, o = got["s0.25"]["sets"], own["s0.25"]["sets"]
    assert x["shifted"]["surface"]["rmse"] == x["baseline"]["surface"]["rmse"]
    assert o["shifted"]["surface"]["rmse"] != o["baseline"]["surface"]["rmse"]
