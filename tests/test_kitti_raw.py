"""KITTI raw synced drives: oxts -> poses, calibration, named errors, the
conversion to the odometry layout (library, CLI, synthesize stage), and the shared real snippet
read back against its odometry copy."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import pytest

from meshedup.io import kitti

from meshedup.io import kitti_raw
from meshedup.apps.cli import main as cli
from meshedup.core.config import ConfigError, load_params
from meshedup.io.kitti_raw import EARTH_RADIUS, RawFormatError, read_drive
from kitti_raw_fixtures import (P_RECT, SHARED, SHARED_SEQ, VELO_T, oxts_packet, shared_to_raw,
                                write_tiny_drive)
from project_copy import ROOT

PARAMS = ROOT / "params.yaml"
TEN_M_DEG = np.rad2deg(10.0 / EARTH_RADIUS)
"""10 m of arc on the equator, degrees: longitude for 10 m east; latitude for 10 m north
(Mercator: er*ln(tan(pi/4 + phi/2)) = er*(phi + phi^3/6 + ...), 4e-12 m off at 10 m)."""

# Frame 0 at the origin facing east (yaw 0: IMU x = east); frame 1 10 m east, turned left 90°;
# frame 2 10 m north and 2 m up, facing east again.
PACKETS = [oxts_packet(),
           oxts_packet(lon=TEN_M_DEG, yaw=np.pi / 2),
           oxts_packet(lat=TEN_M_DEG, alt=2.0)]


def _drive(tmp_path: Path, packets=PACKETS, **kw) -> Path:
    return write_tiny_drive(tmp_path / "raw", packets, **kw)


# ----------------------------------------------------------------------------- poses
def test_oxts_poses_match_hand_computation(tmp_path):
    """The rig: IMU = velodyne (x fwd, y left, z up); cam0 = velodyne rotated to (x right, y
    down, z fwd) and shifted by v = VELO_T = (0.1, -0.2, 0.3); R_rect_00 = I. Then, by hand:

    - frame 2, moved 10 m north (left of the car) and 2 m up, same heading: the camera moved
      to x = -10 (left), y = -2 (up), z = 0, no rotation;
    - frame 1, moved 10 m east (forward) and turned 90° left: in cam0 the rotation sends cam
      x -> z, y -> y, z -> -x (columns (0,0,1), (0,1,0), (-1,0,0)); the translation is
      C·t + v - M·v = (0, 0, 10) + (0.1, -0.2, 0.3) - (-0.3, -0.2, 0.1) = (0.4, 0, 10.2)
      (the lever arm of a camera mounted away from the IMU swings with the turn).
    """
    d = read_drive(_drive(tmp_path))
    np.testing.assert_allclose(d.poses[0], np.eye(4), atol=1e-12)
    M1 = np.array([[0, 0, -1, 0.4], [0, 1, 0, 0], [1, 0, 0, 10.2], [0, 0, 0, 1.0]])
    M2 = np.array([[1, 0, 0, -10.0], [0, 1, 0, -2.0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    np.testing.assert_allclose(d.poses[1], M1, atol=1e-8)
    np.testing.assert_allclose(d.poses[2], M2, atol=1e-8)


def test_frame_range_is_expressed_in_cam0_of_its_first_frame(tmp_path):
    drive = _drive(tmp_path)
    whole, tail = read_drive(drive), read_drive(drive, first=1, last=2)
    assert (len(tail), tail.first, tail.last) == (2, 1, 2)
    np.testing.assert_allclose(tail.poses[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(tail.poses[1], np.linalg.inv(whole.poses[1]) @ whole.poses[2], atol=1e-8)
    np.testing.assert_allclose(tail.times, [0.0, 0.103505408], atol=1e-12)   # fixture period
    assert tail.image_path(2, 0).name == "0000000001.png"


def test_calibration_composition_by_hand(tmp_path):
    """Tr = R_rect_00 · [R|T]: with R_rect_00 = Rz(90°) = [[0,-1,0],[1,0,0],[0,0,1]] (rows of
    the product: -row1, row0, row2 of R) and T = (0.1, -0.2, 0.3): R_rect·T = (0.2, 0.1, 0.3)."""
    Rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    d = read_drive(_drive(tmp_path, R_rect=Rz90))
    Tr = np.array([[0, 0, 1, 0.2], [0, -1, 0, 0.1], [1, 0, 0, 0.3]])
    np.testing.assert_allclose(d.calib.T_cam0_velo[:3], Tr, atol=1e-12)
    for i in range(4):
        np.testing.assert_array_equal(d.calib.P[i], P_RECT[i])
    # IMU -> cam0 composes the IMU -> velodyne transform too: IMU at velodyne (-1, 0, 0)
    d2 = read_drive(_drive(tmp_path / "b", T_imu=np.array([-1.0, 0, 0])))
    np.testing.assert_allclose(d2.raw_calib.T_cam0_imu[:3, 3], VELO_T + np.array([0, 0, -1.0]), atol=1e-12)


# ----------------------------------------------------------------------------- named errors
def _remove(path: Path) -> None:
    path.unlink()


def _append_line(path: Path) -> None:
    path.write_text(path.read_text() + "2011-09-26 13:10:51.479115776\n")


def _drop_line(path: Path) -> None:
    path.write_text("\n".join(path.read_text().splitlines()[:-1]) + "\n")


def _replace(old: str, new: str):
    def edit(path: Path) -> None:
        path.write_text(path.read_text().replace(old, new))
    return edit


@pytest.mark.parametrize("rel, edit, match", [
    ("oxts/data/0000000001.txt", _remove, r"oxts/data/0000000001\.txt: file not found"),
    ("velodyne_points/timestamps.txt", _drop_line,
     r"velodyne_points/timestamps\.txt: 2 timestamps but 3 files in .*velodyne_points/data"),
    ("image_03/timestamps.txt", _drop_line, r"image_03/timestamps\.txt: 2 timestamps but 3 files"),
    ("oxts/timestamps.txt", _replace("13:10:51", "13:1O:51"), r"oxts/timestamps\.txt:1: not a timestamp"),
    ("oxts/data/0000000002.txt", _replace("0.0 0.0 0.0\n", "\n"), r"0000000002\.txt: 27 oxts values, expected 30"),
    ("../calib_cam_to_cam.txt", _replace("P_rect_02", "P_rect_2"), r"calib_cam_to_cam\.txt: missing calibration key 'P_rect_02'"),
    ("../calib_velo_to_cam.txt", _replace("\nT: ", "\nT: x "), r"calib_velo_to_cam\.txt:3: non-numeric value for T"),
    ("image_02/data/0000000000.png", _remove, r"image_02/data/0000000000\.png: file not found"),
])
def test_bad_drive_is_a_named_error(tmp_path, rel, edit, match):
    drive = _drive(tmp_path)
    edit(drive / rel)
    with pytest.raises(RawFormatError, match=match):
        read_drive(drive)


def test_timestamps_of_a_longer_recording_are_allowed(tmp_path):
    """A published drive may list the timestamps of the whole recording but hold the files of a
    part, with sensors' counts a little apart (drive 0009: 447 image, 443 scan timestamps, 51
    frames): the range is taken from the files."""
    drive = _drive(tmp_path)
    for _ in range(2):
        _append_line(drive / "image_02" / "timestamps.txt")
    _append_line(drive / "velodyne_points" / "timestamps.txt")
    d = read_drive(drive)
    assert (d.first, d.last, len(d)) == (0, 2, 3)


def test_a_step_selects_every_other_frame(tmp_path):
    drive = _drive(tmp_path)
    full, sel = read_drive(drive), read_drive(drive, first=0, last=2, step=2)
    assert list(sel.frames) == [0, 2] and len(sel) == 2
    assert sel.image_path(2, 1) == full.image_path(2, 2)
    np.testing.assert_allclose(sel.poses[1], full.poses[2], atol=1e-12)
    np.testing.assert_allclose(sel.times, full.times[[0, 2]])
    with pytest.raises(RawFormatError, match="step must be >= 1"):
        read_drive(drive, step=0)


def test_errors_are_kitti_format_errors_and_name_the_range(tmp_path):
    drive = _drive(tmp_path)
    assert issubclass(RawFormatError, kitti.KittiFormatError)
    with pytest.raises(RawFormatError, match=r"frame range 1\.\.3 is not inside the drive's 0\.\.2"):
        read_drive(drive, first=1, last=3)
    with pytest.raises(RawFormatError, match="drive folder not found"):
        read_drive(tmp_path / "nope")


# ----------------------------------------------------------------------------- conversion
def test_write_odometry_round_trips_and_links(tmp_path):
    d = read_drive(_drive(tmp_path), first=1)
    seq = kitti_raw.write_odometry(d, tmp_path / "odo", "07")
    assert len(seq) == 2
    for i in range(4):
        np.testing.assert_allclose(seq.calib.P[i], d.calib.P[i], rtol=1e-12)
    np.testing.assert_allclose(seq.calib.T_cam0_velo, d.calib.T_cam0_velo, atol=1e-12)
    np.testing.assert_allclose(seq.poses, d.poses, atol=1e-11)     # %.12e of values <= 10
    np.testing.assert_allclose(seq.times, d.times, rtol=1e-6)      # %.6e
    for i in range(2):
        for cam in (2, 3):
            src, dst = d.image_path(cam, i), seq.image_path(cam, i)
            assert dst.read_bytes() == src.read_bytes()
            assert os.stat(dst).st_ino == os.stat(src).st_ino       # same file system: linked
        assert seq.velodyne_path(i).read_bytes() == d.velodyne_path(i).read_bytes()


def test_cli_converts_refuses_to_clobber_and_leaves_nothing_on_error(tmp_path, capsys):
    drive, out = _drive(tmp_path), tmp_path / "dataset"
    assert cli(["kitti-raw-to-odometry", str(drive), str(out), "--seq", "13", "--first", "1"]) == 0
    seq = kitti.KittiSequence(out, "13").validate()
    assert len(seq) == 2 and "wrote 2 frames" in capsys.readouterr().out
    assert cli(["kitti-raw-to-odometry", str(drive), str(out), "--seq", "13"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert cli(["kitti-raw-to-odometry", str(drive), str(out), "--seq", "13", "--overwrite"]) == 0
    assert len(kitti.KittiSequence(out, "13").validate()) == 3
    (drive / "oxts/data/0000000002.txt").unlink()
    assert cli(["kitti-raw-to-odometry", str(drive), str(out), "--seq", "14"]) == 2
    assert "0000000002.txt: file not found" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["poses", "sequences"]   # no staging left
    assert not (out / "sequences/14").exists() and not (out / "poses/14.txt").exists()


def _synthesize(seq: str, out: Path, overrides: list[str]) -> str:
    from pipeline.synthesize import main

    return main(argparse.Namespace(seq=seq, out=out), load_params(PARAMS, overrides))


def test_synthesize_stage_converts_each_sequence_from_its_entry(tmp_path):
    drive = _drive(tmp_path)
    over = ["data.source=kitti_raw", "data.sequences=[a,b]", "folds=[b]",
            f"data.kitti_raw=[{{drive:'{drive}',first:0,last:0}},{{drive:'{drive}',first:1}}]"]
    for seq, frames in (("a", 1), ("b", 2)):
        _synthesize(seq, tmp_path / "raw" / seq, over)
        meta = json.loads((tmp_path / "raw" / seq / kitti.META_FILE).read_text())
        assert meta["source"] == "kitti_raw" and meta["frames"] == frames
        assert len(kitti.open_raw(tmp_path / "raw" / seq).validate()) == frames
    (drive / "velodyne_points/data/0000000002.bin").unlink()
    with pytest.raises(RawFormatError, match="0000000002.bin: file not found"):
        _synthesize("b", tmp_path / "raw" / "c", over)
    assert not (tmp_path / "raw" / "c").exists()
    assert not list((tmp_path / "raw").glob(".c.tmp-*"))


@pytest.mark.parametrize("override, match", [
    (["data.source=kitti_raw"], r"one data\.kitti_raw entry per training sequence"),
    (["data.source=kitti_raw", "data.sequences=[a]", "folds=[a]",
      "data.kitti_raw=[{drive:/x,first:3,last:2}]"], r"data\.kitti_raw\[0\]: frame range 3\.\.2"),
    (["data.source=kitti_raw", "data.sequences=[a]", "folds=[a]", "data.kitti_raw=[{first:0}]"],
     r"drive"),
])
def test_config_checks_kitti_raw_entries(override, match):
    with pytest.raises(ConfigError, match=match):
        load_params(PARAMS, override)


# ----------------------------------------------------------------------------- the real snippet
@pytest.mark.skipif(not SHARED.is_dir(), reason=f"{SHARED} (the shared real KITTI snippet) not here")
def test_shared_snippet_raw_layout_reads_back_as_its_odometry_copy(tmp_path):
    """source_raw/ + images rebuilt into the raw layout == the odometry copy, within the
    precision its files were printed with (calib, poses %.12e; times %.6e), frames byte-identical.
    Pose translations differ by up to ~3e-9 m: the Mercator coordinates (~5e6 m) carry float64
    rounding of ~1e-9 m, so how a converter orders the operations shows at that level."""
    drive = shared_to_raw(SHARED, tmp_path / "raw")
    odo = kitti.KittiSequence(SHARED / "dataset", SHARED_SEQ).validate()
    d = read_drive(drive)
    assert len(d) == len(odo) == 20
    for i in range(4):
        np.testing.assert_array_equal(d.calib.P[i], odo.calib.P[i])
    np.testing.assert_allclose(d.calib.T_cam0_velo, odo.calib.T_cam0_velo, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.times, odo.times, rtol=1e-6, atol=0)
    np.testing.assert_allclose(d.poses[:, :3, :3], odo.poses[:, :3, :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.poses[:, :3, 3], odo.poses[:, :3, 3], rtol=0, atol=1e-8)
    assert odo.poses[-1][2, 3] > 20                       # 20 frames ≈ 23 m forward: not trivial
    conv = kitti_raw.write_odometry(d, tmp_path / "odo", SHARED_SEQ)
    for i in range(len(d)):
        for cam in (2, 3):
            assert conv.image_path(cam, i).read_bytes() == odo.image_path(cam, i).read_bytes()
        assert conv.velodyne_path(i).read_bytes() == odo.velodyne_path(i).read_bytes()
    np.testing.assert_allclose(conv.poses, d.poses, rtol=0, atol=1e-10)   # printed %.12e
