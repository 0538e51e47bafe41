"""Real-KITTI mode, through exactly the code path a user's tree takes (README, "Running on your
KITTI odometry data").

No real KITTI here: a synthetic sequence is copied into a bare KITTI odometry tree (sequences/,
poses/, no truth mesh, no meta file) and the real ``dvc.yaml`` runs on it with
``data.source=kitti data.kitti_root=<tree>``, from validation to ground truth.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from meshedup.io import kitti

from meshedup.core import store
from project_copy import ROOT, TINY, env, make_copy, run

pytestmark = pytest.mark.slow


def test_kitti_tree_runs_through_the_pipeline(tmp_path):
    synth = tmp_path / "synth00"
    cmd = [sys.executable, "-m", "pipeline.synthesize", "--params", str(ROOT / "params.yaml"),
           "00", str(synth)] + [f"{k}={v}".replace(" ", "") for k, v in TINY.items()]
    subprocess.run(cmd, cwd=ROOT, env=env(), check=True, capture_output=True, timeout=600)
    root = tmp_path / "KITTI" / "dataset"
    shutil.copytree(synth / "dataset", root)          # exactly the KITTI layout; no truth.ply
    assert not list(root.rglob("*.ply")) and not list(root.rglob("meta.json"))

    proj = make_copy(tmp_path / "proj", {**TINY, "data.source": "kitti", "data.kitti_root": str(root)})
    run(["dvc", "repro", "groundtruth@00"], proj)

    meta = json.loads((proj / "data/raw/00/meta.json").read_text())
    assert meta["source"] == "kitti" and meta["root"] == str(root) and meta["frames"] == 4
    assert not (proj / "data/raw/00/dataset").exists()           # validated, not copied
    assert len(kitti.open_raw(proj / "data/raw/00").validate()) == 4
    report = json.loads((proj / "data/fused/00/report.json").read_text())
    assert "skipped" in json.dumps(report["quality"])             # no truth for real data
    g = store.open_group(proj / "data/gt/00.zarr", "s1")
    assert g["delta"].shape[0] == 4 and 0 < sum(g.attrs["valid_fraction"])
