"""KITTI raw drives for the tests: the shared real snippet rebuilt into the raw layout, and tiny
hand-made drives whose poses and calibration can be checked by hand.

Also a command: ``python tests/kitti_raw_fixtures.py SHARED DEST`` rebuilds the shared snippet
(``/work/shared/kitti-raw-0013``: an odometry copy plus ``source_raw/``) into the raw layout
under ``DEST`` and prints the drive folder (README, "Running on a KITTI raw drive").
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from meshedup.io import kitti
from meshedup.io.kitti_raw import (EXTENSIONS, OXTS, RAW_CAMERAS, SENSORS, VELODYNE, link_or_copy,
                                raw_frame_name)

DATE = "2011_09_26"
DRIVE = f"{DATE}_drive_0013_sync"
SHARED = Path("/work/shared/kitti-raw-0013")
SHARED_SEQ = "13"


def shared_to_raw(shared: Path, dest: Path) -> Path:
    """Rebuild the shared snippet into ``dest/<date>/<drive>`` (raw layout); returns the drive.

    Calib files and oxts packets are ``source_raw/``'s; images and scans are the odometry
    copy's (byte-identical to the raw ones, its README), linked or copied. The snippet's
    timestamp files list the whole drive (144 frames) while it keeps frames 0..N-1: each
    sensor's ``timestamps.txt`` keeps its first N lines, as a raw drive of N frames has."""
    shared, dest = Path(shared), Path(dest)
    src = shared / "source_raw"
    seq = kitti.KittiSequence(shared / "dataset", SHARED_SEQ)
    n = len(sorted((seq.seq_dir / "image_2").glob("*.png")))
    day = dest / DATE
    drive = day / DRIVE
    day.mkdir(parents=True, exist_ok=True)
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        (day / name).write_bytes((src / name).read_bytes())
    for sensor in SENSORS:
        (drive / sensor / "data").mkdir(parents=True, exist_ok=True)
        lines = (src / f"{sensor}_timestamps.txt").read_text().splitlines()[:n]
        (drive / sensor / "timestamps.txt").write_text("\n".join(lines) + "\n")
    for i in range(n):
        for cam, folder in RAW_CAMERAS.items():
            link_or_copy(seq.image_path(cam, i), drive / folder / "data" / raw_frame_name(i, "png"))
        link_or_copy(seq.velodyne_path(i), drive / VELODYNE / "data" / raw_frame_name(i, "bin"))
        link_or_copy(src / "oxts_data" / raw_frame_name(i, "txt"),
                     drive / OXTS / "data" / raw_frame_name(i, "txt"))
    return drive


# ----------------------------------------------------------------------------- tiny drives
# A hand-checkable rig: velodyne and IMU coincide (x forward, y left, z up), cam0 is the
# velodyne rotated to (x right, y down, z forward) and shifted by VELO_T; R_rect_00 = identity.
R_VELO_CAM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
VELO_T = np.array([0.1, -0.2, 0.3])
P_RECT = {i: np.array([[100.0, 0, 16, -100.0 * b], [0, 100.0, 8, 0], [0, 0, 1, 0]])
          for i, b in enumerate((0.0, 0.5, -0.06, 0.48))}


def _line(key: str, values: Sequence[float]) -> str:
    return f"{key}: " + " ".join(f"{v:.12e}" for v in np.ravel(values))


def write_calib_files(day: Path, R_rect: np.ndarray = np.eye(3), R_velo: np.ndarray = R_VELO_CAM,
                      T_velo: np.ndarray = VELO_T, R_imu: np.ndarray = np.eye(3),
                      T_imu: np.ndarray = np.zeros(3)) -> None:
    """The three ``calib_*.txt`` of a recording day (with the non-numeric lines KITTI's have)."""
    day.mkdir(parents=True, exist_ok=True)
    cam = ["calib_time: 09-Jan-2012 13:57:47", _line("corner_dist", [0.0995])]
    for i in range(4):
        cam += [_line(f"S_0{i}", [1392, 512]), _line(f"R_rect_0{i}", R_rect if i == 0 else np.eye(3)),
                _line(f"P_rect_0{i}", P_RECT[i])]
    (day / "calib_cam_to_cam.txt").write_text("\n".join(cam) + "\n")
    (day / "calib_velo_to_cam.txt").write_text("\n".join(
        ["calib_time: 15-Mar-2012 11:37:16", _line("R", R_velo), _line("T", T_velo),
         _line("delta_f", [0, 0]), _line("delta_c", [0, 0])]) + "\n")
    (day / "calib_imu_to_velo.txt").write_text("\n".join(
        ["calib_time: 25-May-2012 16:47:16", _line("R", R_imu), _line("T", T_imu)]) + "\n")


def oxts_packet(lat: float = 0.0, lon: float = 0.0, alt: float = 0.0, roll: float = 0.0,
                pitch: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """A 30-value oxts packet with the given position (deg, deg, m) and orientation (rad)."""
    p = np.zeros(30)
    p[:6] = lat, lon, alt, roll, pitch, yaw
    return p


def write_tiny_drive(dest: Path, packets: Sequence[np.ndarray], size: tuple[int, int] = (32, 16),
                     start: str = "2011-09-26 13:10:51.168593664", period_ns: int = 103505408,
                     **calib: np.ndarray) -> Path:
    """A raw drive ``dest/<date>/<drive>`` with one frame per oxts packet: noise images, 10-point
    scans, timestamps ``period_ns`` apart. Returns the drive folder."""
    rng = np.random.default_rng(0)
    day = Path(dest) / DATE
    write_calib_files(day, **calib)
    drive = day / DRIVE
    t0 = np.datetime64(start.replace(" ", "T"), "ns")
    stamps = [str(t0 + np.timedelta64(k * period_ns, "ns")).replace("T", " ") for k in range(len(packets))]
    w, h = size
    for sensor in SENSORS:
        (drive / sensor / "data").mkdir(parents=True, exist_ok=True)
        (drive / sensor / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    for i, packet in enumerate(packets):
        for folder in RAW_CAMERAS.values():
            kitti.write_image(drive / folder / "data" / raw_frame_name(i, EXTENSIONS[folder]),
                              rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
        kitti.write_velodyne(drive / VELODYNE / "data" / raw_frame_name(i, "bin"),
                             rng.normal(size=(10, 4)).astype(np.float32))
        (drive / OXTS / "data" / raw_frame_name(i, "txt")).write_text(
            " ".join(repr(float(v)) for v in packet) + "\n")
    return drive


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit("usage: python tests/kitti_raw_fixtures.py SHARED_SNIPPET DEST")
    print(shared_to_raw(Path(sys.argv[1]), Path(sys.argv[2])))
