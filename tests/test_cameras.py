"""Camera trajectories in KITTI, Open3D and COLMAP formats (meshedup.io.cameras): the same rig
through each writer and reader, Open3D's own reader and writer, COLMAP's half-pixel
convention, named errors, and the in-view check's diagnoses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from meshedup.io import cameras as cm
from meshedup.io import kitti

W, H = 64, 48
K = np.array([[50.0, 0, 31.5], [0, 52.0, 23.0], [0, 0, 1]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rig(tmp: Path, n: int = 4) -> cm.CameraRig:
    """Cameras moving along x, turning slightly, looking along +z at a wall at z = 8."""
    folder = tmp / "images"
    folder.mkdir(parents=True, exist_ok=True)
    poses = []
    for i in range(n):
        T = np.eye(4)
        T[:3, :3] = _rot_y(0.05 * i)
        T[:3, 3] = [0.3 * i, 0.1, -0.2 * i]
        poses.append(T)
        kitti.write_image(folder / kitti.frame_name(i, "png"), np.full((H, W, 3), 100 + i, np.uint8))
    return cm.CameraRig(K, W, H, np.stack(poses), sorted(folder.glob("*.png")))


def _wall(z: float = 8.0) -> np.ndarray:
    xs, ys = np.meshgrid(np.linspace(-6, 8, 60), np.linspace(-4, 4, 40))
    return np.c_[xs.ravel(), ys.ravel(), np.full(xs.size, z)]


def _assert_same_rig(back: cm.CameraRig, rig: cm.CameraRig, atol: float = 1e-12) -> None:
    np.testing.assert_allclose(back.K, rig.K, atol=atol)
    np.testing.assert_allclose(back.poses, rig.poses, atol=atol)
    assert (back.width, back.height) == (rig.width, rig.height) and back.images == rig.images


def test_open3d_round_trip_and_open3d_agrees(tmp_path: Path) -> None:
    import open3d as o3d

    rig = _rig(tmp_path)
    cm.write_open3d(rig, tmp_path / "traj.json")
    _assert_same_rig(cm.read_open3d(tmp_path / "traj.json", tmp_path / "images"), rig)
    # Open3D reads what we write, and we read what Open3D writes
    traj = o3d.io.read_pinhole_camera_trajectory(str(tmp_path / "traj.json"))
    assert len(traj.parameters) == len(rig)
    np.testing.assert_allclose(traj.parameters[2].extrinsic, np.linalg.inv(rig.poses[2]), atol=1e-12)
    np.testing.assert_allclose(traj.parameters[2].intrinsic.intrinsic_matrix, K, atol=1e-12)
    o3d.io.write_pinhole_camera_trajectory(str(tmp_path / "o3d.json"), traj)
    _assert_same_rig(cm.read_open3d(tmp_path / "o3d.json", tmp_path / "images"), rig, atol=1e-9)


def test_colmap_round_trip_and_half_pixel_convention(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    cm.write_colmap(rig, tmp_path / "sparse")
    _assert_same_rig(cm.read_colmap(tmp_path / "sparse", tmp_path / "images"), rig)
    # COLMAP's principal point is 0.5 px from OpenCV's: PINHOLE cx 32.0 is OpenCV's 31.5
    assert "PINHOLE 64 48 50.0 52.0 32.0 23.5" in (tmp_path / "sparse" / "cameras.txt").read_text()
    (tmp_path / "s2").mkdir()
    (tmp_path / "s2" / "cameras.txt").write_text("1 SIMPLE_PINHOLE 64 48 50 32 24\n")
    # world -> camera identity for the image named first, read by name, not by IMAGE_ID
    (tmp_path / "s2" / "images.txt").write_text(
        "7 1 0 0 0 0 0 0 1 000001.png\n\n3 1 0 0 0 1 2 3 1 000000.png\n1.0 2.0 -1\n")
    for name in ("000002.png", "000003.png"):
        (tmp_path / "images" / name).unlink()
    s = cm.read_colmap(tmp_path / "s2", tmp_path / "images")
    np.testing.assert_allclose(s.K, [[50, 0, 31.5], [0, 50, 23.5], [0, 0, 1]])
    np.testing.assert_allclose(s.poses[0][:3, 3], [-1, -2, -3])    # camera centre = -R^T t
    np.testing.assert_allclose(s.poses[1], np.eye(4))
    assert [p.name for p in s.images] == ["000000.png", "000001.png"]


def _json_without(src: Path, dst: Path, i: int, key: str) -> Path:
    doc = json.loads(src.read_text())
    del doc["parameters"][i]["intrinsic"][key]
    dst.write_text(json.dumps(doc))
    return dst


def test_format_errors_name_the_file_and_the_entry(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    cm.write_open3d(rig, tmp_path / "traj.json")
    bad = _json_without(tmp_path / "traj.json", tmp_path / "bad.json", 1, "intrinsic_matrix")
    with pytest.raises(cm.CameraFormatError, match=r"bad\.json: parameters\[1\]\.intrinsic: missing 'intrinsic_matrix'"):
        cm.read_open3d(bad, tmp_path / "images")
    sparse = tmp_path / "sparse"
    cm.write_colmap(rig, sparse)
    cases = {"1 PINHOLE 64 48 50 52 32\n": "PINHOLE needs 4 parameters, got 3",
             "1 OPENCV 64 48 50 52 32 24 0.1 0 0 0\n": "distortion",
             "1 RADIAL 64 48 50 32 24 0.1 0\n": "camera model RADIAL not supported"}
    for text, msg in cases.items():
        (sparse / "cameras.txt").write_text(text)
        with pytest.raises(cm.CameraFormatError, match=msg) as e:
            cm.read_colmap(sparse, tmp_path / "images")
        assert "cameras.txt:1" in str(e.value)
    cm.write_colmap(rig, sparse)
    lines = (sparse / "images.txt").read_text().replace(" 1 000002.png", " 9 000002.png")
    (sparse / "images.txt").write_text(lines)
    with pytest.raises(cm.CameraFormatError, match="camera 9 is not in"):
        cm.read_colmap(sparse, tmp_path / "images")
    (tmp_path / "images" / "000003.png").unlink()
    with pytest.raises(cm.CameraFormatError, match="3 images but 4 cameras"):
        cm.read_open3d(tmp_path / "traj.json", tmp_path / "images")
    with pytest.raises(cm.CameraFormatError, match="needs --trajectory"):
        cm.read_rig("open3d", tmp_path / "images")


def test_the_in_view_check_names_the_likely_mistake(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    wall, rng = _wall(), (0.1, 200.0)
    rec = cm.check_rig(wall, rig, rng)
    assert rec["frames_in_view"] == len(rig) and rec["median_depth_m"] == pytest.approx(8, abs=1.5)
    cases = [
        (cm.CameraRig(K, W, H, np.stack([T @ cm.OPENGL_TO_OPENCV for T in rig.poses]), rig.images), wall, "OpenGL"),
        (rig, wall * 1000.0, "millimetres"),
    ]
    for r, v, name in cases:
        with pytest.raises(cm.CameraFormatError, match="check in-view failed") as e:
            cm.check_rig(v, r, rng)
        assert name in str(e.value)
    # a pose convention swapped on a trajectory that turns (each camera sees the patch 10 m
    # ahead of it): the inverted poses look at nothing, the error names the inversion
    turning = []
    for i in range(1, 5):
        T = np.eye(4)
        T[:3, :3] = _rot_y(0.4 * i)
        T[:3, 3] = [10.0 * i, 0, 3.0 * i]
        turning.append(T)
    patch = np.c_[_wall()[:, :2] * 0.2, np.full(len(_wall()), 10.0), np.ones(len(_wall()))]
    pts = np.concatenate([(T @ patch.T)[:3].T for T in turning])
    cm.check_rig(pts, cm.CameraRig(K, W, H, np.stack(turning), rig.images), rng)
    bad = cm.CameraRig(K, W, H, np.stack([np.linalg.inv(T) for T in turning]), rig.images)
    with pytest.raises(cm.CameraFormatError, match="poses inverted"):
        cm.check_rig(pts, bad, rng)
    with pytest.raises(cm.CameraFormatError, match="no vertex"):
        cm.check_rig(np.zeros((0, 3)), rig, rng)
