"""KITTI odometry I/O: round trips, the camera/lidar transforms, and errors naming the file."""

from __future__ import annotations

import numpy as np
import pytest

from meshedup.io import kitti
from meshedup.io.kitti import KittiFormatError, KittiSequence

from conftest import kitti00_calib, write_tiny_sequence


def test_round_trip(tiny_kitti: KittiSequence):
    seq = tiny_kitti.validate(cameras=(0, 1, 2, 3))
    assert len(seq) == 3
    assert seq.image_size == (32, 16)
    assert seq.image(2, 0).shape == (16, 32, 3) and seq.image(0, 0).shape == (16, 32)
    assert seq.velodyne(1).shape == (10, 4) and seq.velodyne(1).dtype == np.float32
    assert np.allclose(seq.poses[2, 2, 3], 2.0)
    back = kitti.read_calib(seq.seq_dir / "calib.txt")
    for i in range(4):
        assert np.array_equal(back.P[i], kitti00_calib().P[i])


def test_file_names_are_kitti_layout(tiny_kitti: KittiSequence):
    sd = tiny_kitti.seq_dir
    assert (sd / "image_2" / "000002.png").is_file()
    assert (sd / "velodyne" / "000000.bin").is_file()
    assert (tiny_kitti.root / "poses" / "00.txt").is_file()
    keys = [line.split(":")[0] for line in (sd / "calib.txt").read_text().splitlines()]
    assert keys == ["P0", "P1", "P2", "P3", "Tr"]
    rows = (tiny_kitti.root / "poses" / "00.txt").read_text().splitlines()
    assert len(rows) == 3 and all(len(r.split()) == 12 for r in rows)


def test_projection_matches_transform_then_intrinsics():
    """P_i [X; 1] == K (T_cam_cam0 X) for any point: the transform is derived exactly."""
    calib = kitti00_calib()
    X = np.random.default_rng(1).uniform([-10, -2, 2], [10, 2, 50], size=(20, 3))
    Xh = np.c_[X, np.ones(len(X))]
    for cam in range(4):
        via_p = (calib.P[cam] @ Xh.T).T
        via_t = (calib.K(cam) @ (calib.T_cam_cam0(cam) @ Xh.T)[:3]).T
        np.testing.assert_allclose(via_p, via_t, rtol=1e-12, atol=1e-9)


def test_kitti00_baseline_and_cam2_offset():
    calib = kitti00_calib()
    assert calib.baseline == pytest.approx(0.5333, abs=1e-3)  # cam2-cam3, colour pair
    assert calib.baseline_grey == pytest.approx(386.1448 / 718.856)
    # cam2 sits ~6 cm from cam0: P2[0,3]/fx along x (plus KITTI's tiny z term)
    assert calib.T_cam2_cam0[0, 3] == pytest.approx(0.0599, abs=1e-3)


def test_cam2_poses_compose_cam0_pose_with_offset(tiny_kitti: KittiSequence):
    T_w_c2 = tiny_kitti.poses_cam(2)
    # the cam2 centre, mapped back to cam0 of that frame, is -t of T_cam2_cam0
    c0 = np.linalg.inv(tiny_kitti.poses[1]) @ T_w_c2[1] @ np.array([0, 0, 0, 1.0])
    t = tiny_kitti.calib.T_cam2_cam0[:3, 3]
    np.testing.assert_allclose(c0[:3], -t, atol=1e-12)
    # velodyne points map to world through Tr then the cam0 pose
    p = np.array([10.0, 0, 0, 1])
    np.testing.assert_allclose(tiny_kitti.poses_velo()[0] @ p, tiny_kitti.calib.T_cam0_velo @ p)


# ----------------------------------------------------------------------------- bad input
def test_missing_file_names_it(tiny_kitti: KittiSequence):
    (tiny_kitti.seq_dir / "times.txt").unlink()
    with pytest.raises(KittiFormatError, match=r"times\.txt: file not found"):
        tiny_kitti.validate()


def test_missing_tr_key(tiny_kitti: KittiSequence):
    path = tiny_kitti.seq_dir / "calib.txt"
    path.write_text("".join(l + "\n" for l in path.read_text().splitlines() if not l.startswith("Tr")))
    with pytest.raises(KittiFormatError, match=r"calib\.txt: missing calibration key 'Tr'"):
        tiny_kitti.validate()


def test_truncated_velodyne(tiny_kitti: KittiSequence):
    path = tiny_kitti.velodyne_path(1)
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(KittiFormatError, match=r"000001\.bin: size \d+ bytes is not a multiple of 16"):
        tiny_kitti.validate()
    with pytest.raises(KittiFormatError, match=r"000001\.bin"):
        tiny_kitti.velodyne(1)


def test_pose_count_differs_from_frames(tiny_kitti: KittiSequence):
    path = tiny_kitti.poses_path
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:2]))
    with pytest.raises(KittiFormatError, match=r"00\.txt: 2 poses but 3 frames"):
        tiny_kitti.validate()


def test_nan_pose(tiny_kitti: KittiSequence):
    path = tiny_kitti.poses_path
    rows = path.read_text().splitlines()
    rows[1] = " ".join(["nan"] + rows[1].split()[1:])
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(KittiFormatError, match=r"00\.txt: pose 1 has NaN"):
        tiny_kitti.validate()


def test_non_rigid_pose(tiny_kitti: KittiSequence):
    path = tiny_kitti.poses_path
    rows = path.read_text().splitlines()
    rows[2] = " ".join(["2.0"] + rows[2].split()[1:])
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(KittiFormatError, match=r"00\.txt: pose 2 is not rigid"):
        tiny_kitti.validate()


def test_image_size_mismatch_between_frames(tmp_path):
    seq = write_tiny_sequence(tmp_path)
    kitti.write_image(seq.image_path(2, 2), np.zeros((16, 30, 3), np.uint8))
    with pytest.raises(KittiFormatError, match=r"image_2/000002\.png: image size \(30, 16\) differs"):
        seq.validate()


def test_image_size_mismatch_between_cameras(tmp_path):
    seq = write_tiny_sequence(tmp_path)
    kitti.write_image(seq.image_path(3, 0), np.zeros((16, 31, 3), np.uint8))
    with pytest.raises(KittiFormatError, match=r"image_3/000000\.png: image size \(31, 16\) differs"):
        seq.validate()


def test_missing_image(tiny_kitti: KittiSequence):
    tiny_kitti.image_path(3, 1).unlink()
    with pytest.raises(KittiFormatError, match=r"image_3: 2 images but 3 frames"):
        tiny_kitti.validate()


def test_calib_with_wrong_count(tiny_kitti: KittiSequence):
    path = tiny_kitti.seq_dir / "calib.txt"
    path.write_text(path.read_text().replace("P2: ", "P2: 1.0 ", 1))
    with pytest.raises(KittiFormatError, match=r"calib\.txt:3: P2 has 13 numbers"):
        tiny_kitti.validate()


def test_open_raw_for_kitti_source(tiny_kitti: KittiSequence, tmp_path):
    raw = tmp_path / "raw00"
    raw.mkdir()
    (raw / "meta.json").write_text(
        f'{{"source": "kitti", "root": "{tiny_kitti.root}", "seq": "00"}}')
    seq = kitti.open_raw(raw)
    assert seq.root == tiny_kitti.root and len(seq.validate()) == 3
    with pytest.raises(KittiFormatError, match="meta.json: file not found"):
        kitti.open_raw(tmp_path / "elsewhere")
