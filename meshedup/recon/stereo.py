"""Stereo matching of the colour pair (image_2 left, image_3 right) into metric depth maps.

OpenCV StereoSGBM computes the left disparity; with ``stereo.lr_check`` a second SGBM pass on the
mirrored pair gives the right disparity and left pixels whose match disagrees by more than
``stereo.disp12_max_diff`` pixels are rejected (explicit left-right consistency; OpenCV's own
internal check is then disabled). Small disconnected blobs are removed with
``cv2.filterSpeckles`` (``stereo.speckle_window_size``, ``stereo.speckle_range``).

Depth along cam2's optical axis: ``d = f * b / disparity`` (f = fx of cam2 in pixels, b the
cam2-cam3 baseline in metres). Depths outside ``[stereo.min_depth, stereo.max_depth]`` and every
rejected pixel are 0 (= invalid), never NaN.

:func:`run` streams a whole sequence frame by frame into a zarr v3 array ``depth``
``(frame, y, x)`` float32 (memory: one shard of frames); with ``stereo.workers > 1`` frames are
matched in a process pool, with identical results (each frame is independent).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

import numpy as np

from meshedup.core import workers
from meshedup.core.config import Params, StereoConfig, to_dict
from meshedup.core.errors import InputError
from meshedup.io.kitti import KittiSequence, open_raw
from meshedup.core.progress import progress
from meshedup.core.store import FrameWriter, create_group

MODES = ("sgbm", "sgbm_3way", "hh")
DISP_SCALE = 16
"""OpenCV SGBM returns fixed-point disparities with 4 fractional bits."""


def _cv2() -> Any:
    import cv2

    return cv2


def check_config(cfg: StereoConfig) -> None:
    """Raise ValueError naming the ``stereo.*`` key that OpenCV would reject."""
    if cfg.num_disparities <= 0 or cfg.num_disparities % 16:
        raise InputError(f"stereo.num_disparities must be a positive multiple of 16, got {cfg.num_disparities}")
    if cfg.block_size < 1 or cfg.block_size % 2 == 0:
        raise InputError(f"stereo.block_size must be odd and >= 1, got {cfg.block_size}")
    if cfg.mode not in MODES:
        raise InputError(f"stereo.mode must be one of {MODES}, got '{cfg.mode}'")
    if not 0 < cfg.min_depth < cfg.max_depth:
        raise InputError(f"stereo depth range must satisfy 0 < min_depth < max_depth, "
                         f"got [{cfg.min_depth}, {cfg.max_depth}]")
    if cfg.workers < 1:
        raise InputError(f"stereo.workers must be >= 1, got {cfg.workers}")


def make_matcher(cfg: StereoConfig, channels: int) -> Any:
    """A ``cv2.StereoSGBM`` from ``cfg`` for images with ``channels`` channels."""
    cv2 = _cv2()
    check_config(cfg)
    mode = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
            "hh": cv2.STEREO_SGBM_MODE_HH}[cfg.mode]
    area = channels * cfg.block_size ** 2
    return cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=cfg.num_disparities, blockSize=cfg.block_size,
        P1=cfg.p1_factor * area, P2=cfg.p2_factor * area,
        # Explicit LR check and speckle filter below replace OpenCV's internal ones.
        disp12MaxDiff=-1 if cfg.lr_check else cfg.disp12_max_diff,
        uniquenessRatio=cfg.uniqueness_ratio, speckleWindowSize=0, speckleRange=0, mode=mode)


def _check_pair(left: np.ndarray, right: np.ndarray) -> None:
    if left.shape != right.shape:
        raise ValueError(f"stereo pair shapes differ: left {left.shape}, right {right.shape}")
    if left.ndim not in (2, 3) or (left.ndim == 3 and left.shape[2] not in (1, 3)):
        raise ValueError(f"stereo images must be (H, W) or (H, W, 3), got {left.shape}")
    if left.dtype != np.uint8 or right.dtype != np.uint8:
        raise ValueError(f"stereo images must be uint8, got {left.dtype} / {right.dtype}")


def lr_consistent(disp_left: np.ndarray, disp_right: np.ndarray, max_diff: float) -> np.ndarray:
    """Mask (H, W) bool of left pixels whose disparity agrees with the right image's.

    Left pixel x with disparity d matches right pixel ``round(x - d)``; it is kept when that pixel
    has a valid right disparity within ``max_diff`` pixels of d. Disparities in pixels, <= 0 invalid.
    """
    if disp_left.shape != disp_right.shape or disp_left.ndim != 2:
        raise ValueError(f"disparity maps must be equal (H, W), got {disp_left.shape} / {disp_right.shape}")
    h, w = disp_left.shape
    xs = np.arange(w)[None, :]
    xr = np.rint(xs - disp_left).astype(np.int64)
    inside = (disp_left > 0) & (xr >= 0) & (xr < w)
    dr = np.take_along_axis(disp_right, np.clip(xr, 0, w - 1), axis=1)
    return inside & (dr > 0) & (np.abs(disp_left - dr) <= max_diff)


def _match(matcher: Any, left: np.ndarray, right: np.ndarray, pad: int) -> np.ndarray:
    """SGBM fixed-point disparity (H, W) int16 of a pair padded by ``pad`` replicated columns on
    the left, so that pixels near the left border get the whole search range (OpenCV marks the
    first ``num_disparities`` columns invalid); matches that leave the real image are rejected by
    the left-right check."""
    cv2 = _cv2()
    lp = cv2.copyMakeBorder(np.ascontiguousarray(left), 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    rp = cv2.copyMakeBorder(np.ascontiguousarray(right), 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    return np.ascontiguousarray(matcher.compute(lp, rp)[:, pad:])


def disparity(left: np.ndarray, right: np.ndarray, cfg: StereoConfig, matcher: Any = None) -> np.ndarray:
    """Left disparity (H, W) float32 in pixels, 0 where invalid/rejected.

    Args:
        left, right: rectified uint8 images (H, W, 3) or (H, W) (image_2, image_3).
        cfg: stereo params.
        matcher: a matcher from :func:`make_matcher` (built from ``cfg`` if None).
    """
    cv2 = _cv2()
    _check_pair(left, right)
    channels = 1 if left.ndim == 2 else left.shape[2]
    matcher = matcher if matcher is not None else make_matcher(cfg, channels)
    raw_l = _match(matcher, left, right, cfg.num_disparities)  # int16, disparity * 16, < 0 invalid
    if cfg.lr_check:
        # Right disparity: match the mirrored pair (mirrored right image as the left one).
        raw_r = _match(matcher, right[:, ::-1], left[:, ::-1], cfg.num_disparities)[:, ::-1]
        keep = lr_consistent(raw_l.astype(np.float32) / DISP_SCALE,
                             raw_r.astype(np.float32) / DISP_SCALE, cfg.disp12_max_diff)
        raw_l = np.where(keep, raw_l, 0).astype(np.int16)
    raw_l = np.where(raw_l > 0, raw_l, 0).astype(np.int16)
    if cfg.speckle_window_size > 0:
        cv2.filterSpeckles(raw_l, 0, cfg.speckle_window_size, cfg.speckle_range * DISP_SCALE)
    return raw_l.astype(np.float32) / DISP_SCALE


def depth_from_disparity(disp: np.ndarray, focal: float, baseline: float,
                         min_depth: float, max_depth: float) -> np.ndarray:
    """Depth (H, W) float32 in metres, ``f * b / disp``; 0 where disp <= 0 or out of range."""
    if focal <= 0 or baseline <= 0:
        raise InputError(f"focal ({focal} px) and baseline ({baseline} m) must be > 0")
    disp = np.asarray(disp, dtype=np.float64)
    with np.errstate(divide="ignore"):
        depth = np.where(disp > 0, focal * baseline / np.where(disp > 0, disp, 1.0), 0.0)
    depth[(depth < min_depth) | (depth > max_depth)] = 0.0
    return depth.astype(np.float32)


def stereo_depth(left: np.ndarray, right: np.ndarray, focal: float, baseline: float,
                 cfg: StereoConfig, matcher: Any = None) -> np.ndarray:
    """Metric depth (H, W) float32 along the left camera's optical axis, 0 = invalid."""
    disp = disparity(left, right, cfg, matcher)
    return depth_from_disparity(disp, focal, baseline, cfg.min_depth, cfg.max_depth)


# ----------------------------------------------------------------------------- a whole sequence
class _FrameMatcher:
    """Frame index -> depth for one sequence; one per process (pool worker or main)."""

    def __init__(self, root: str, seq: str, cfg: StereoConfig, focal: float, baseline: float,
                 threads: int) -> None:
        _cv2().setNumThreads(threads)
        self.seq, self.cfg, self.focal, self.baseline = KittiSequence(Path(root), seq), cfg, focal, baseline
        self.matchers: dict[int, Any] = {}

    def __call__(self, i: int) -> np.ndarray:
        left, right = self.seq.image(2, i), self.seq.image(3, i)
        ch = 1 if left.ndim == 2 else left.shape[2]
        if ch not in self.matchers:
            self.matchers[ch] = make_matcher(self.cfg, ch)
        return stereo_depth(left, right, self.focal, self.baseline, self.cfg, self.matchers[ch])


def depth_frames(seq: KittiSequence, cfg: StereoConfig) -> Iterator[np.ndarray]:
    """Yield each frame's depth (H, W) float32 in order (a process pool if ``cfg.workers > 1``)."""
    check_config(cfg)
    K = seq.calib.K(2)
    init = (str(seq.root), seq.seq, cfg, float(K[0, 0]), seq.calib.baseline)
    n = len(seq)
    if cfg.workers == 1:
        match = _FrameMatcher(*init, threads=_cv2().getNumThreads())
        yield from (match(i) for i in range(n))
        return
    yield from workers.ordered_map(_FrameMatcher, (*init, 1), range(n), cfg.workers)


def run(raw_dir: Path, out: Path, params: Params) -> dict[str, Any]:
    """Match every frame of ``raw_dir`` and write the ``depth`` array into the zarr store ``out``.

    ``out`` should be a temporary directory (the caller publishes it atomically). Returns a
    summary: frames, image size, mean valid fraction.
    """
    cfg = params.stereo
    check_config(cfg)
    seq = open_raw(Path(raw_dir)).validate(cameras=(2, 3), velodyne=False)
    w, h = seq.image_size
    K = seq.calib.K(2)
    attrs = {
        "units": "m",
        "description": "depth along cam2's optical axis (z), metres; 0 = invalid",
        "K": K, "baseline": seq.calib.baseline, "width": w, "height": h,
        "params": to_dict(params)["stereo"], "source": seq.meta,
    }
    group = create_group(Path(out), attributes=attrs)
    writer = FrameWriter(group, "depth", len(seq), (h, w), cfg.shard_frames, attributes=attrs)
    valid = []
    for depth in progress(depth_frames(seq, cfg), desc=f"stereo {seq.seq}", total=len(seq)):
        writer.append(depth)
        valid.append(float(np.count_nonzero(depth)) / depth.size)
    writer.close()
    group.attrs["valid_fraction"] = valid
    return {"frames": len(seq), "width": w, "height": h,
            "valid_fraction": float(np.mean(valid)) if valid else 0.0}
