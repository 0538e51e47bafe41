"""Report over folds (meshedup.report.summary, stage report): tables equal the per-fold metrics and means."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eval_fixtures import ConstantPredictor, OraclePredictor, write_fold
from meshedup.core.config import load_params
from meshedup.eval.evaluate import Figures, InferenceTiming, evaluate_fold
from meshedup.report.summary import build_report
from meshedup.core.store import StoreError

PARAMS = load_params("params.yaml", ["evaluate.figure_frames=1", "evaluate.timing_repeats=1"])


@pytest.fixture(scope="module")
def eval_root(tmp_path_factory) -> Path:
    """Evaluations of the three folds: an oracle (06), a constant Δ = 0.02 (05), Δ = 0 (00);
    and a 'reduced' evaluation of fold 06."""
    root = tmp_path_factory.mktemp("report")
    preds = {"06": OraclePredictor(), "05": ConstantPredictor(0.02), "00": ConstantPredictor(0.0)}
    for k, f in enumerate(PARAMS.folds):
        fs, gs = write_fold(root, f, n=2)
        out = root / "eval" / f
        out.mkdir(parents=True)
        evaluate_fold(preds[f], f, fs, gs, PARAMS, out,
                      outputs=[Figures(), InferenceTiming()] if k == 0 else [InferenceTiming()])
        red = root / "eval" / f"{f}_reduced"
        red.mkdir()
        evaluate_fold(OraclePredictor(["rgb", "invdepth", "normal"]), f, fs, gs, PARAMS, red,
                      ablation=False, outputs=[], scales=[0.25])
    return root / "eval"


def _table_row(md: str, start: str) -> list[str]:
    rows = [line for line in md.splitlines() if line.startswith(start)]
    assert len(rows) == 1, (start, rows)
    return [c.strip() for c in rows[0].strip("|").split("|")]


def test_report_tables_equal_fold_metrics_and_their_mean(eval_root, tmp_path):
    s = build_report(eval_root, PARAMS, tmp_path)
    md = (tmp_path / "report.md").read_text()
    folds = {f: json.loads((eval_root / f / "details.json").read_text()) for f in PARAMS.folds}
    for scale in ("0.25", "0.5"):
        means = {c: [] for c in ("baseline", "corrected")}
        for i, f in enumerate(PARAMS.folds):
            cells = _table_row(md, f"| Split {i + 1} | {f} | {scale} |")
            b = folds[f][f"s{scale}"]["baseline"]["pooled"]
            c = folds[f][f"s{scale}"]["corrected"]["pooled"]
            expect = [f"{b['rmse']:.4f}", f"{b['delta1']:.3f}", f"{b['delta2']:.3f}", f"{b['delta3']:.3f}",
                      f"{c['rmse']:.4f}", f"{c['delta1']:.3f}", f"{c['delta2']:.3f}", f"{c['delta3']:.3f}"]
            assert cells[3:] == expect
            means["baseline"].append(b["rmse"])
            means["corrected"].append(c["rmse"])
        mean_cells = _table_row(md, f"| **Mean** |  | {scale} |")
        assert mean_cells[3] == f"{np.mean(means['baseline']):.4f}"
        assert mean_cells[7] == f"{np.mean(means['corrected']):.4f}"
        assert s["mean"][f"s{scale}"]["corrected"]["pooled"]["rmse"] == pytest.approx(np.mean(means["corrected"]))
    # Table I = the mean at train.scale, beside the paper's numbers
    t1 = _table_row(md, "| **CNN corrected (ours)** |")
    assert t1[1] == f"{s['mean']['s0.25']['corrected']['pooled']['rmse']:.4f}"
    assert _table_row(md, "| *Paper, KITTI: BOR2G baseline* |")[1:5] == ["*0.051*", "*0.799*", "*0.844*", "*0.870*"]
    # the per-fold summary file holds the same numbers
    details = json.loads((tmp_path / "details.json").read_text())
    assert details["folds"]["05"]["s0.5"]["corrected"]["pooled"] == folds["05"]["s0.5"]["corrected"]["pooled"]
    assert details["splits"] == {"split1": "06", "split2": "05", "split3": "00"}
    headline = json.loads((tmp_path / "metrics.json").read_text())
    for f in PARAMS.folds:
        for k in ("rmse", "delta1", "delta2", "delta3"):
            assert headline["folds"][f]["s0.5"]["corrected"][k] == folds[f]["s0.5"]["corrected"]["pooled"][k]
    assert headline["mean"]["s0.25"]["baseline"]["rmse"] == pytest.approx(
        np.mean([folds[f]["s0.25"]["baseline"]["pooled"]["rmse"] for f in PARAMS.folds]))


def test_checks_ablation_table2_and_timing(eval_root, tmp_path):
    s = build_report(eval_root, PARAMS, tmp_path)
    md = (tmp_path / "report.md").read_text()
    c = s["checks"]
    # fold 00 predicts Δ = 0: it does not beat the baseline, and the report says so
    assert c["corrected_beats_baseline_every_fold"] is False
    assert c["per_fold"]["06"] == {"rmse": True, "delta1": True}
    assert "fails on" in md and "00 (rmse, delta1)" in md
    assert "Realism: uncorrected δ1 on this data" in md
    # Table II: reduced fine-tuned row = mean of the reduced evaluations (oracle: δ1 = 1)
    assert s["table2"]["reduced_finetuned"] == 1.0
    assert _table_row(md, "| Only rgb, invdepth, normal, fine-tuned")[1] == "1.000"
    abl = s["ablation"]
    assert abl["disabled"]["invdepth"] == pytest.approx(np.mean(
        [json.loads((eval_root / f / "details.json").read_text())["ablation"]["disabled"]["invdepth"]["delta1"]
         for f in PARAMS.folds]))
    assert s["timing"]["scale"] == 0.5 and "ms per frame at scale 0.5" in md


def test_figures_exist_and_are_linked(eval_root, tmp_path):
    build_report(eval_root, PARAMS, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert (tmp_path / "figures" / "ablation.png").stat().st_size > 5000
    links = [line.split("(")[1].rstrip(")") for line in md.splitlines() if line.startswith("![")]
    assert "figures/ablation.png" in links and any("correction_" in x for x in links)
    for link in links:
        assert (tmp_path / link).is_file(), link


def test_missing_fold_is_a_clear_error(eval_root, tmp_path):
    params = load_params("params.yaml", ["folds=[06,05]", "data.sequences=[00,05,06]"])
    build_report(eval_root, params, tmp_path / "ok")            # a subset of folds works
    with pytest.raises(StoreError, match=r"07/details.json: not found"):
        bad = load_params("params.yaml", ["folds=[06,07]", "data.sequences=[06,07]"])
        build_report(eval_root, bad, tmp_path / "bad")


def test_report_stage_publishes_atomically(eval_root, tmp_path, caplog):
    from pipeline import report
    from pipeline._stage import run_stage

    out = tmp_path / "report"
    run_stage("report", report._paths, report.main, ["--params", "params.yaml", str(eval_root), str(out)])
    assert (out / "report.md").is_file() and (out / "metrics.json").is_file()
    with pytest.raises(SystemExit) as exc:
        run_stage("report", report._paths, report.main, ["--params", "params.yaml", str(tmp_path / "none"),
                                                          str(tmp_path / "r2")])
    assert exc.value.code == 2 and str(tmp_path / "none") in caplog.text
    assert not (tmp_path / "r2").exists() and not list(tmp_path.glob(".r2.tmp-*"))


def test_per_range_rows_pool_by_pixel_count(tmp_path):
    from meshedup.report.summary import pooled_ranges
    from meshedup.core.store import write_json

    a, b = tmp_path / "a.json", tmp_path / "b.json"
    write_json(a, [{"depth_m": 2.5, "range": "0-5 m", "pixels": 1, "corrected_rmse": 0.2, "corrected_delta1": 0.0}])
    write_json(b, [{"depth_m": 2.5, "range": "0-5 m", "pixels": 3, "corrected_rmse": 0.1, "corrected_delta1": 1.0}])
    (r,) = pooled_ranges([a, b])
    assert r["pixels"] == 4
    assert r["corrected_rmse"] == pytest.approx(np.sqrt((0.04 + 3 * 0.01) / 4))
    assert r["corrected_delta1"] == pytest.approx(0.75)
    assert pooled_ranges([a, tmp_path / "missing.json"]) == []
