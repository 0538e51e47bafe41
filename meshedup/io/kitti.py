"""KITTI odometry layout: reader and writer.

Layout (one root, as in the KITTI odometry development kit and pykitti)::

    <root>/sequences/<seq>/calib.txt      P0..P3 (3x4 rectified projections), Tr (velo -> cam0)
    <root>/sequences/<seq>/times.txt      one timestamp (s) per frame
    <root>/sequences/<seq>/image_{0,1,2,3}/NNNNNN.png   grey left/right, colour left/right
    <root>/sequences/<seq>/velodyne/NNNNNN.bin          float32 (x, y, z, reflectance) rows
    <root>/poses/<seq>.txt                 cam0 -> world, 12 numbers (3x4 row-major) per row

Conventions (README, "Conventions"): world = cam0 frame of the first pose; all transforms
are 4x4 and named ``T_<to>_<from>`` (``T_cam0_velo`` maps velodyne points to cam0). Every
camera/lidar transform is derived here, once.

Every reader raises :class:`KittiFormatError` naming the file and what is wrong with it.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Iterable

import numpy as np

from meshedup.core.errors import InputError

CAMERAS = ("image_0", "image_1", "image_2", "image_3")
CALIB_KEYS = ("P0", "P1", "P2", "P3", "Tr")


class KittiFormatError(InputError):
    """A KITTI file that is missing or malformed; the message names the file."""


def frame_name(i: int, ext: str) -> str:
    """KITTI frame file name: six zero-padded digits (``000042.png``)."""
    return f"{i:06d}.{ext}"


def _need(path: Path) -> Path:
    if not path.is_file():
        raise KittiFormatError(f"{path}: file not found")
    return path


def _fmt(values: Iterable[float]) -> str:
    return " ".join(f"{v:.12e}" for v in values)


# ----------------------------------------------------------------------------- calibration
@dataclass(frozen=True)
class Calib:
    """Rectified projections ``P[cam]`` (3x4, cam = 0..3) and ``T_cam0_velo`` (4x4)."""

    P: dict[int, np.ndarray]
    T_cam0_velo: np.ndarray

    def K(self, cam: int) -> np.ndarray:
        """3x3 intrinsics of camera ``cam`` (rectified, shared focal length)."""
        return self.P[cam][:, :3].copy()

    def T_cam_cam0(self, cam: int) -> np.ndarray:
        """4x4 transform from cam0 to camera ``cam``: t = K^-1 P[:, 3] (exact for any P)."""
        T = np.eye(4)
        T[:3, 3] = np.linalg.solve(self.K(cam), self.P[cam][:, 3])
        return T

    @property
    def T_cam2_cam0(self) -> np.ndarray:
        return self.T_cam_cam0(2)

    @property
    def baseline(self) -> float:
        """Colour stereo baseline |x(cam2) - x(cam3)| in metres."""
        return float(abs(self.T_cam_cam0(2)[0, 3] - self.T_cam_cam0(3)[0, 3]))

    @property
    def baseline_grey(self) -> float:
        """Grey stereo baseline |x(cam0) - x(cam1)| in metres."""
        return float(abs(self.T_cam_cam0(1)[0, 3]))


def read_calib(path: Path) -> Calib:
    """Read ``calib.txt`` (lines ``KEY: 12 numbers``; P0..P3 and Tr required)."""
    path = _need(Path(path))
    rows: dict[str, np.ndarray] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise KittiFormatError(f"{path}:{n}: expected 'KEY: values', got {line[:40]!r}")
        try:
            vals = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError as exc:
            raise KittiFormatError(f"{path}:{n}: non-numeric value for {key.strip()}") from exc
        if vals.size != 12:
            raise KittiFormatError(f"{path}:{n}: {key.strip()} has {vals.size} numbers, expected 12")
        if not np.all(np.isfinite(vals)):
            raise KittiFormatError(f"{path}:{n}: {key.strip()} has non-finite values")
        rows[key.strip()] = vals.reshape(3, 4)
    for key in CALIB_KEYS:
        if key not in rows:
            raise KittiFormatError(f"{path}: missing calibration key '{key}'")
    T = np.eye(4)
    T[:3] = rows["Tr"]
    return Calib(P={i: rows[f"P{i}"] for i in range(4)}, T_cam0_velo=T)


def write_calib(path: Path, calib: Calib) -> None:
    lines = [f"P{i}: {_fmt(calib.P[i].ravel())}" for i in range(4)]
    lines.append(f"Tr: {_fmt(calib.T_cam0_velo[:3].ravel())}")
    Path(path).write_text("\n".join(lines) + "\n")


# ----------------------------------------------------------------------------- times, poses
def read_times(path: Path) -> np.ndarray:
    path = _need(Path(path))
    try:
        t = np.loadtxt(path, dtype=np.float64, ndmin=1)
    except ValueError as exc:
        raise KittiFormatError(f"{path}: not one number per line ({exc})") from exc
    if not np.all(np.isfinite(t)):
        raise KittiFormatError(f"{path}: non-finite timestamps")
    return t


def write_times(path: Path, times: np.ndarray) -> None:
    Path(path).write_text("".join(f"{t:.6e}\n" for t in np.asarray(times, dtype=np.float64)))


def check_rigid(T: np.ndarray, what: str, tol: float = 1e-4) -> None:
    """Raise KittiFormatError unless every 4x4 in ``T`` (N,4,4) is a finite rigid transform."""
    for i, M in enumerate(np.asarray(T).reshape(-1, 4, 4)):
        if not np.all(np.isfinite(M)):
            raise KittiFormatError(f"{what}: pose {i} has NaN or infinite values")
        R = M[:3, :3]
        if np.abs(R @ R.T - np.eye(3)).max() > tol or abs(np.linalg.det(R) - 1.0) > tol:
            raise KittiFormatError(f"{what}: pose {i} is not rigid (rotation not orthonormal)")


def read_poses(path: Path) -> np.ndarray:
    """Read a poses file into (N, 4, 4) cam0->world transforms, checked finite and rigid."""
    path = _need(Path(path))
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise KittiFormatError(f"{path}: malformed pose rows ({exc})") from exc
    if rows.size == 0 or rows.shape[1] != 12:
        raise KittiFormatError(f"{path}: expected 12 numbers per row, got shape {rows.shape}")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = rows.reshape(-1, 3, 4)
    check_rigid(T, str(path))
    return T


def write_poses(path: Path, poses: np.ndarray) -> None:
    Path(path).write_text("".join(_fmt(T[:3].ravel()) + "\n" for T in np.asarray(poses)))


# ----------------------------------------------------------------------------- velodyne, images
def read_velodyne(path: Path) -> np.ndarray:
    """Read a scan as (N, 4) float32 (x, y, z, reflectance) in the velodyne frame."""
    path = _need(Path(path))
    size = path.stat().st_size
    if size % 16:
        raise KittiFormatError(f"{path}: size {size} bytes is not a multiple of 16 (truncated scan?)")
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def write_velodyne(path: Path, points: np.ndarray) -> None:
    pts = np.ascontiguousarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"velodyne points must be (N, 4), got {pts.shape}")
    pts.tofile(path)


def read_image(path: Path) -> np.ndarray:
    """Read a PNG as uint8 (H, W, 3) RGB or (H, W) grey."""
    from PIL import Image

    path = _need(Path(path))
    try:
        with Image.open(path) as im:
            im.load()
            arr = np.asarray(im)
    except OSError as exc:
        raise KittiFormatError(f"{path}: unreadable image ({exc})") from exc
    return arr[..., :3] if arr.ndim == 3 else arr


def write_image(path: Path, image: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(path, format="PNG", optimize=False)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the PNG header without decoding."""
    from PIL import Image

    try:
        with Image.open(_need(Path(path))) as im:
            return im.size
    except OSError as exc:
        raise KittiFormatError(f"{path}: unreadable image ({exc})") from exc


# ----------------------------------------------------------------------------- a sequence
@dataclass
class KittiSequence:
    """One odometry sequence under ``root`` (``root/sequences/<seq>``, ``root/poses/<seq>.txt``)."""

    root: Path
    seq: str
    meta: dict = field(default_factory=dict)
    """Provenance (e.g. the synthetic generator's seed and params); empty for real KITTI."""

    @property
    def seq_dir(self) -> Path:
        return Path(self.root) / "sequences" / self.seq

    @property
    def poses_path(self) -> Path:
        return Path(self.root) / "poses" / f"{self.seq}.txt"

    @cached_property
    def calib(self) -> Calib:
        return read_calib(self.seq_dir / "calib.txt")

    @cached_property
    def times(self) -> np.ndarray:
        return read_times(self.seq_dir / "times.txt")

    @cached_property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) cam0 -> world."""
        return read_poses(self.poses_path)

    def __len__(self) -> int:
        return len(self.times)

    def poses_cam(self, cam: int) -> np.ndarray:
        """(N, 4, 4) camera ``cam`` -> world: T_w_cam0 @ inv(T_cam_cam0)."""
        return self.poses @ np.linalg.inv(self.calib.T_cam_cam0(cam))

    def poses_velo(self) -> np.ndarray:
        """(N, 4, 4) velodyne -> world: T_w_cam0 @ T_cam0_velo."""
        return self.poses @ self.calib.T_cam0_velo

    def image_path(self, cam: int, i: int) -> Path:
        return self.seq_dir / CAMERAS[cam] / frame_name(i, "png")

    def velodyne_path(self, i: int) -> Path:
        return self.seq_dir / "velodyne" / frame_name(i, "bin")

    def image(self, cam: int, i: int) -> np.ndarray:
        return read_image(self.image_path(cam, i))

    def velodyne(self, i: int) -> np.ndarray:
        return read_velodyne(self.velodyne_path(i))

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of image_2 frame 0."""
        return image_size(self.image_path(2, 0))

    def validate(self, cameras: Iterable[int] = (2, 3), velodyne: bool = True) -> "KittiSequence":
        """Check the whole sequence is consistent; raise KittiFormatError naming the culprit."""
        n = len(self)
        if n == 0:
            raise KittiFormatError(f"{self.seq_dir / 'times.txt'}: no frames")
        _ = self.calib
        if len(self.poses) != n:
            raise KittiFormatError(
                f"{self.poses_path}: {len(self.poses)} poses but {n} frames in times.txt")
        size0 = None
        for cam in cameras:
            cam_dir = self.seq_dir / CAMERAS[cam]
            if not cam_dir.is_dir():
                raise KittiFormatError(f"{cam_dir}: folder not found")
            count = len(list(cam_dir.glob("*.png")))
            if count != n:
                raise KittiFormatError(f"{cam_dir}: {count} images but {n} frames in times.txt")
            for i in range(n):
                size = image_size(self.image_path(cam, i))
                if size0 is None:
                    size0, first = size, self.image_path(cam, i)
                elif size != size0:
                    raise KittiFormatError(
                        f"{self.image_path(cam, i)}: image size {size} differs from {first} {size0}")
        if velodyne:
            for i in range(n):
                p = _need(self.velodyne_path(i))
                if p.stat().st_size % 16:
                    raise KittiFormatError(
                        f"{p}: size {p.stat().st_size} bytes is not a multiple of 16 (truncated scan?)")
        return self


def link_or_copy(src: Path, dst: Path) -> str:
    """Hard-link ``src`` to ``dst``; copy when linking is impossible (other file system, not
    the owner). Returns ``"link"`` or ``"copy"``."""
    try:
        os.link(src, dst)
        return "link"
    except OSError:
        shutil.copyfile(src, dst)
        return "copy"


def write_subset(src: KittiSequence, root: Path, seq: str, frames: range) -> KittiSequence:
    """Write frames ``frames`` of ``src`` as odometry sequence ``seq`` under ``root``
    (``sequences/<seq>/``, ``poses/<seq>.txt``), renumbered from 0: calibration as it is, times
    and poses from the first selected frame (world = its cam0, the layout's convention), images
    and scans linked byte for byte. ``root`` should be a fresh (temporary) folder. Returns the
    sequence, validated; KittiFormatError naming the file for a frame the source lacks."""
    n = len(src)
    if not len(frames) or frames[0] < 0 or frames[-1] >= n:
        raise KittiFormatError(f"{src.seq_dir}: frames {frames.start}..{frames.stop - 1} step "
                               f"{frames.step} are not inside its 0..{n - 1}")
    cams = [c for c in range(len(CAMERAS)) if (src.seq_dir / CAMERAS[c]).is_dir()]
    sd = Path(root) / "sequences" / seq
    for c in cams:
        (sd / CAMERAS[c]).mkdir(parents=True, exist_ok=True)
    (sd / "velodyne").mkdir(parents=True, exist_ok=True)
    (Path(root) / "poses").mkdir(parents=True, exist_ok=True)
    idx = list(frames)
    write_calib(sd / "calib.txt", src.calib)
    write_times(sd / "times.txt", src.times[idx] - src.times[idx[0]])
    poses = src.poses[idx]
    write_poses(Path(root) / "poses" / f"{seq}.txt", np.linalg.inv(poses[0]) @ poses)
    for j, i in enumerate(idx):
        for c in cams:
            link_or_copy(_need(src.image_path(c, i)), sd / CAMERAS[c] / frame_name(j, "png"))
        link_or_copy(_need(src.velodyne_path(i)), sd / "velodyne" / frame_name(j, "bin"))
    return KittiSequence(root=Path(root), seq=seq).validate(cameras=(2, 3))


# ----------------------------------------------------------------------------- raw-stage output
META_FILE = "meta.json"


def open_raw(raw_dir: Path) -> KittiSequence:
    """Open the output of the ``synthesize`` stage (``data/raw/<seq>``).

    ``raw_dir/meta.json`` names the sequence and, for real KITTI, the user's tree
    (``{"source": "kitti", "root": ..., "seq": ...}``); for synthetic data and for a converted
    KITTI raw drive (``"source": "kitti_raw"``) the KITTI layout is inside ``raw_dir/dataset``.
    """
    raw_dir = Path(raw_dir)
    meta_path = _need(raw_dir / META_FILE)
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise KittiFormatError(f"{meta_path}: not valid JSON ({exc})") from exc
    # an odometry tree used whole is read where it is; a frame selection is linked inside
    linked = meta.get("source") != "kitti" or "frames_of" in meta
    root = raw_dir / "dataset" if linked else Path(meta["root"])
    return KittiSequence(root=root, seq=meta["seq"], meta=meta)
