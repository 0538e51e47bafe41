"""The whole DVC pipeline, as a user runs it, on a tiny configuration (CPU, a few minutes).

One fresh project copy: ``dvc repro`` builds every stage; a second ``dvc status`` is clean;
``dvc exp run -S train.lr=...`` reruns only the stages downstream of training; the metrics,
plots and experiment tables DVC shows are there.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from pathlib import Path

import pytest
import yaml

from project_copy import json_floats, make_copy, run

pytestmark = pytest.mark.slow


def _stages_run(output: str) -> list[str]:
    return re.findall(r"Running stage '([^']+)'", output)


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    proj = make_copy(tmp_path_factory.mktemp("e2e") / "proj")
    res = run(["dvc", "repro"], proj)
    ran = _stages_run(res.stdout)
    assert {s.split("@")[0] for s in ran} >= {
        "synthesize", "stereo", "fuse", "render", "truth", "groundtruth", "train", "evaluate", "report"}
    run(["git", "add", "-A"], proj)
    run(["git", "commit", "-qm", "repro"], proj)
    return proj


def test_outputs_exist_and_metrics_are_finite(project: Path):
    for seq in ("00", "06"):
        assert (project / f"data/raw/{seq}/dataset/poses/{seq}.txt").is_file()
        assert (project / f"data/fused/{seq}/camera.ply").is_file()
        assert (project / f"data/features/{seq}.zarr/zarr.json").is_file()
        assert (project / f"data/gt/{seq}.zarr/zarr.json").is_file()
        assert (project / f"data/truth/{seq}.zarr/zarr.json").is_file()
    for fold in ("06", "00"):
        assert (project / f"data/models/{fold}/model.pt").is_file()
        assert (project / f"data/eval/{fold}/metrics.json").is_file()
        for mesh in ("corrected", "control", "reference"):
            assert (project / f"data/corrected/{fold}/{mesh}.ply").is_file()
        assert json.loads((project / f"data/corrected/{fold}/metrics.json").read_text())["meshes"]
    assert (project / "data/report/report.md").read_text().strip()
    assert "## Meshes: re-fusion" in (project / "data/report/report.md").read_text()
    # the real drive went through the data stages like every sequence, and trained nothing
    import torch
    assert (project / "data/features/real.zarr/zarr.json").is_file() and (project / "data/gt/real.zarr").is_dir()
    assert json.loads((project / "data/fused/real/report.json").read_text())["camera"]["triangles"] > 0
    assert not (project / "data/realism/real").exists()
    for fold in ("06", "00"):
        trained_on = torch.load(project / f"data/models/{fold}/model.pt", map_location="cpu",
                                weights_only=False)["train_sequences"]
        assert [Path(s).name for s in trained_on] == [f"{'00' if fold == '06' else '06'}.zarr"]
    real = json.loads((project / "data/realism/realism.json").read_text())
    assert real["real"]["frames"] == 2 and real["train"]["frames"] == 2 * 4
    assert set(real["transfer"]) == {"06", "00"}
    assert all(v["seen_in_training"] == [] for v in real["transfer"].values())   # synthetic training
    assert {r["statistic"] for r in real["comparison"]} >= {"hole_share", "surface_delta1", "delta_p50"}
    assert "## Realism" in (project / "data/report/report.md").read_text()
    assert "### Transfer" in (project / "data/report/report.md").read_text()
    metrics = json.loads((project / "data/report/metrics.json").read_text())
    numbers = json_floats(metrics)
    assert numbers and all(math.isfinite(v) for v in numbers)


def test_second_repro_runs_nothing(project: Path):
    assert "up to date" in run(["dvc", "status"], project).stdout
    res = run(["dvc", "repro"], project)
    assert _stages_run(res.stdout) == []


def test_dvc_shows_metrics_and_plots(project: Path):
    shown = json.loads(run(["dvc", "metrics", "show", "--json"], project).stdout)
    files = next(iter(shown.values()))["data"]           # the workspace (DVC names it "" or "workspace")
    assert set(files) == {"data/metrics/mean.json", "data/metrics/06.json", "data/metrics/00.json"}
    for f in files.values():  # one seed (seed_spread: []): no "seeds" block
        assert set(f["data"]) == {"baseline", "corrected", "reference"}
    table = run(["dvc", "metrics", "show"], project).stdout
    assert max(map(len, table.splitlines())) <= 200, table
    # the metrics are in git, so HEAD has them (a diff against HEAD needs no rerun)
    assert "data/metrics/mean.json" in run(["git", "ls-files", "data/metrics"], project).stdout
    plots = run(["dvc", "plots", "show", "--json"], project).stdout
    assert "data/models/06/live/plots/metrics" in plots


def _lock_hashes(project: Path) -> dict[str, str]:
    lock = yaml.safe_load((project / "dvc.lock").read_text())
    return {f"{name}:{out['path']}": out.get("md5", "")
            for name, stage in lock["stages"].items() for out in stage.get("outs", [])
            # wall-clock timings (evaluate's timing.json, DVCLive's epoch_s) may differ
            if "timing" not in out["path"] and "/live" not in out["path"]}


def test_forced_rerun_is_deterministic(project: Path):
    """Same params -> identical arrays and meshes (synthesize..groundtruth), model and metrics."""
    meshes = [project / "data/fused/00" / n for n in ("camera.ply", "laser.ply")]
    before_meshes = [hashlib.sha256(p.read_bytes()).hexdigest() for p in meshes]
    before = _lock_hashes(project)
    targets = ["synthesize@00", "stereo@00", "fuse@00", "render@00", "groundtruth@00",
               "train@06", "evaluate@06"]
    run(["dvc", "repro", "--force", "--single-item", *targets], project)
    after = _lock_hashes(project)
    changed = [k for k in before if before[k] != after.get(k)]
    assert not changed, changed
    assert [hashlib.sha256(p.read_bytes()).hexdigest() for p in meshes] == before_meshes
    # fuse rerun alone leaves render up to date
    run(["dvc", "repro", "--force", "--single-item", "fuse@00"], project)
    assert "up to date" in run(["dvc", "status", "render@00"], project).stdout


def test_exp_run_with_train_param_reruns_only_downstream(project: Path):
    res = run(["dvc", "exp", "run", "-S", "train.lr=3e-4", "-n", "lr3e-4"], project)
    kinds = {s.split("@")[0] for s in _stages_run(res.stdout)}
    assert "train" in kinds
    assert kinds <= {"train", "seeds", "evaluate", "finetune", "remesh", "realism", "report"}, kinds
    rows = json.loads(run(["dvc", "exp", "show", "--json"], project).stdout)

    def corrected(row: dict) -> float:
        return row["data"]["metrics"]["data/metrics/mean.json"]["data"]["corrected"]["rmse"]

    # rows: the workspace, then the commit the experiment started from, holding the experiment
    base = next(r for r in rows if any(e.get("name") == "lr3e-4" for e in (r.get("experiments") or [])))
    exp = next(e for e in base["experiments"] if e.get("name") == "lr3e-4")["revs"][0]
    assert corrected(base) != corrected(exp)             # both carry metrics, and they differ
    # the README's comparison command fits a 200-column terminal
    shown = run(["dvc", "exp", "show", "--only-changed", "--no-pager", "--drop", "data/(?!metrics/mean)"],
                project, env_extra={"COLUMNS": "200"}).stdout
    assert "corrected.rmse" in shown and "train.lr" in shown and "…" not in shown, shown
    assert max(map(len, shown.splitlines())) <= 200, shown


def test_seed_spread_reruns_only_the_extra_seeds(project: Path):
    """``-S seed_spread=[1]`` trains one more model per fold, leaves the shipped models alone,
    and puts mean ± sd over the two seeds in data/metrics and the report."""
    res = run(["dvc", "exp", "run", "-S", "seed_spread=[1]", "-n", "seeds"], project)
    kinds = {s.split("@")[0] for s in _stages_run(res.stdout)}
    assert kinds == {"seeds", "evaluate", "report"}, kinds
    assert (project / "data/seeds/06/1/model.pt").is_file()
    mean = json.loads((project / "data/metrics/mean.json").read_text())
    sp = mean["seeds"]
    assert sp["n"] == 2 and sp["rmse_sd"] >= 0 and math.isfinite(sp["rmse_mean"])
    fold = json.loads((project / "data/eval/06/seeds.json").read_text())
    assert fold["seeds"] == [0, 1]
    b = fold["s0.5"]
    # the shipped model's row is the evaluation's own number
    details = json.loads((project / "data/eval/06/details.json").read_text())
    assert b["per_seed"]["0"]["rmse"] == pytest.approx(details["s0.5"]["corrected"]["pooled"]["rmse"], rel=1e-12)
    assert b["rmse"]["mean"] == pytest.approx((b["per_seed"]["0"]["rmse"] + b["per_seed"]["1"]["rmse"]) / 2)
    assert "### Over training seeds" in (project / "data/report/report.md").read_text()
