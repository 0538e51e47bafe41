"""Δgt = A/d_c - A/d_l on analytic planes; masks; the stage; bad input leaves no output."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fixtures_learning import plane_frames, write_feature_store
from meshedup.core import store
from meshedup.targets.groundtruth import build_groundtruth, delta_gt
from meshedup.core.channels import CHANNELS
from pipeline import groundtruth as stage

H, W = 12, 16
LASER_HOLE = (slice(2, 5), slice(3, 9))
CAMERA_HOLE = (slice(8, 10), slice(10, 14))


def planes_store(path: Path, A: float = 1.0) -> Path:
    # camera plane at 2 m, laser plane at 4 m: Δgt = A/2 - A/4 = A/4 exactly.
    return write_feature_store(path, {
        0.25: plane_frames(3, H, W, A / 2, A / 4, laser_hole=LASER_HOLE, camera_hole=CAMERA_HOLE),
        0.5: plane_frames(3, 2 * H, 2 * W, A / 2, A / 4, laser_hole=LASER_HOLE)}, A=A)


@pytest.mark.parametrize("A", [1.0, 2.0])
def test_planes_exact_and_holes_masked(tmp_path: Path, A: float) -> None:
    feats = planes_store(tmp_path / "f.zarr", A)
    summary = build_groundtruth(feats, tmp_path / "gt.zarr", A)
    g = store.open_group(tmp_path / "gt.zarr", "s0.25")
    delta, mask = np.asarray(g["delta"][:]), np.asarray(g["mask"][:])
    assert delta.shape == (3, H, W) and delta.dtype == np.float32 and mask.dtype == np.uint8
    expected_mask = np.ones((H, W), bool)
    expected_mask[LASER_HOLE] = False  # the mask is the laser's surface (paper, design §4)
    both = expected_mask.copy()
    both[CAMERA_HOLE] = False
    for f in range(3):
        assert np.array_equal(mask[f].astype(bool), expected_mask)
        assert np.all(delta[f][both] == np.float32(A / 4))  # exact
        # a camera hole under a laser surface: no-surface inverse depth 0, so Δgt = -A/d_l
        assert np.all(delta[f][CAMERA_HOLE] == np.float32(-A / 4))
        assert np.all(delta[f][~expected_mask] == 0.0)
    assert g.attrs["A"] == A and g.attrs["scale"] == 0.25
    assert g.attrs["valid_fraction"] == pytest.approx([expected_mask.mean()] * 3)
    assert g.attrs["camera_hole_fraction"] == pytest.approx([8 / (H * W)] * 3)
    assert summary["s0.25"] == pytest.approx(expected_mask.mean())
    g5 = store.open_group(tmp_path / "gt.zarr", "s0.5")
    assert g5["delta"].shape == (3, 2 * H, 2 * W)
    # readable with xarray, named dimensions
    ds = xr.open_zarr(tmp_path / "gt.zarr", group="s0.5", consolidated=False)
    assert ds["delta"].dims == ("frame", "y", "x")


def test_delta_gt_function() -> None:
    inv = np.array([[0.5, 0.5, 0.0]], np.float32)
    linv = np.array([[0.25, 0.0, 0.1]], np.float32)
    d, m = delta_gt(inv, linv, inv > 0, linv > 0)
    assert d.tolist() == [[0.25, 0.0, np.float32(-0.1)]] and m.tolist() == [[1, 0, 1]]
    with pytest.raises(ValueError, match="shape"):
        delta_gt(inv, linv[:, :2], inv > 0, linv > 0)
    with pytest.raises(ValueError, match="non-finite"):
        delta_gt(np.array([[np.nan]]), np.array([[0.1]]), np.ones((1, 1)), np.ones((1, 1)))


def test_stage_cli(tmp_path: Path) -> None:
    feats = planes_store(tmp_path / "f.zarr")
    stage_argv = ["--params", "params.yaml", str(feats), str(tmp_path / "gt.zarr")]
    from pipeline._stage import run_stage
    run_stage("groundtruth", stage._paths, stage.main, stage_argv)
    assert (tmp_path / "gt.zarr" / "s0.25" / "delta" / "zarr.json").is_file()


def test_A_mismatch_leaves_no_output(tmp_path: Path) -> None:
    feats = planes_store(tmp_path / "f.zarr", A=2.0)
    with pytest.raises(store.StoreError, match=r"A=2.0.*data.A=1.0"):
        build_groundtruth(feats, tmp_path / "gt.zarr", 1.0)
    assert not (tmp_path / "gt.zarr").exists()
    assert not list(tmp_path.glob(".gt.zarr.tmp-*"))


def test_missing_channel_and_store(tmp_path: Path) -> None:
    chans = [c for c in CHANNELS if c != "laser_valid"]
    x = plane_frames(2, H, W, 0.5, 0.25)[:, [CHANNELS.index(c) for c in chans]]
    feats = write_feature_store(tmp_path / "f.zarr", {0.25: x}, channels=chans)
    with pytest.raises(store.StoreError, match=r"f.zarr.*laser_valid"):
        build_groundtruth(feats, tmp_path / "gt.zarr", 1.0)
    with pytest.raises(store.StoreError, match="missing zarr.json"):
        build_groundtruth(tmp_path / "nope.zarr", tmp_path / "gt.zarr", 1.0)
    assert not (tmp_path / "gt.zarr").exists()


def test_truncated_shard_named(tmp_path: Path) -> None:
    feats = planes_store(tmp_path / "f.zarr")
    shard = sorted((feats / "s0.25" / "features" / "c").rglob("*"))
    shard = [p for p in shard if p.is_file()][0]
    shard.write_bytes(shard.read_bytes()[:50])
    with pytest.raises(store.StoreError, match="corrupt or truncated"):
        build_groundtruth(feats, tmp_path / "gt.zarr", 1.0)
    assert not (tmp_path / "gt.zarr").exists()
