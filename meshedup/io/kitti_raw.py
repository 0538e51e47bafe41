"""KITTI raw synced drives: reader, and conversion to the odometry layout of :mod:`meshedup.io.kitti`.

Layout (the KITTI raw data development kit)::

    <date>/calib_cam_to_cam.txt      P_rect_00..03 (3x4), R_rect_00 (3x3), ...
    <date>/calib_velo_to_cam.txt     R (3x3), T (3): velodyne -> unrectified cam0
    <date>/calib_imu_to_velo.txt     R (3x3), T (3): IMU -> velodyne
    <date>/<date>_drive_XXXX_sync/image_02/data/0000000000.png  + image_02/timestamps.txt
    <date>/<date>_drive_XXXX_sync/image_03/data/...png          + image_03/timestamps.txt
    <date>/<date>_drive_XXXX_sync/velodyne_points/data/...bin   + velodyne_points/timestamps.txt
    <date>/<date>_drive_XXXX_sync/oxts/data/...txt              + oxts/timestamps.txt

A drive and an inclusive frame range ``first..last`` become exactly what the odometry reader
expects (``../shared`` snippet README: how its odometry copy was made):

- ``P0..P3`` = ``P_rect_00..03``; ``Tr`` = ``R_rect_00 · [R|T]_velo→cam`` (velodyne -> rectified
  cam0, 3x4).
- times = image_02 timestamps minus that of frame ``first``, seconds.
- poses (cam0 -> world, world = cam0 of frame ``first``) from the oxts packets by the raw
  devkit's conversion (``convertOxtsToPose``; pykitti's ``load_oxts_packets_and_poses``): Mercator
  position with ``scale = cos(lat_first)``, ``R = Rz(yaw) Ry(pitch) Rx(roll)``, the first position
  subtracted, then ``pose_k = T_cam0_imu · inv(T_w_imu_first) · T_w_imu_k · inv(T_cam0_imu)`` with
  ``T_cam0_imu = R_rect_00 · T_velo_cam · T_imu_velo``.

Only the colour cameras (image_02/03) and the velodyne are converted: the pipeline uses no
other sensor. Every reader raises :class:`RawFormatError` (a :class:`KittiFormatError`) naming
the file and what is wrong with it.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from meshedup.core.exact import affine_inverse, mm
from meshedup.io import kitti
from meshedup.io.kitti import Calib, KittiFormatError, link_or_copy  # noqa: F401 (tests use it from here)

RAW_CAMERAS = {2: "image_02", 3: "image_03"}
"""Raw folder of each odometry colour camera (odometry ``image_2`` = raw ``image_02``)."""
VELODYNE = "velodyne_points"
OXTS = "oxts"
SENSORS = (*RAW_CAMERAS.values(), VELODYNE, OXTS)
"""Folders of a synced drive the conversion reads; each holds ``data/`` and ``timestamps.txt``."""
EXTENSIONS = {"image_02": "png", "image_03": "png", VELODYNE: "bin", OXTS: "txt"}
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt")

EARTH_RADIUS = 6378137.0
"""Earth radius of the devkit's Mercator projection (WGS84 equatorial), metres."""
OXTS_VALUES = 30
"""Numbers per oxts packet (the devkit's dataformat.txt); lat, lon, alt, roll, pitch, yaw first."""


class RawFormatError(KittiFormatError):
    """A KITTI raw file that is missing or malformed; the message names the file."""


def raw_frame_name(i: int, ext: str) -> str:
    """KITTI raw frame file name: ten zero-padded digits (``0000000042.png``)."""
    return f"{i:010d}.{ext}"


def _need(path: Path) -> Path:
    if not path.is_file():
        raise RawFormatError(f"{path}: file not found")
    return path


# ----------------------------------------------------------------------------- calibration
def read_calib_file(path: Path, keys: dict[str, int]) -> dict[str, np.ndarray]:
    """Read the ``KEY: numbers`` lines of a raw calibration file for ``keys`` (name -> count).

    Lines of other keys are skipped whatever they hold (``calib_time`` is a date)."""
    path = _need(Path(path))
    found: dict[str, np.ndarray] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        key, sep, rest = line.partition(":")
        key = key.strip()
        if key not in keys:
            continue
        try:
            vals = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError as exc:
            raise RawFormatError(f"{path}:{n}: non-numeric value for {key}") from exc
        if vals.size != keys[key]:
            raise RawFormatError(f"{path}:{n}: {key} has {vals.size} numbers, expected {keys[key]}")
        if not np.all(np.isfinite(vals)):
            raise RawFormatError(f"{path}:{n}: {key} has non-finite values")
        found[key] = vals
    for key in keys:
        if key not in found:
            raise RawFormatError(f"{path}: missing calibration key '{key}'")
    return found


def _rigid(R: np.ndarray, T: np.ndarray, what: str) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R.reshape(3, 3)
    M[:3, 3] = T
    try:
        kitti.check_rigid(M, what)
    except KittiFormatError as exc:
        raise RawFormatError(str(exc)) from exc
    return M


@dataclass(frozen=True)
class RawCalib:
    """The raw calibration of one recording day, as the conversion uses it."""

    P_rect: dict[int, np.ndarray]
    """3x4 rectified projection of camera 0..3 (``P_rect_0i``)."""
    R_rect_00: np.ndarray
    """4x4 rectifying rotation of cam0 (``R_rect_00`` padded)."""
    T_cam0unrect_velo: np.ndarray
    """4x4 velodyne -> unrectified cam0 (``calib_velo_to_cam.txt``)."""
    T_velo_imu: np.ndarray
    """4x4 IMU -> velodyne (``calib_imu_to_velo.txt``)."""

    @property
    def T_cam0_velo(self) -> np.ndarray:
        """Velodyne -> rectified cam0: the odometry ``Tr`` (``R_rect_00 · [R|T]``)."""
        return mm(self.R_rect_00, self.T_cam0unrect_velo)

    @property
    def T_cam0_imu(self) -> np.ndarray:
        """IMU -> rectified cam0: ``R_rect_00 · T_velo_cam · T_imu_velo``."""
        return mm(self.T_cam0_velo, self.T_velo_imu)

    def odometry(self) -> Calib:
        """The odometry ``calib.txt`` content: P0..P3 = P_rect_00..03, Tr = T_cam0_velo."""
        return Calib(P={i: self.P_rect[i].copy() for i in range(4)}, T_cam0_velo=self.T_cam0_velo)


def read_raw_calib(calib_dir: Path) -> RawCalib:
    """Read the three calibration files of a recording day (``<date>/calib_*.txt``)."""
    calib_dir = Path(calib_dir)
    cam = read_calib_file(calib_dir / CALIB_FILES[0],
                          {**{f"P_rect_0{i}": 12 for i in range(4)}, "R_rect_00": 9})
    velo = read_calib_file(calib_dir / CALIB_FILES[1], {"R": 9, "T": 3})
    imu = read_calib_file(calib_dir / CALIB_FILES[2], {"R": 9, "T": 3})
    R_rect = _rigid(cam["R_rect_00"], np.zeros(3), f"{calib_dir / CALIB_FILES[0]}: R_rect_00")
    return RawCalib(
        P_rect={i: cam[f"P_rect_0{i}"].reshape(3, 4) for i in range(4)},
        R_rect_00=R_rect,
        T_cam0unrect_velo=_rigid(velo["R"], velo["T"], str(calib_dir / CALIB_FILES[1])),
        T_velo_imu=_rigid(imu["R"], imu["T"], str(calib_dir / CALIB_FILES[2])),
    )


# ----------------------------------------------------------------------------- timestamps, oxts
def read_timestamps(path: Path) -> np.ndarray:
    """Read a raw ``timestamps.txt`` (``YYYY-MM-DD HH:MM:SS.fffffffff`` per line) as datetime64[ns]."""
    path = _need(Path(path))
    stamps = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            stamps.append(np.datetime64(line.strip().replace(" ", "T", 1), "ns"))
        except ValueError as exc:
            raise RawFormatError(f"{path}:{n}: not a timestamp 'YYYY-MM-DD HH:MM:SS.f': {line[:40]!r}") from exc
    if not stamps:
        raise RawFormatError(f"{path}: no timestamps")
    return np.array(stamps, dtype="datetime64[ns]")


def read_oxts(path: Path) -> np.ndarray:
    """Read one oxts packet: ``OXTS_VALUES`` numbers (lat, lon, alt, roll, pitch, yaw, ...)."""
    path = _need(Path(path))
    try:
        vals = np.array([float(v) for v in path.read_text().split()], dtype=np.float64)
    except ValueError as exc:
        raise RawFormatError(f"{path}: non-numeric oxts value") from exc
    if vals.size != OXTS_VALUES:
        raise RawFormatError(f"{path}: {vals.size} oxts values, expected {OXTS_VALUES}")
    if not np.all(np.isfinite(vals[:6])):
        raise RawFormatError(f"{path}: non-finite position or orientation")
    return vals


def _rot(axis: int, a: float) -> np.ndarray:
    """Rotation by ``a`` radians about x (0), y (1) or z (2): the devkit's rotx/roty/rotz."""
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def oxts_to_T_w_imu(packets: np.ndarray) -> np.ndarray:
    """(N, 4, 4) IMU -> world of oxts ``packets`` (N, 30): the devkit's ``convertOxtsToPose``.

    Mercator position at ``scale = cos(lat_0)`` (packet 0), ``R = Rz(yaw) Ry(pitch) Rx(roll)``,
    packet 0's position subtracted (pykitti), so the numbers stay small.

    The same bits on every CPU: cos, sin, tan and log come from the C library one value at a
    time (``math``; numpy sends float64 ``tan`` and ``log`` to other code on AVX-512 CPUs, and
    one ulp of the Mercator ``y``, about 5.7e6 m, is 1e-9 m of a pose), the products from
    :func:`meshedup.core.exact.mm` (not BLAS, whose kernel depends on the CPU)."""
    packets = np.asarray(packets, dtype=np.float64).reshape(-1, OXTS_VALUES)
    lat, lon, alt = packets[:, 0], packets[:, 1], packets[:, 2]
    scale = math.cos(np.deg2rad(lat[0]))
    merc = np.array([math.log(math.tan(x)) for x in np.deg2rad(90.0 + lat) / 2.0], dtype=np.float64)
    t = np.stack([scale * np.deg2rad(lon) * EARTH_RADIUS, scale * EARTH_RADIUS * merc, alt], axis=1)
    T = np.tile(np.eye(4), (len(packets), 1, 1))
    for k, (roll, pitch, yaw) in enumerate(packets[:, 3:6]):
        T[k, :3, :3] = mm(mm(_rot(2, yaw), _rot(1, pitch)), _rot(0, roll))
    T[:, :3, 3] = t - t[0]
    return T


def poses_from_oxts(packets: np.ndarray, T_cam0_imu: np.ndarray) -> np.ndarray:
    """(N, 4, 4) cam0 -> world, world = cam0 of packet 0:
    ``T_cam0_imu · inv(T_w_imu_0) · T_w_imu_k · inv(T_cam0_imu)`` (affine inverses and products
    of :mod:`meshedup.core.exact`: the same bits on every CPU)."""
    T_w_imu = oxts_to_T_w_imu(packets)
    return mm(mm(mm(T_cam0_imu, affine_inverse(T_w_imu[0])), T_w_imu), affine_inverse(T_cam0_imu))


# ----------------------------------------------------------------------------- a drive
@dataclass(frozen=True)
class RawDrive:
    """Frames ``first..last`` (inclusive, raw numbering) of a synced drive, read and checked."""

    drive_dir: Path
    calib_dir: Path
    first: int
    last: int
    raw_calib: RawCalib
    times: np.ndarray
    """(N,) seconds since frame ``first`` (image_02 timestamps)."""
    poses: np.ndarray
    """(N, 4, 4) cam0 -> world, world = cam0 of frame ``first``."""
    step: int = 1
    """Every ``step``-th raw frame of ``first..last``."""

    @property
    def frames(self) -> range:
        """Raw frame numbers of the selection."""
        return range(self.first, self.last + 1, self.step)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def calib(self) -> Calib:
        return self.raw_calib.odometry()

    def path(self, sensor: str, i: int) -> Path:
        """File of frame ``i`` of the selection (0-based: raw frame ``first + i * step``) of ``sensor``."""
        return self.drive_dir / sensor / "data" / raw_frame_name(self.frames[i], EXTENSIONS[sensor])

    def image_path(self, cam: int, i: int) -> Path:
        return self.path(RAW_CAMERAS[cam], i)

    def velodyne_path(self, i: int) -> Path:
        return self.path(VELODYNE, i)


def read_drive(drive_dir: Path, calib_dir: Optional[Path] = None, first: int = 0,
               last: Optional[int] = None, step: int = 1) -> RawDrive:
    """Read and check every ``step``-th frame of ``first..last`` (inclusive; ``last=None``: to
    the end) of a drive.

    ``calib_dir`` holds the ``calib_*.txt`` files (default: the drive folder's parent, the
    KITTI layout). Checks: every sensor's ``timestamps.txt`` reaches the last frame, and none has
    more files in its ``data/`` than timestamps (fewer is allowed: a published drive may carry
    the timestamps of the whole recording but the files of a part, and its sensors' counts may
    differ a little, as drive 0009's do: 447 image and 443 scan timestamps for 51 frames); every
    file of the selection exists; the range lies inside the drive; oxts packets and calibration
    parse. Errors name the file.
    """
    drive_dir = Path(drive_dir).expanduser().resolve()
    if not drive_dir.is_dir():
        raise RawFormatError(f"{drive_dir}: drive folder not found")
    calib_dir = Path(calib_dir).expanduser().resolve() if calib_dir else drive_dir.parent
    raw_calib = read_raw_calib(calib_dir)
    stamps = {}
    for sensor in SENSORS:
        ts_path = drive_dir / sensor / "timestamps.txt"
        stamps[sensor] = read_timestamps(ts_path)
        data = drive_dir / sensor / "data"
        if not data.is_dir():
            raise RawFormatError(f"{data}: folder not found")
    n = len(stamps[SENSORS[0]])
    if last is None:  # to the last frame that has files (not the last timestamp)
        last = len(list((drive_dir / SENSORS[0] / "data").glob(f"*.{EXTENSIONS[SENSORS[0]]}"))) - 1
    last, first, step = int(last), int(first), int(step)
    if step < 1:
        raise RawFormatError(f"{drive_dir}: frame step must be >= 1, got {step}")
    if not 0 <= first <= last < n:
        raise RawFormatError(f"{drive_dir}: frame range {first}..{last} is not inside the drive's "
                             f"0..{n - 1} ({drive_dir / SENSORS[0] / 'timestamps.txt'})")
    frames = range(first, last + 1, step)
    for sensor in SENSORS:                       # every file of the selection, named if missing
        for i in frames:
            _need(drive_dir / sensor / "data" / raw_frame_name(i, EXTENSIONS[sensor]))
    for sensor in SENSORS:                       # drive-level consistency of the sync
        ts_path = drive_dir / sensor / "timestamps.txt"
        count = len(list((drive_dir / sensor / "data").glob(f"*.{EXTENSIONS[sensor]}")))
        if len(stamps[sensor]) < count:
            raise RawFormatError(f"{ts_path}: {len(stamps[sensor])} timestamps but {count} files in "
                                 f"{drive_dir / sensor / 'data'}")
        if len(stamps[sensor]) <= last:
            raise RawFormatError(f"{ts_path}: {len(stamps[sensor])} timestamps do not reach frame "
                                 f"{last} (the drive's {drive_dir / SENSORS[0] / 'timestamps.txt'} has {n})")
    cam_stamps = stamps[SENSORS[0]][first:last + 1:step]
    times = (cam_stamps - cam_stamps[0]) / np.timedelta64(1, "ns") * 1e-9
    packets = np.stack([read_oxts(drive_dir / OXTS / "data" / raw_frame_name(i, EXTENSIONS[OXTS]))
                        for i in frames])
    poses = poses_from_oxts(packets, raw_calib.T_cam0_imu)
    try:
        kitti.check_rigid(poses, f"{drive_dir / OXTS / 'data'}: poses from oxts")
    except KittiFormatError as exc:
        raise RawFormatError(str(exc)) from exc
    return RawDrive(drive_dir=drive_dir, calib_dir=calib_dir, first=first, last=last,
                    raw_calib=raw_calib, times=times.astype(np.float64), poses=poses, step=step)


# ----------------------------------------------------------------------------- conversion


def write_odometry(drive: RawDrive, root: Path, seq: str) -> kitti.KittiSequence:
    """Write ``drive`` as odometry sequence ``seq`` under ``root`` (``sequences/<seq>/`` and
    ``poses/<seq>.txt``): calib, times and poses computed, images and scans linked (or copied)
    byte for byte. ``root`` should be a fresh (temporary) folder; the caller publishes it.
    Returns the sequence, validated."""
    root = Path(root)
    sd = root / "sequences" / seq
    for cam in RAW_CAMERAS:
        (sd / kitti.CAMERAS[cam]).mkdir(parents=True, exist_ok=True)
    (sd / "velodyne").mkdir(parents=True, exist_ok=True)
    (root / "poses").mkdir(parents=True, exist_ok=True)
    kitti.write_calib(sd / "calib.txt", drive.calib)
    kitti.write_times(sd / "times.txt", drive.times)
    kitti.write_poses(root / "poses" / f"{seq}.txt", drive.poses)
    for i in range(len(drive)):
        for cam in RAW_CAMERAS:
            link_or_copy(drive.image_path(cam, i), sd / kitti.CAMERAS[cam] / kitti.frame_name(i, "png"))
        link_or_copy(drive.velodyne_path(i), sd / "velodyne" / kitti.frame_name(i, "bin"))
    return kitti.KittiSequence(root=root, seq=seq).validate(cameras=tuple(RAW_CAMERAS))


def write_raw_dir(drive: RawDrive, out: Path, seq: str) -> None:
    """Write ``drive`` as the pipeline's raw folder of sequence ``seq``: the odometry layout
    under ``out/dataset`` and ``out/meta.json`` naming the drive and range. ``out`` should be a
    fresh (temporary) folder; the caller publishes it."""
    from meshedup.core.store import write_json

    write_odometry(drive, Path(out) / "dataset", seq)
    write_json(Path(out) / kitti.META_FILE, {
        "source": "kitti_raw", "seq": seq, "drive": str(drive.drive_dir),
        "calib_dir": str(drive.calib_dir), "first": drive.first, "last": drive.last,
        "step": drive.step, "frames": len(drive)})


def convert(drive_dir: Path, out_root: Path, seq: str, calib_dir: Optional[Path] = None,
            first: int = 0, last: Optional[int] = None, overwrite: bool = False) -> kitti.KittiSequence:
    """``meshedup kitti-raw-to-odometry``: write a drive's range into the odometry tree
    ``out_root`` (which may hold other sequences) as ``seq``.

    Everything is written into a temporary folder inside ``out_root`` first and published by
    two renames (the sequence folder, then its poses file), so a failed conversion leaves
    nothing behind. An existing sequence of that name is an error unless ``overwrite``."""
    from meshedup.core.store import atomic_dir

    drive = read_drive(drive_dir, calib_dir, first, last)
    out_root = Path(out_root).expanduser().resolve()
    seq_dir, poses = out_root / "sequences" / seq, out_root / "poses" / f"{seq}.txt"
    for p in (seq_dir, poses):
        if p.exists() and not overwrite:
            raise RawFormatError(f"{p}: already exists (choose another sequence name, or --overwrite)")
    staging = out_root / f".kitti-raw-{seq}"
    with atomic_dir(staging) as tmp:
        write_odometry(drive, tmp, seq)
        for p in (seq_dir, poses):
            p.parent.mkdir(parents=True, exist_ok=True)
            if p.is_dir():
                shutil.rmtree(p)
        os.replace(tmp / "sequences" / seq, seq_dir)
        os.replace(tmp / "poses" / f"{seq}.txt", poses)
    shutil.rmtree(staging)
    return kitti.KittiSequence(root=out_root, seq=seq)
