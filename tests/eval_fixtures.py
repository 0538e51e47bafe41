"""Tiny feature / ground-truth stores and stand-in predictors for the evaluation tests.

Scene (every frame, every scale): the laser sees a plane at 2 m (inverse depth 0.5 1/m) below
the top row (sky: no laser surface); the camera mesh sees the same plane with a deterministic
error pattern, and has a hole in the top-left corner. Frame ``empty_frame`` (if given) has no
laser surface at all. Written with meshedup.core.store in the artefact schema.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from meshedup.core import store
from meshedup.core.channels import CHANNELS, ID_CHANNELS

FEATURES = ["rgb", "invdepth", "area", "normal", "edge_ratio", "view_angle"]
PLANE_INV = 0.5  # 1/m: a plane at 2 m


def frame_arrays(i: int, h: int, w: int, empty: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(features (C, H, W), delta (H, W), mask (H, W)) of frame ``i``."""
    ci = {c: k for k, c in enumerate(CHANNELS)}
    f = np.zeros((len(CHANNELS), h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    err = np.float32(0.05) * (((xx + yy + i) % 3) - 1)       # -0.05, 0, +0.05
    err[(xx + 2 * yy + i) % 7 == 0] = np.float32(0.3)          # a few gross errors (too close)
    valid = np.ones((h, w), bool)
    valid[:2, :2] = False                                     # mesh hole
    laser = np.ones((h, w), bool)
    laser[0] = False                                          # sky
    if empty:
        laser[:] = False
    inv_c = np.where(valid, PLANE_INV + err, 0).astype(np.float32)
    inv_l = np.where(laser, PLANE_INV, 0).astype(np.float32)
    f[ci["invdepth"]] = inv_c
    f[ci["laser_invdepth"]] = inv_l
    f[ci["valid"]] = valid
    f[ci["laser_valid"]] = laser
    for k, c in enumerate("RGB"):
        f[ci[f"rgb.{c}"]] = ((xx * (k + 1) + yy) % 11) / 10.0
    f[ci["area"]] = np.where(valid, 0.02, 0)
    f[ci["normal.Y"]] = np.where(valid, -1.0, 0)
    f[ci["edge_ratio"]] = np.where(valid, 1.5, 0)
    f[ci["view_angle"]] = np.where(valid, 0.3, 0)
    mask = valid & laser
    delta = np.where(mask, inv_c - inv_l, 0).astype(np.float32)
    return f, delta, mask.astype(np.uint8)


def write_fold(root: Path, seq: str = "06", n: int = 4, scales: Sequence[float] = (0.25, 0.5),
               base: tuple[int, int] = (32, 48), empty_frame: int | None = None) -> tuple[Path, Path]:
    """Write ``<root>/features/<seq>.zarr`` and ``<root>/gt/<seq>.zarr``; return both paths.

    ``base`` is the full-resolution (H, W); scale s gives (H*s, W*s).
    """
    fpath, gpath = root / "features" / f"{seq}.zarr", root / "gt" / f"{seq}.zarr"
    with store.atomic_dir(fpath) as ft, store.atomic_dir(gpath) as gt:
        for s in scales:
            h, w = int(base[0] * s), int(base[1] * s)
            fg = store.create_group(ft, {"scale": s, "A": 1.0, "width": w, "height": h,
                                         "source": "test"}, group=store.scale_group(s))
            gg = store.create_group(gt, {"scale": s, "A": 1.0}, group=store.scale_group(s))
            fw = store.FrameWriter(fg, "features", n, (len(CHANNELS), h, w), 2, {"channels": list(CHANNELS)})
            iw = store.FrameWriter(fg, "ids", n, (2, h, w), 2, {"channels": list(ID_CHANNELS)}, dtype="int32")
            dw = store.FrameWriter(gg, "delta", n, (h, w), 2, {"units": "A/m"})
            mw = store.FrameWriter(gg, "mask", n, (h, w), 2, {}, dtype="uint8")
            for i in range(n):
                f, d, m = frame_arrays(i, h, w, empty=(i == empty_frame))
                fw.append(f)
                iw.append(np.zeros((2, h, w), np.int32))
                dw.append(d)
                mw.append(m)
            for wr in (fw, iw, dw, mw):
                wr.close()
    return fpath, gpath


class OraclePredictor:
    """Predicts the exact Δgt (a perfect corrector); with ``invdepth`` disabled it predicts 0."""

    features = FEATURES
    scale = 0.25

    def __init__(self, features: Sequence[str] = FEATURES) -> None:
        self.features = list(features)
        self.channels = list(CHANNELS)
        self.calls: list[tuple[int, tuple[str, ...]]] = []

    def predict(self, features: np.ndarray, channels: Sequence[str], disabled: Sequence[str] = (),
                scale: float | None = None) -> np.ndarray:
        assert features.ndim == 4 and features.dtype == np.float32
        self.calls.append((features.shape[0], tuple(disabled)))
        ch = list(channels)
        inv_c, inv_l = features[:, ch.index("invdepth")], features[:, ch.index("laser_invdepth")]
        if "invdepth" in disabled:
            return np.zeros_like(inv_c)
        return np.where((inv_c > 0) & (inv_l > 0), inv_c - inv_l, 0).astype(np.float32)


class ConstantPredictor(OraclePredictor):
    """Predicts a constant Δ everywhere (0 = the do-nothing corrector)."""

    def __init__(self, value: float = 0.0, features: Sequence[str] = FEATURES) -> None:
        super().__init__(features)
        self.value = value

    def predict(self, features: np.ndarray, channels: Sequence[str], disabled: Sequence[str] = (),
                scale: float | None = None) -> np.ndarray:
        n, _, h, w = features.shape
        return np.full((n, h, w), self.value, np.float32)
