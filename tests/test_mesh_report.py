"""The mesh section of report.md (meshedup.report.meshes) on hand-made remesh metrics."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from meshedup.report import meshes as mesh_report
from meshedup.core.store import StoreError


def metrics(f_corr: float, acc_corr: float) -> dict:
    def row(f: float, acc: float) -> dict:
        return {"accuracy_median": acc, "accuracy_p90": 2 * acc, "completeness": 0.8, "completeness_tol": 0.2,
                "chamfer": 0.3, "fscore": {t: {"precision": f, "recall": f, "f": f} for t in ("0.1", "0.2", "0.5")}}
    rows = {"camera": row(0.5, 0.10), "control": row(0.55, 0.10), "reference": {**row(0.6, 0.12), "filler": "ipbasic"},
            "corrected": {**row(f_corr, acc_corr), "hole_pixels": 200, "hole_pixels_integrated": 50,
                          "hole_pixels_integrated_no_true_surface": 5},
            "laser": row(0.9, 0.03)}
    return {"fold": "06", "scale": 0.25, "reference_surface": "truth", "taus": [0.1, 0.2, 0.5],
            "fill_max_px": 8.0, "sample_spacing": 0.05, "meshes": rows}


def test_goal_needs_every_comparison() -> None:
    assert mesh_report.goal(metrics(0.7, 0.10))["met"]
    g = mesh_report.goal(metrics(0.58, 0.10))  # above camera and control, below the reference
    assert g["tau"] == "0.2" and g["f_beats"] == {"camera": True, "control": True, "reference": False}
    assert not g["met"]
    g = mesh_report.goal(metrics(0.7, 0.11))  # F fine, median accuracy worse than the camera mesh's
    assert all(g["f_beats"].values()) and not g["accuracy_not_worse"] and not g["met"]


def test_markdown_rows_and_shares() -> None:
    L = mesh_report.markdown({"06": metrics(0.7, 0.1)}, {"06": "figures/06/mesh_errors.png"})
    text = "\n".join(L)
    rows = [l for l in L if l.startswith("| 06 |")]
    assert len(rows) == 5
    assert [r.split(" | ")[2].removesuffix(" (ipbasic)") for r in rows] == list(mesh_report.LABELS.values())  # order
    corr = next(r for r in rows if "CNN corrected" in r)
    assert "| 25.0 % | 10.0 % |" in corr  # 50 of 200 holes integrated; 5 of those 50 without truth
    assert "Reference filler re-fused (ipbasic)" in text
    assert "goal met" in text and "figures/06/mesh_errors.png" in text


def test_load_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match=r"06/metrics.json: not found \(run the remesh@06 stage\)"):
        mesh_report.load(tmp_path, ["06"])
    (tmp_path / "06").mkdir()
    (tmp_path / "06" / "metrics.json").write_text(json.dumps({"fold": "06"}))
    with pytest.raises(StoreError, match="not a remesh metrics file"):
        mesh_report.load(tmp_path, ["06"])
