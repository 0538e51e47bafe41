"""Tiny feature / ground-truth stores for the learning tests, written with meshedup.core.store."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from meshedup.core import store
from meshedup.targets.groundtruth import build_groundtruth
from meshedup.core.channels import CHANNELS, ID_CHANNELS

TINY_OVERRIDES = [
    "model.width=0.0625", "model.blocks=[1,1,1,1]", "train.epochs=2", "train.epochs_low=1",
    "train.crop_height=32", "train.crop_width=32", "train.crops_per_frame=2", "train.batch_size=4",
    "train.threads=1", "train.val_fraction=0.25", "train.lr=1e-3", "train.lr_low=1e-4",
    "train.device=cpu", "train.scale=0.25",
]
"""Shrink the real params to a seconds-long run on the tiny stores below."""


def plane_frames(n: int, h: int, w: int, inv_c: float, inv_l: float, seed: int = 0,
                 laser_hole: tuple[slice, slice] | None = None,
                 camera_hole: tuple[slice, slice] | None = None) -> np.ndarray:
    """``(n, len(CHANNELS), h, w)`` float32: a fronto-parallel camera plane at inverse depth
    ``inv_c`` and a laser plane at ``inv_l`` (A/m), with optional rectangular holes (no surface:
    inverse depth 0, valid 0) and random other features."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, len(CHANNELS), h, w), np.float32)
    ch = {c: i for i, c in enumerate(CHANNELS)}
    for c in ("rgb.R", "rgb.G", "rgb.B", "mesh_rgb.R", "mesh_rgb.G", "mesh_rgb.B"):
        x[:, ch[c]] = rng.random((n, h, w))
    x[:, ch["invdepth"]] = inv_c
    x[:, ch["area"]] = rng.random((n, h, w)) * 0.04
    x[:, ch["normal.Z"]] = -1.0
    x[:, ch["edge_ratio"]] = 1.0 + rng.random((n, h, w))
    x[:, ch["view_angle"]] = rng.random((n, h, w)) * 0.3
    x[:, ch["laser_invdepth"]] = inv_l
    x[:, ch["valid"]] = 1.0
    x[:, ch["laser_valid"]] = 1.0
    if laser_hole is not None:
        x[(slice(None), ch["laser_invdepth"], *laser_hole)] = 0.0
        x[(slice(None), ch["laser_valid"], *laser_hole)] = 0.0
    if camera_hole is not None:
        for c in ("invdepth", "area", "normal.X", "normal.Y", "normal.Z", "edge_ratio",
                  "view_angle", "valid", "mesh_rgb.R", "mesh_rgb.G", "mesh_rgb.B"):
            x[(slice(None), ch[c], *camera_hole)] = 0.0
    return x


def learnable_frames(n: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    """Frames whose Δgt is a smooth function of a feature (the view angle, a smooth field), so
    a network can learn it; laser holes in the top rows."""
    x = plane_frames(n, h, w, 0.5, 0.5, seed, laser_hole=(slice(0, 3), slice(None)))
    ch = {c: i for i, c in enumerate(CHANNELS)}
    rng = np.random.default_rng(seed + 100)
    yy, xx = np.mgrid[0:h, 0:w]
    for f in range(n):
        inv = 0.2 + 0.3 * (xx / w) + 0.1 * np.sin(yy / 3.0 + f)
        x[f, ch["invdepth"]] = inv
        view = 0.15 + 0.15 * np.sin(xx / 5.0 + yy / 7.0 + rng.random() * 6)
        x[f, ch["view_angle"]] = view
        err = 0.3 * (view - 0.15)
        lv = x[f, ch["laser_valid"]] > 0
        x[f, ch["laser_invdepth"]] = np.where(lv, inv - err, 0.0)
    return x


def write_feature_store(path: Path, frames: dict[float, np.ndarray], A: float = 1.0,
                        channels: Sequence[str] = CHANNELS, shard_frames: int = 2) -> Path:
    """A feature store with the render stage's schema: one group per scale."""
    path = Path(path)
    with store.atomic_dir(path) as tmp:
        store.create_group(tmp, {"source": "tests/fixtures_learning.py"})
        for scale, x in frames.items():
            n, c, h, w = x.shape
            assert c == len(channels)
            K = np.array([[100.0 * scale, 0, w / 2], [0, 100.0 * scale, h / 2], [0, 0, 1]])
            g = store.create_group(tmp, {
                "K": K, "scale": scale, "width": w, "height": h, "A": A,
                "poses": np.tile(np.eye(4), (n, 1, 1)), "gl_renderer": "fixture", "backend": "fixture",
                "source": "tests/fixtures_learning.py", "params": {}}, group=store.scale_group(scale))
            fw = store.FrameWriter(g, "features", n, (c, h, w), shard_frames, {"channels": list(channels)})
            iw = store.FrameWriter(g, "ids", n, (2, h, w), shard_frames,
                                   {"channels": list(ID_CHANNELS)}, dtype="int32")
            for f in range(n):
                fw.append(x[f])
                iw.append(np.full((2, h, w), -1, np.int32))
            fw.close()
            iw.close()
    return path


def write_sequences(root: Path, seqs: Sequence[str] = ("00", "05", "06"), n: int = 4,
                    h: int = 36, w: int = 44, A: float = 1.0) -> tuple[Path, Path]:
    """``root/features/<seq>.zarr`` and ``root/gt/<seq>.zarr`` (via the groundtruth stage
    code) for each sequence, scale 0.25; returns the two folders."""
    fdir, gdir = Path(root) / "features", Path(root) / "gt"
    for k, s in enumerate(seqs):
        write_feature_store(fdir / f"{s}.zarr", {0.25: learnable_frames(n, h, w, seed=k)}, A=A)
        build_groundtruth(fdir / f"{s}.zarr", gdir / f"{s}.zarr", A)
    return fdir, gdir
