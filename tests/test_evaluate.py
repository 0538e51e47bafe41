"""Evaluation harness (meshedup.eval.evaluate) and stages evaluate / finetune on tiny stores."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eval_fixtures import ConstantPredictor, OraclePredictor, frame_arrays, write_fold
from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.eval.evaluate import PredictionStore, evaluate_fold, figure_indices
from meshedup.depth.metrics import MetricAccumulator, MetricsError, correct, median_reference
from meshedup.core.channels import CHANNELS
from meshedup.core.store import StoreError

CH = list(CHANNELS)
PARAMS = load_params("params.yaml", ["evaluate.figure_frames=2", "evaluate.timing_repeats=1"])


def _run(tmp_path: Path, predictor, **kw):
    fs, gs = write_fold(tmp_path, "06", n=3, empty_frame=kw.pop("empty_frame", None))
    out = tmp_path / "eval"
    out.mkdir()
    return evaluate_fold(predictor, "06", fs, gs, PARAMS, out, **kw), out, fs, gs


def test_perfect_corrector_scores_zero_rmse_and_delta_one(tmp_path):
    m, out, fs, gs = _run(tmp_path, OraclePredictor(), outputs=[PredictionStore()])
    for s in ("s0.25", "s0.5"):
        c, b = m[s]["corrected"], m[s]["baseline"]
        assert c["pooled"]["rmse"] == pytest.approx(0.0, abs=1e-7)
        assert c["pooled"]["delta1"] == 1.0 and c["per_image"]["delta1"] == 1.0
        assert b["pooled"]["rmse"] > 0.05 and b["pooled"]["delta1"] < 1.0
        assert m[s]["rmse_gain"] == pytest.approx(1.0)
        # Δ = 0 through the correction path is the baseline, exactly
        assert m[s]["zero"]["pooled"] == b["pooled"]
        assert c["pixels"] == b["pixels"] == m[s]["median"]["pixels"]
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["s0.25"]["corrected"]["pooled"]["delta1"] == 1.0
    assert set(on_disk["s0.25"]) == {"baseline", "corrected", "median", "nearest", "inpaint", "ipbasic",
                                     "rmse_gain", "pixels_clamped", "strongest_reference",
                                     "rmse_gain_vs_strongest_reference", "bootstrap"}
    # the perfect corrector beats the strongest reference beyond the bootstrap's interval
    bs = m["s0.25"]["bootstrap"]
    assert bs["reference"] == m["s0.25"]["strongest_reference"]
    assert bs["all"]["rmse"]["hi"] < 0 and bs["all"]["rmse"]["excludes_zero"]
    assert on_disk["s0.25"]["bootstrap"]["all"]["rmse_hi"] == bs["all"]["rmse"]["hi"]
    for c in ("baseline", "corrected", "nearest"):
        # (the fixture's camera holes lie outside its mask: no "holes" set here)
        assert set(on_disk["s0.25"][c]) >= {"pooled", "surface", "fill_no_reference"}
    assert on_disk["s0.25"]["corrected"]["surface"]["rmse"] == pytest.approx(0.0, abs=1e-7)
    details = json.loads((out / "details.json").read_text())
    assert details["s0.5"]["zero"]["pooled"] == details["s0.5"]["baseline"]["pooled"]


def test_without_references_the_model_scores_the_same(tmp_path):
    # references=False (the reduced model, the other seeds): the uncorrected mesh and the model
    # only, with the same numbers as beside the references
    full, *_ = _run(tmp_path / "a", ConstantPredictor(0.003), ablation=False, outputs=[])
    bare, *_ = _run(tmp_path / "b", ConstantPredictor(0.003), ablation=False, outputs=[], references=False)
    for s in ("s0.25", "s0.5"):
        assert bare[s]["corrected"] == full[s]["corrected"] and bare[s]["baseline"] == full[s]["baseline"]
        assert bare[s]["sets"]["corrected"] == full[s]["sets"]["corrected"]
        assert not {"nearest", "median", "zero", "strongest_reference", "bootstrap"} & set(bare[s])
        assert "bootstrap" in full[s]


def test_metrics_match_hand_computation_on_the_fixture(tmp_path):
    m, *_ = _run(tmp_path, ConstantPredictor(0.0), ablation=False, outputs=[])
    # rebuild the baseline of s0.25 directly from the fixture's definition
    acc = MetricAccumulator(1.0, PARAMS.evaluate.thresholds, PARAMS.evaluate.depth_cap)
    sq, n = 0.0, 0
    for i in range(3):
        f, d, mask = frame_arrays(i, 8, 12)
        inv_c, inv_l = f[CH.index("invdepth")], f[CH.index("laser_invdepth")]
        acc.add(inv_c, inv_l, mask, inv_c)
        x = mask.astype(bool)
        sq += float(((inv_c[x] - inv_l[x]).astype(np.float64) ** 2).sum())
        n += int(x.sum())
    assert m["s0.25"]["baseline"]["pooled"]["rmse"] == pytest.approx(np.sqrt(sq / n))
    assert m["s0.25"]["baseline"]["pooled"] == pytest.approx(acc.result()["pooled"])
    assert m["s0.25"]["baseline"]["pixels"] == n


def test_prediction_store_schema_and_values(tmp_path):
    m, out, fs, gs = _run(tmp_path, OraclePredictor(), outputs=[PredictionStore()], ablation=False)
    g = store.open_group(out / "pred.zarr", "s0.5")
    assert g["delta"].shape == (3, 16, 24) and g["invdepth"].shape == (3, 16, 24)
    assert tuple(g["delta"].metadata.dimension_names) == store.DIMS_FYX
    gt = store.open_group(gs, "s0.5")
    mask = gt["mask"][:].astype(bool)
    np.testing.assert_allclose(g["delta"][:][mask], gt["delta"][:][mask], atol=1e-7)
    np.testing.assert_allclose(g["invdepth"][:][mask], 0.5, atol=1e-6)   # = the laser plane
    assert store.open_group(out / "pred.zarr").attrs["far_invdepth"] == pytest.approx(1 / PARAMS.render.zfar)
    # no surface in either mesh (the oracle predicts Δ* = 0 there): stored as 0, "no surface"
    f5 = store.open_group(fs, "s0.5")["features"]
    no_surface = (f5[:, CH.index("valid")] == 0) & (f5[:, CH.index("laser_valid")] == 0)
    assert no_surface.any() and np.all(g["invdepth"][:][no_surface] == 0)


def test_ablation_disables_each_group_at_train_scale_only(tmp_path):
    pred = OraclePredictor()
    m, *_ = _run(tmp_path, pred, outputs=[])
    a = m["ablation"]
    assert a["scale"] == PARAMS.train.scale
    assert set(a["disabled"]) == set(PARAMS.evaluate.ablation)
    assert a["disabled"]["invdepth"]["delta1"] == pytest.approx(a["baseline"]["delta1"])
    for g in ("rgb", "area", "normal", "edge_ratio", "view_angle"):
        assert a["disabled"][g]["delta1"] == 1.0
    assert a["reduced_without_finetune"]["groups"] == ["area", "edge_ratio", "view_angle"]
    # disabled passes happen only at train.scale (frames 8 x 12 there)
    disabled_calls = [c for c in pred.calls if c[1]]
    assert len(disabled_calls) == 7 * 1  # 6 groups + the reduced set, one batch of 3 frames


def test_ablation_skips_groups_the_model_lacks(tmp_path):
    m, *_ = _run(tmp_path, OraclePredictor(["rgb", "invdepth", "normal"]), outputs=[])
    assert m["ablation"]["disabled"]["area"] == {"skipped": "not an input of this model"}
    assert "reduced_without_finetune" not in m["ablation"]


def test_empty_frame_is_counted_not_scored(tmp_path):
    m, *_ = _run(tmp_path, OraclePredictor(), empty_frame=1, outputs=[])
    r = m["s0.25"]["baseline"]
    assert r["frames"] == 3 and r["frames_empty"] == 1


def test_all_invalid_sequence_is_a_clear_error(tmp_path):
    fs, gs = write_fold(tmp_path, "06", n=1, empty_frame=0)
    with pytest.raises(MetricsError, match="no valid pixel"):
        evaluate_fold(OraclePredictor(), "06", fs, gs, PARAMS, tmp_path / "e", outputs=[PredictionStore()])


def test_median_reference_is_scored_like_the_direct_computation(tmp_path):
    m, *_ = _run(tmp_path, ConstantPredictor(0.0), ablation=False, outputs=[])
    acc = MetricAccumulator(1.0, PARAMS.evaluate.thresholds, PARAMS.evaluate.depth_cap)
    for i in range(3):
        f, _, mask = frame_arrays(i, 8, 12)
        inv_c, inv_l = f[CH.index("invdepth")], f[CH.index("laser_invdepth")]
        corr, cl = correct(inv_c, median_reference(inv_c, PARAMS.evaluate.median_filter), 1 / PARAMS.render.zfar)
        acc.add(corr, inv_l, mask, inv_c, cl)
    assert m["s0.25"]["median"]["pooled"] == pytest.approx(acc.result()["pooled"])
    # the fixture's camera error is high-frequency noise on a plane: the smoother helps
    assert m["s0.25"]["median"]["pooled"]["rmse"] < m["s0.25"]["baseline"]["pooled"]["rmse"]


def test_large_delta_is_clamped_and_counted(tmp_path):
    m, *_ = _run(tmp_path, ConstantPredictor(10.0), ablation=False, outputs=[])
    c = m["s0.25"]["corrected"]
    assert c["pixels_clamped"] == c["pixels"]           # every pixel pushed to the far plane
    assert c["pooled"]["delta3"] == 0.0


def test_figures_timing_and_plots_written(tmp_path):
    m, out, *_ = _run(tmp_path, OraclePredictor())
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert "ablation.png" in figs and "errors.png" in figs
    assert [f for f in figs if f.startswith("correction_")] == ["correction_000000.png", "correction_000002.png"]
    assert all((out / "figures" / f).stat().st_size > 5000 for f in figs)
    t = json.loads((out / "timing.json").read_text())
    assert t["scale"] == 0.5 and t["ms_per_frame"] >= 0 and "cpu" in t["machine"]
    rows = json.loads((out / "plots" / "per_range_s0.25.json").read_text())
    assert [r["range"] for r in rows][:2] == ["0-5 m", "5-10 m"]
    assert rows[0]["pixels"] == m["s0.25"]["corrected"]["pixels"]      # the plane is at 2 m
    assert rows[0]["corrected_rmse"] == pytest.approx(0.0, abs=1e-7) and rows[1]["corrected_rmse"] is None


def test_figure_indices_are_evenly_spaced():
    assert figure_indices(60, 3) == [0, 30, 59]
    assert figure_indices(2, 3) == [0, 1]
    assert figure_indices(5, 0) == []


@pytest.mark.parametrize("bad", ["shape", "nan"])
def test_bad_predictor_output_is_an_error(tmp_path, bad):
    class Bad(OraclePredictor):
        def predict(self, features, channels, disabled=(), scale=None):
            n, _, h, w = features.shape
            return np.zeros((n, h, w + 1), np.float32) if bad == "shape" else np.full((n, h, w), np.nan, np.float32)

    with pytest.raises(MetricsError, match="shape" if bad == "shape" else "non-finite"):
        _run(tmp_path, Bad(), outputs=[PredictionStore()])


def test_missing_or_mismatched_stores_are_named(tmp_path):
    fs, gs = write_fold(tmp_path, "06", n=2)
    with pytest.raises(StoreError, match="missing zarr.json"):
        evaluate_fold(OraclePredictor(), "06", fs, tmp_path / "nope.zarr", PARAMS, tmp_path / "e")
    _, gs2 = write_fold(tmp_path / "other", "06", n=3)
    with pytest.raises(StoreError, match="does not match"):
        evaluate_fold(OraclePredictor(), "06", fs, gs2, PARAMS, tmp_path / "e2")


# ----------------------------------------------------------------------------- stages
TINY = ["model.width=0.0625", "model.blocks=[1,1,1,1]", "train.epochs=1", "train.epochs_low=0",
        "train.crop_height=32", "train.crop_width=32", "train.crops_per_frame=1", "train.batch_size=2",
        "train.threads=1", "train.device=cpu", "evaluate.finetune_epochs=1", "evaluate.figure_frames=1",
        "evaluate.timing_repeats=1"]


@pytest.fixture
def trained(tmp_path):
    """Stores of three sequences and a tiny model trained on 05 and 00 (fold 06)."""
    from meshedup.learn.train import train_model

    for seq in ("00", "05", "06"):
        write_fold(tmp_path / "data", seq, n=3, base=(128, 128))   # s0.25: 32 x 32
    d = tmp_path / "data"
    params = load_params("params.yaml", TINY)
    train_model(params, [d / "features/05.zarr", d / "features/00.zarr"],
                [d / "gt/05.zarr", d / "gt/00.zarr"], d / "models/06")
    return d


def _stage(module, argv):
    import importlib

    from pipeline._stage import run_stage

    mod = importlib.import_module(f"pipeline.{module}")
    run_stage(module, mod._paths, mod.main, ["--params", "params.yaml", *argv, *TINY])


def test_evaluate_and_finetune_stages_end_to_end(trained):
    d = trained
    _stage("evaluate", ["06", str(d / "models/06"), str(d / "features"), str(d / "gt"), str(d / "eval/06")])
    m = json.loads((d / "eval/06/metrics.json").read_text())
    assert set(m["ablation"]["disabled"]) == set(PARAMS.evaluate.ablation)
    m = json.loads((d / "eval/06/details.json").read_text())
    assert m["s0.25"]["zero"]["pooled"] == m["s0.25"]["baseline"]["pooled"]
    assert (d / "eval/06/pred.zarr/zarr.json").is_file() and not list(d.glob("eval/.06.tmp-*"))
    _stage("finetune", ["06", str(d / "models/06"), str(d / "features"), str(d / "gt"),
                        str(d / "models/06_reduced"), str(d / "eval/06_reduced")])
    from meshedup.learn.predict import Predictor

    p = Predictor.load(d / "models/06_reduced/model.pt")
    assert p.features == ["rgb", "invdepth", "normal"]
    r = json.loads((d / "eval/06_reduced/details.json").read_text())
    assert list(k for k in r if k.startswith("s")) == ["s0.25"] and "ablation" not in r


def test_evaluate_stage_refuses_model_trained_on_the_fold(trained, caplog):
    d = trained
    with pytest.raises(SystemExit) as exc:
        _stage("evaluate", ["05", str(d / "models/06"), str(d / "features"), str(d / "gt"), str(d / "eval/05")])
    assert exc.value.code == 2
    assert f"{d / 'models/06/model.pt'}: trained on ['05', '00'], which includes the held-out sequence 05" \
        in caplog.text
    assert not (d / "eval/05").exists() and not list(d.glob("eval/.05.tmp-*"))


def test_evaluate_stage_bad_input_leaves_no_output(trained, caplog):
    d = trained
    with pytest.raises(SystemExit) as exc:
        _stage("evaluate", ["06", str(d / "models/missing"), str(d / "features"), str(d / "gt"), str(d / "eval/06")])
    assert exc.value.code == 2 and f"{d / 'models/missing/model.pt'}: model file not found" in caplog.text
    caplog.clear()
    (d / "gt/06.zarr/s0.5/mask/zarr.json").write_text("{ truncated")
    with pytest.raises(SystemExit) as exc:
        _stage("evaluate", ["06", str(d / "models/06"), str(d / "features"), str(d / "gt"), str(d / "eval/06")])
    assert exc.value.code == 2 and str(d / "gt/06.zarr") in caplog.text
    assert not (d / "eval/06").exists()
    assert not list(d.glob("eval/.06.tmp-*"))
