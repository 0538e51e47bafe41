"""Shared fixtures: a tiny KITTI-layout sequence written with the project's own writers."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from meshedup.io import kitti

# KITTI odometry sequence 00 calibration (calib.txt), as published with the dataset.
KITTI00 = {
    "P0": [718.856, 0, 607.1928, 0, 0, 718.856, 185.2157, 0, 0, 0, 1, 0],
    "P1": [718.856, 0, 607.1928, -386.1448, 0, 718.856, 185.2157, 0, 0, 0, 1, 0],
    "P2": [718.856, 0, 607.1928, 45.38225, 0, 718.856, 185.2157, -0.1130887, 0, 0, 1, 0.003779761],
    "P3": [718.856, 0, 607.1928, -337.2877, 0, 718.856, 185.2157, 2.369057, 0, 0, 1, 0.004915215],
    "Tr": [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
           -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
           9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01],
}


def kitti00_calib() -> kitti.Calib:
    T = np.eye(4)
    T[:3] = np.reshape(KITTI00["Tr"], (3, 4))
    return kitti.Calib(P={i: np.reshape(KITTI00[f"P{i}"], (3, 4)).astype(float) for i in range(4)},
                       T_cam0_velo=T)


def write_tiny_sequence(root: Path, seq: str = "00", n: int = 3, size: tuple[int, int] = (32, 16),
                        cameras: tuple[int, ...] = (0, 1, 2, 3)) -> kitti.KittiSequence:
    """A KITTI-layout sequence with ``n`` frames of noise images and 10-point scans."""
    rng = np.random.default_rng(0)
    sd = root / "sequences" / seq
    for cam in cameras:
        (sd / kitti.CAMERAS[cam]).mkdir(parents=True, exist_ok=True)
    (sd / "velodyne").mkdir(parents=True, exist_ok=True)
    (root / "poses").mkdir(parents=True, exist_ok=True)
    kitti.write_calib(sd / "calib.txt", kitti00_calib())
    kitti.write_times(sd / "times.txt", np.arange(n) * 0.1)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n, dtype=float)
    kitti.write_poses(root / "poses" / f"{seq}.txt", poses)
    w, h = size
    for i in range(n):
        for cam in cameras:
            shape = (h, w) if cam < 2 else (h, w, 3)
            kitti.write_image(sd / kitti.CAMERAS[cam] / kitti.frame_name(i, "png"),
                              rng.integers(0, 255, shape, dtype=np.uint8))
        kitti.write_velodyne(sd / "velodyne" / kitti.frame_name(i, "bin"),
                             rng.normal(size=(10, 4)).astype(np.float32))
    return kitti.KittiSequence(root=root, seq=seq)


@pytest.fixture
def tiny_kitti(tmp_path: Path) -> kitti.KittiSequence:
    return write_tiny_sequence(tmp_path / "dataset")


@pytest.fixture(autouse=True, scope="session")
def _quiet_progress() -> None:
    os.environ.setdefault("CI", "1")  # progress bars off in tests
