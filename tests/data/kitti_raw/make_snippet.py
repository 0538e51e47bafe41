"""Rebuild this folder's KITTI raw snippet from a raw synced drive (see README.md beside it).

    python tests/data/kitti_raw/make_snippet.py DRIVE_DIR OUT_DIR [--frames N]

DRIVE_DIR is ``<date>/<date>_drive_XXXX_sync`` of a KITTI raw download (or the shared snippet
rebuilt by ``tests/kitti_raw_fixtures.py``). Frames ``0..N-1`` are written to
``OUT_DIR/<date>/<drive>`` in the raw layout:

- ``calib_*.txt`` and ``oxts/data/*.txt``: byte-identical copies;
- every ``timestamps*.txt``: its first N lines (the drive's first N frames);
- ``image_02`` / ``image_03`` PNGs: decoded and re-encoded losslessly at zlib level 9 (checked
  pixel-identical to the original);
- ``velodyne_points`` scans: only the points that project into image_02 or image_03 (in front
  of the camera, inside the image grown by ``MARGIN_PX`` on every side), in their original
  order, values untouched; everything else in the scan is dropped.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
from PIL import Image

from meshedup.io import kitti
from meshedup.io.kitti_raw import (OXTS, RAW_CAMERAS, SENSORS, VELODYNE, raw_frame_name,
                                read_raw_calib)

MARGIN_PX = 64
"""Scan points projecting up to this far outside the image are kept, pixels (≈5° at KITTI's
721 px focal length), so the laser surfaces at the image border are fused from both sides."""
PNG_LEVEL = 9
"""zlib compression level of the re-encoded PNGs (lossless at any level; 9 is the smallest)."""


def keep_in_view(points: np.ndarray, P: list[np.ndarray], T_cam0_velo: np.ndarray,
                 size: tuple[int, int], margin: float) -> np.ndarray:
    """Boolean mask of the scan points (N, 4) that project into any of the images ``P``."""
    w, h = size
    X = np.c_[points[:, :3].astype(np.float64), np.ones(len(points))].T
    Xc = T_cam0_velo @ X
    keep = np.zeros(len(points), bool)
    for Pi in P:
        q = Pi @ Xc
        z = q[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = q[0] / z, q[1] / z
        keep |= (z > 0) & (u >= -margin) & (u < w + margin) & (v >= -margin) & (v < h + margin)
    return keep


def make_snippet(drive_dir: Path, out_dir: Path, frames: int) -> Path:
    drive_dir = Path(drive_dir).resolve()
    day = Path(out_dir) / drive_dir.parent.name
    out = day / drive_dir.name
    day.mkdir(parents=True, exist_ok=True)
    calib = read_raw_calib(drive_dir.parent)
    for f in sorted(drive_dir.parent.glob("calib_*.txt")):
        shutil.copyfile(f, day / f.name)
    for sensor in SENSORS:
        (out / sensor / "data").mkdir(parents=True, exist_ok=True)
        for ts in sorted((drive_dir / sensor).glob("timestamps*.txt")):
            lines = ts.read_text().splitlines()[:frames]
            (out / sensor / ts.name).write_text("\n".join(lines) + "\n")
        fmt = drive_dir / sensor / "dataformat.txt"
        if fmt.is_file():
            shutil.copyfile(fmt, out / sensor / fmt.name)
    size = None
    for i in range(frames):
        for folder in RAW_CAMERAS.values():
            src = drive_dir / folder / "data" / raw_frame_name(i, "png")
            dst = out / folder / "data" / src.name
            img = kitti.read_image(src)
            Image.fromarray(img).save(dst, format="PNG", compress_level=PNG_LEVEL)
            assert np.array_equal(kitti.read_image(dst), img), dst
            size = img.shape[1], img.shape[0]
        scan = kitti.read_velodyne(drive_dir / VELODYNE / "data" / raw_frame_name(i, "bin"))
        keep = keep_in_view(scan, [calib.P_rect[2], calib.P_rect[3]], calib.T_cam0_velo, size, MARGIN_PX)
        kitti.write_velodyne(out / VELODYNE / "data" / raw_frame_name(i, "bin"), scan[keep])
        print(f"frame {i}: kept {keep.sum()} of {len(scan)} scan points")
        shutil.copyfile(drive_dir / OXTS / "data" / raw_frame_name(i, "txt"),
                        out / OXTS / "data" / raw_frame_name(i, "txt"))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("drive", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--frames", type=int, default=3)
    a = ap.parse_args()
    print(make_snippet(a.drive, a.out, a.frames))
