"""Real KITTI, end to end: the in-repo raw snippet (``tests/data/kitti_raw``,
three frames of drive 2011_09_26_0013) through the real ``dvc.yaml``, the two KITTI layouts in
one run (per-sequence ``data.inputs``): convert + validate -> stereo -> fuse -> render ->
groundtruth -> train -> evaluate (-> finetune, report).

Two sequences cut from the one drive, disjoint: ``13a`` = frame 0 read as a KITTI *raw* drive
(training), ``13b`` = frames 1..2 of the same frames written first as a KITTI *odometry*
sequence (held out, fold ``13b``). Full-resolution stereo (1242x375, the default 128
disparities: depth from 3 m), features at the default scales 0.25 and 0.5, a one-epoch network.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from pathlib import Path

from meshedup.io import kitti, kitti_raw

from meshedup.core import store
from project_copy import ROOT, TINY, json_floats, make_copy, run

pytestmark = pytest.mark.slow

SNIPPET = ROOT / "tests/data/kitti_raw/2011_09_26/2011_09_26_drive_0013_sync"
DRIVE = SNIPPET.relative_to(ROOT).as_posix()   # relative: resolved in the project copy
SEQS = {"13a": (0, 0), "13b": (1, 2)}
KEEP = ("train.", "model.", "evaluate.finetune_epochs", "render.workers", "fusion.")
def real_params(odometry_root: Path) -> dict[str, object]:
    """13a from the raw drive, 13b a frame selection of the odometry tree (the same frames)."""
    return {
        **{k: v for k, v in TINY.items() if k.startswith(KEEP) and k != "train.scale"},
        "data.source": "synthetic",   # every sequence below names its own source
        "data.sequences": [*SEQS, "real"],   # real: the realism drive (the default snippet)
        "folds": ["13b"],
        "data.inputs": {"13a": {"source": "kitti_raw", "drive": DRIVE, "first": 0, "last": 0},
                        "13b": {"source": "kitti", "root": str(odometry_root), "seq": "13",
                                "first": 1, "last": 2}},
    }


def test_real_snippet_runs_through_the_whole_pipeline(tmp_path):
    odo = tmp_path / "odometry"
    kitti_raw.convert(SNIPPET, odo, "13")          # the snippet as a KITTI odometry sequence
    proj = make_copy(tmp_path / "proj", real_params(odo))
    res = run(["dvc", "repro"], proj)
    ran = {s.split("@")[0] for s in re.findall(r"Running stage '([^']+)'", res.stdout)}
    assert ran >= {"synthesize", "stereo", "fuse", "render", "groundtruth", "train", "evaluate",
                   "finetune", "realism", "report"}, ran

    for seq, (first, last) in SEQS.items():
        n = last - first + 1
        meta = json.loads((proj / f"data/raw/{seq}/meta.json").read_text())
        if seq == "13a":
            assert (meta["source"], meta["first"], meta["last"], meta["frames"]) == ("kitti_raw", first, last, n)
        else:
            assert (meta["source"], meta["frames_of"], meta["frames"]) == (
                "kitti", {"seq": "13", "first": first, "last": last, "step": 1}, n)
        s = kitti.open_raw(proj / f"data/raw/{seq}").validate()
        assert len(s) == n and s.image_size == (1242, 375)
        np.testing.assert_allclose(s.poses[0], np.eye(4), atol=1e-12)   # world = cam0 of `first`
        # the images are the snippet's, byte for byte (linked or copied, not re-encoded)
        for i in range(n):
            assert s.image_path(2, i).read_bytes() == (
                SNIPPET / "image_02/data" / f"{first + i:010d}.png").read_bytes()
        # the car drives forward (+z of cam0), about 1.1-1.2 m per frame (10 Hz)
        if n > 1:
            assert 0.5 < s.poses[1][2, 3] < 2.0
        report = json.loads((proj / f"data/fused/{seq}/report.json").read_text())
        assert "skipped" in json.dumps(report["quality"])             # no truth for real data
        for mesh in ("camera", "laser"):
            assert report[mesh]["triangles"] > 0, (seq, mesh, report[mesh])
        stereo = store.open_group(proj / f"data/stereo/{seq}.zarr")
        assert stereo["depth"].shape[0] == n
        for scale in (0.25, 0.5):
            g = store.open_group(proj / f"data/gt/{seq}.zarr", store.scale_group(scale))
            assert g["delta"].shape[0] == n
            vf = g.attrs["valid_fraction"]
            assert len(vf) == n and all(0 < v < 1 for v in vf), vf
        truth = store.open_group(proj / f"data/truth/{seq}.zarr")
        assert truth.attrs["available"] is False

    metrics = json.loads((proj / "data/eval/13b/metrics.json").read_text())
    numbers = json_floats(metrics)
    assert numbers and all(math.isfinite(v) for v in numbers)
    for scale in (0.25, 0.5):
        m = metrics[store.scale_group(scale)]
        for model in ("baseline", "corrected", "nearest"):
            pooled = m[model]["pooled"]
            assert 0 < pooled["delta1"] <= 1 and 0 < pooled["rmse"] < math.inf, (scale, model, pooled)
        # the camera mesh has holes under the laser surface (the network's job), so holes exist
        assert m["baseline"]["holes"]["delta1"] == 0 and m["corrected"]["holes"]["delta1"] > 0
    assert "13b" in (proj / "data/report/report.md").read_text()
    # the realism drive is the snippet itself: fold 13b's model was trained on its frame 0 (13a)
    real = json.loads((proj / "data/realism/realism.json").read_text())
    assert real["transfer"]["13b"]["seen_in_training"] == ["13a (frames 0..0)"]
    assert "| 13b (seen) | corrected |" in (proj / "data/report/report.md").read_text()
