"""Each stage, fed its typical bad input, stops with a clear message naming the culprit and
leaves no partial output (README, "Data layout": exit statuses). Stages run as a user runs them: ``python -m``."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from meshedup.io import kitti
from project_copy import ROOT, TINY, env


def overrides(extra: dict[str, object] | None = None) -> list[str]:
    vals = {**TINY, "synth.frames": 2, **(extra or {})}
    return [f"{k}={v}".replace(" ", "") if not isinstance(v, str) else f"{k}={v}"
            for k, v in vals.items()]


def stage(name: str, *args: object, extra: dict[str, object] | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", f"pipeline.{name}", "--params", str(ROOT / "params.yaml"),
           *map(str, args), *overrides(extra)]
    return subprocess.run(cmd, cwd=ROOT, env=env(), capture_output=True, text=True, timeout=600)


def assert_fails(res: subprocess.CompletedProcess, *needles: str) -> None:
    assert res.returncode == 2, f"exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    for needle in needles:
        assert needle in res.stderr, f"{needle!r} not in:\n{res.stderr}"


def assert_no_output(out: Path) -> None:
    assert not out.exists(), f"{out} exists after a failed stage"
    assert not list(out.parent.glob(f".{out.name}.tmp-*")), "temporary output left behind"


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A two-frame synthetic sequence 00, built by the synthesize stage itself."""
    out = tmp_path_factory.mktemp("bad") / "raw00"
    res = stage("synthesize", "00", out)
    assert res.returncode == 0, res.stderr
    return out


def copy_raw(raw: Path, dest: Path) -> kitti.KittiSequence:
    shutil.copytree(raw, dest)
    return kitti.open_raw(dest)


def test_unknown_sequence(tmp_path):
    out = tmp_path / "raw"
    assert_fails(stage("synthesize", "x1", out), "x1")  # not in synth.seeds and not a number
    assert_no_output(out)


def test_missing_sequence_folder(tmp_path):
    out = tmp_path / "stereo.zarr"
    assert_fails(stage("stereo", tmp_path / "raw99", out), "raw99", "meta.json")
    assert_no_output(out)


def test_unknown_params_key(raw, tmp_path):
    out = tmp_path / "stereo.zarr"
    assert_fails(stage("stereo", raw, out, extra={"+stereo.blocksize": 5}), "stereo.blocksize")
    assert_no_output(out)


def test_kitti_tree_missing_tr(raw, tmp_path):
    root = tmp_path / "kitti"
    shutil.copytree(raw / "dataset", root)
    calib = root / "sequences" / "00" / "calib.txt"
    calib.write_text("".join(l + "\n" for l in calib.read_text().splitlines() if not l.startswith("Tr")))
    out = tmp_path / "raw00"
    res = stage("synthesize", "00", out, extra={"data.source": "kitti", "data.kitti_root": str(root)})
    assert_fails(res, str(calib), "'Tr'")
    assert_no_output(out)


def test_truncated_velodyne(raw, tmp_path):
    seq = copy_raw(raw, tmp_path / "raw")
    bin1 = seq.velodyne_path(1)
    bin1.write_bytes(bin1.read_bytes()[:-5])
    out = tmp_path / "fused"
    stereo = tmp_path / "stereo.zarr"
    assert stage("stereo", tmp_path / "raw", stereo).returncode == 0
    assert_fails(stage("fuse", "00", tmp_path / "raw", stereo, out), str(bin1), "multiple of 16")
    assert_no_output(out)


def test_nan_pose(raw, tmp_path):
    seq = copy_raw(raw, tmp_path / "raw")
    rows = seq.poses_path.read_text().splitlines()
    rows[1] = " ".join(["nan"] + rows[1].split()[1:])
    seq.poses_path.write_text("\n".join(rows) + "\n")
    out = tmp_path / "stereo.zarr"
    stereo_res = stage("stereo", tmp_path / "raw", out)
    # stereo needs no poses; fusion does: the NaN pose is reported wherever it is read
    fused = tmp_path / "fused"
    if stereo_res.returncode == 0:
        res = stage("fuse", "00", tmp_path / "raw", out, fused)
        assert_fails(res, str(seq.poses_path), "NaN")
        assert_no_output(fused)
    else:
        assert_fails(stereo_res, str(seq.poses_path), "NaN")
        assert_no_output(out)


@pytest.mark.parametrize("workers", [1, 2])
def test_empty_mesh(raw, tmp_path, workers):
    # workers=2: the error is raised in a pool worker's set-up and must still reach the user
    fused = tmp_path / "fused"
    fused.mkdir()
    for name in ("camera.ply", "laser.ply"):
        (fused / name).write_text(
            "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
            "property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
    out = tmp_path / "features.zarr"
    res = stage("render", raw, fused, out, tmp_path / "exr", extra={"render.workers": workers})
    assert_fails(res, "camera.ply")
    assert_no_output(out)


def test_unknown_feature_name(tmp_path):
    out = tmp_path / "models" / "06"
    res = stage("train", "06", tmp_path / "features", tmp_path / "gt", out,
                extra={"data.features": "[rgb,colour]"})
    assert_fails(res, "colour")
    assert_no_output(out / "model.pt")


@pytest.mark.slow
def test_corrupt_feature_shard_found_by_groundtruth(raw, tmp_path):
    """A corrupt shard in an upstream store is reported by the stage that reads it."""
    fused = tmp_path / "fused"
    stereo = tmp_path / "stereo.zarr"
    feats = tmp_path / "features.zarr"
    assert stage("stereo", raw, stereo).returncode == 0
    assert stage("fuse", "00", raw, stereo, fused).returncode == 0
    res = stage("render", raw, fused, feats, tmp_path / "exr")
    assert res.returncode == 0, res.stderr
    shard = next(p for p in sorted((feats / "s0.5" / "features").rglob("*"))
                 if p.is_file() and p.name != "zarr.json")
    shard.write_bytes(shard.read_bytes()[:100])
    out = tmp_path / "gt.zarr"
    assert_fails(stage("groundtruth", feats, out), "features.zarr")
    assert_no_output(out)
