"""Δgt = A/d_c - A/d_l on analytic planes; masks; the stage; bad input leaves no output."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fixtures_learning import plane_frames, write_feature_store
from meshedup.core import store
from meshedup.io import kitti
from meshedup.targets.groundtruth import build_groundtruth, delta_gt, nearest_return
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


def test_near_laser_surfaces_left_out(tmp_path: Path) -> None:
    # laser plane at 4 m with a near patch at 1.25 m (inverse depth 0.8): with a 2 m minimum the
    # patch leaves the mask and Δgt is 0 there; the rest stays A/2 - A/4 exactly
    x = plane_frames(2, H, W, 0.5, 0.25, laser_hole=LASER_HOLE)
    near = (slice(6, 9), slice(0, 4))
    x[(slice(None), CHANNELS.index("laser_invdepth"), *near)] = 0.8
    feats = write_feature_store(tmp_path / "f.zarr", {0.25: x})
    build_groundtruth(feats, tmp_path / "all.zarr", 1.0)
    build_groundtruth(feats, tmp_path / "gt.zarr", 1.0, min_laser_depth=2.0)
    g_all, g = (store.open_group(tmp_path / n, "s0.25") for n in ("all.zarr", "gt.zarr"))
    m_all, m, d = (np.asarray(a[:]) for a in (g_all["mask"], g["mask"], g["delta"]))
    expected = m_all.astype(bool)
    expected[(slice(None), *near)] = False
    assert m_all[(slice(None), *near)].all() and np.array_equal(m.astype(bool), expected)
    assert np.all(d[:, ~expected[0]] == 0.0) and np.all(d[expected] == np.float32(0.25))
    laser = H * W - 3 * 6
    assert g.attrs["near_laser_fraction"] == pytest.approx(12 / laser)
    assert g_all.attrs["near_laser_fraction"] == 0.0 and g.attrs["min_laser_depth"] == 2.0
    # a laser surface exactly at the minimum depth stays a target
    _, m2 = delta_gt(np.array([[0.5]]), np.array([[0.5]]), np.ones((1, 1)), np.ones((1, 1)), 0.5)
    assert m2.tolist() == [[1]]


def _camera_ahead_sequence(root: Path, scans: list[np.ndarray]) -> kitti.KittiSequence:
    """A 3-frame 32x16 sequence whose velodyne frame is the camera frame turned (x forward ->
    z, y left -> -x, z up -> -y), f = 16 px, principal point in the image centre."""
    from conftest import write_tiny_sequence
    seq = write_tiny_sequence(root, n=len(scans))
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    P = np.array([[16.0, 0, 16, 0], [0, 16, 8, 0], [0, 0, 1, 0]])
    kitti.write_calib(seq.seq_dir / "calib.txt", kitti.Calib(P={i: P for i in range(4)}, T_cam0_velo=T))
    for i, pts in enumerate(scans):
        kitti.write_velodyne(seq.velodyne_path(i), np.c_[pts, np.ones(len(pts))].astype(np.float32))
    return kitti.KittiSequence(root=root, seq=seq.seq)


def test_nearest_return_in_the_image(tmp_path: Path) -> None:
    scans = [np.array([[5.0, 0, 0],      # on the axis at 5 m
                       [1.5, 0, 0],      # range 1.5 m < min_range: not a return the mesh is fused from
                       [3.0, 100.0, 0],  # far to the left: outside the image
                       [-3.0, 0, 0]]),   # behind the camera
             np.array([[4.0, 0.5, 0.2]]),  # 4 m ahead, inside the image (u = 14, v = 7.2)
             np.array([[10.0, 0, 0]])]
    seq = _camera_ahead_sequence(tmp_path / "ds", scans)
    assert nearest_return(seq, 2.0) == (pytest.approx(4.0), 1)
    assert nearest_return(seq, 1.0) == (pytest.approx(1.5), 0)
    none = _camera_ahead_sequence(tmp_path / "none", [np.array([[-3.0, 0, 0]])] * 3)
    with pytest.raises(kitti.KittiFormatError, match=r"velodyne.*no laser return"):
        nearest_return(none, 2.0)


def test_stage_rule(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """The stage with data.laser_support=nearest_return: the sequence's nearest return 5 m, less
    fusion.voxel_length (0.2 m), puts the laser plane at 4 m out of the mask; without --raw or
    with an unknown rule it fails naming what is missing, leaving nothing behind."""
    import json
    import logging
    from pipeline._stage import run_stage
    caplog.set_level(logging.INFO)
    feats = planes_store(tmp_path / "f.zarr")
    raw = tmp_path / "raw"
    seq = _camera_ahead_sequence(raw / "dataset", [np.array([[5.0, 0, 0]]), np.array([[9.0, 0, 0]])])
    (raw / "meta.json").write_text(json.dumps({"source": "synthetic", "seq": seq.seq}))
    argv = ["--params", "params.yaml", str(feats), str(tmp_path / "gt.zarr")]
    run_stage("groundtruth", stage._paths, stage.main,
              [*argv, "--raw", str(raw), "data.laser_support=nearest_return", "fusion.voxel_length=0.2"])
    g = store.open_group(tmp_path / "gt.zarr", "s0.25")
    assert not np.asarray(g["mask"][:]).any() and g.attrs["min_laser_depth"] == pytest.approx(4.8)
    assert "nearer than 4.80 m left out (nearest return 5.00 m, frame 0" in caplog.text
    caplog.clear()
    for extra, named in ((["data.laser_support=nearest_return"], "needs --raw"),
                         (["--raw", str(raw), "data.laser_support=everything"], "data.laser_support must be one of")):
        with pytest.raises(SystemExit) as exc:
            run_stage("groundtruth", stage._paths, stage.main, [*argv[:3], str(tmp_path / "g2.zarr"), *extra])
        assert exc.value.code == 2 and named in caplog.text
        assert not (tmp_path / "g2.zarr").exists()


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
