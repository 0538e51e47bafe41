"""Multi-channel float32 OpenEXR frames (OpenEXR 3.x Python API).

One file per frame and scale, ``<exr_dir>/s<scale>/NNNNNN.exr``, with one FLOAT channel per
feature channel, named as in the zarr store (``invdepth``, ``area``, ``normal.X``, ``rgb.R``, ...;
EXR readers group ``rgb.R/G/B`` into an ``rgb`` layer) and ZIP (lossless) compression. The header
carries the scaled intrinsics ``K`` (M33d), the ``pose`` cam2 -> world (M44d), ``A``, ``scale``,
``frame`` and the channel ``units`` (a JSON string). Triangle ids are not stored here (zarr
``ids`` has them).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from meshedup.core.errors import InputError
from meshedup.core.channels import unit_of


class ExrError(InputError):
    """An EXR file that is missing or unreadable; the message names it."""


def frame_path(exr_dir: Path | str, scale: float, frame: int) -> Path:
    """``<exr_dir>/s<scale>/NNNNNN.exr``."""
    from meshedup.io.kitti import frame_name
    from meshedup.core.store import scale_group

    return Path(exr_dir) / scale_group(scale) / frame_name(frame, "exr")


def write_frame(path: Path | str, features: np.ndarray, channels: Sequence[str], *, K: np.ndarray,
                pose: np.ndarray, A: float, scale: float, frame: int,
                extra: dict[str, Any] | None = None) -> None:
    """Write ``features`` (C, H, W) float32 as channels ``channels`` to ``path``.

    The file is written beside its final name and renamed, so a reader never sees half a file.
    """
    import OpenEXR

    from meshedup.core.store import atomic_file

    feats = np.asarray(features)
    if feats.ndim != 3 or feats.shape[0] != len(channels):
        raise ValueError(f"{path}: features must be (C={len(channels)}, H, W), got {feats.shape}")
    K = np.asarray(K, dtype=np.float64)
    pose = np.asarray(pose, dtype=np.float64)
    if K.shape != (3, 3) or pose.shape != (4, 4):
        raise ValueError(f"{path}: K must be (3, 3) and pose (4, 4), got {K.shape}, {pose.shape}")
    header: dict[str, Any] = {
        "compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
        "K": K, "pose": pose, "A": float(A), "scale": float(scale), "frame": int(frame),
        "units": json.dumps({c: unit_of(c) for c in channels}),
    }
    header.update(extra or {})
    data = {c: np.ascontiguousarray(feats[k], dtype=np.float32) for k, c in enumerate(channels)}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as tmp:
        with OpenEXR.File(header, data) as f:
            f.write(str(tmp))


def read_frame(path: Path | str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read an EXR: ``({channel: (H, W) array}, header dict)``; ExrError naming the file."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise ExrError(f"{path}: EXR file not found")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            header = dict(f.header())   # copy inside the block (design §6)
            channels = {k: np.array(v.pixels) for k, v in f.channels().items()}
    except Exception as exc:
        raise ExrError(f"{path}: unreadable EXR ({type(exc).__name__}: {exc})") from exc
    return channels, header
