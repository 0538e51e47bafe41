"""Datasets over the feature and ground-truth zarr stores: channel selection, normalisation, crops.

One *source* (:class:`SequenceFrames`) is one sequence at one scale: the selected feature
channels of ``data/features/<seq>.zarr/s<scale>/features`` plus ``valid`` (camera mesh surface),
and ``delta``/``mask`` of ``data/gt/<seq>.zarr/s<scale>``. A source whose selected frames fit in
``cache_mb`` is read once into memory (one sequential read of the shards, the fastest path:
see ``bench/bench_train.py``); otherwise frames are read lazily from zarr per item.

Normalisation (:class:`NormStats`): per channel, mean and standard deviation over the pixels
where the camera mesh has a surface (``valid``), pooled over the training frames of the
training sequences only; ``x -> (x - mean) / std`` everywhere (the 0 of "no surface" becomes a
distinctive value); a constant channel (std 0) gets std 1. The statistics are saved in
``model.pt`` and checked against the channel names at inference.

Training items (:class:`CropDataset`): ``crops_per_frame`` random ``crop_height x crop_width``
crops per frame and epoch, with a random horizontal mirror (``hflip``; ``normal.X`` changes
sign under a mirror, the other features do not); the offsets of epoch ``e`` come from
``numpy.random.default_rng([seed, e])``, so they differ per epoch, are reproducible, and a
resumed run sees the same crops. Inference items (:class:`FrameDataset`): whole frames,
replicate-padded at the bottom/right to the network stride (delta and mask padded with 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from meshedup.core import store
from meshedup.core.errors import InputError
from meshedup.learn.model import STRIDE
from meshedup.learn.prior import PRIOR_CHANNELS, Prior
from meshedup.core.channels import channels_of

MIRROR_SIGN_CHANNELS = ("normal.X",)
"""Channels whose sign flips under a horizontal mirror of the image."""


class DataError(InputError):
    """Bad dataset set-up (missing channel, empty split, stats that do not match)."""


@dataclass
class NormStats:
    """Per-channel normalisation: ``(x - mean) / std``; shapes ``(C,)``."""

    channels: list[str]
    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float32).reshape(-1)
        self.std = np.asarray(self.std, dtype=np.float32).reshape(-1)
        if not (len(self.channels) == self.mean.size == self.std.size):
            raise DataError(f"normalisation stats: {len(self.channels)} channels but "
                            f"{self.mean.size} means and {self.std.size} stds")
        if not (np.isfinite(self.mean).all() and np.isfinite(self.std).all() and (self.std > 0).all()):
            raise DataError(f"normalisation stats not finite/positive: {self.to_dict()}")

    def to_dict(self) -> dict:
        return {"channels": list(self.channels), "mean": self.mean.tolist(), "std": self.std.tolist()}

    @staticmethod
    def from_dict(d: dict) -> "NormStats":
        return NormStats(list(d["channels"]), np.asarray(d["mean"]), np.asarray(d["std"]))

    def check(self, channels: Sequence[str], what: str) -> None:
        """DataError unless ``channels`` equals the channels the stats were computed for."""
        if list(channels) != list(self.channels):
            raise DataError(f"{what}: channels {list(channels)} disagree with the saved "
                            f"normalisation channels {self.channels}")

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Normalise ``(..., C, H, W)`` float32."""
        return (x - self.mean[:, None, None]) / self.std[:, None, None]


def expand_features(features: Sequence[str]) -> list[str]:
    """Feature groups -> channel names; DataError on an unknown group or an empty list."""
    if not features:
        raise DataError("data.features is empty: the network needs at least one feature")
    try:
        return channels_of(features)
    except InputError as exc:
        raise DataError(str(exc)) from exc


class SequenceFrames:
    """One sequence at one scale: selected feature channels, ``valid``, ``delta``, ``mask``.

    Args:
        features_path: ``data/features/<seq>.zarr``.
        gt_path: ``data/gt/<seq>.zarr`` (None for inference-only use).
        scale: the scale group to read (``s<scale>``).
        channels: network input channel names: store channels, then (with ``prior``) the
            :data:`meshedup.learn.prior.PRIOR_CHANNELS`, computed from the store's ``invdepth``.
        cache_mb: read everything into memory if the selected frames need at most this.
        prior: the network's prior (:class:`meshedup.learn.prior.Prior`, None: the paper's
            formulation); with one, :meth:`target` returns the residual target
            ``(delta - offset) / scale``.
        outlier_ratio: with a value > 1, training targets leave out the camera-surface pixels
            whose camera and laser depths differ by more than this factor (``train.outlier_ratio``:
            on real drives mostly moving cars and surfaces the laser sees through, which the
            camera mesh cannot be corrected to); 0: every valid pixel.
    """

    def __init__(self, features_path: Path, gt_path: Path | None, scale: float,
                 channels: Sequence[str], cache_mb: float = 0.0, prior: Prior | None = None,
                 outlier_ratio: float = 0.0) -> None:
        self.features_path, self.gt_path = Path(features_path), gt_path and Path(gt_path)
        self.channels = list(channels)
        self.prior = prior
        self.outlier_ratio = float(outlier_ratio)
        n_prior = len(PRIOR_CHANNELS) if prior is not None else 0
        if n_prior and list(self.channels[-n_prior:]) != list(PRIOR_CHANNELS):
            raise DataError(f"channels {self.channels} must end with the prior's {list(PRIOR_CHANNELS)}")
        store_channels = self.channels[:len(self.channels) - n_prior]
        grp = store.scale_group(scale)
        fg = store.open_group(self.features_path, grp)
        if "features" not in fg:
            raise store.StoreError(f"{self.features_path}/{grp}: no 'features' array")
        self._feat = fg["features"]
        if self._feat.ndim != 4:
            raise store.StoreError(f"{self.features_path}/{grp}/features: expected 4 dims "
                                   f"(frame, channel, y, x), got shape {self._feat.shape}")
        self._idx = store.channel_index(self._feat, store_channels, self.features_path)
        self._inv_idx = store.channel_index(self._feat, ["invdepth"], self.features_path)[0] if n_prior else None
        self._guide_idx = (store.channel_index(self._feat, list(prior.guide_channels), self.features_path)
                           if prior is not None and prior.guide_channels else None)
        self._valid_idx = store.channel_index(self._feat, ["valid"], self.features_path)[0]
        self._cam_idx = store.channel_index(self._feat, ["invdepth"], self.features_path)[0]
        self.n_frames, _, self.height, self.width = (int(s) for s in self._feat.shape)
        self.A = fg.attrs.get("A")
        self._delta = self._mask = None
        if self.gt_path is not None:
            gg = store.open_group(self.gt_path, grp)
            for name in ("delta", "mask"):
                if name not in gg:
                    raise store.StoreError(f"{self.gt_path}/{grp}: no '{name}' array")
            self._delta, self._mask = gg["delta"], gg["mask"]
            for name, a in (("delta", self._delta), ("mask", self._mask)):
                if tuple(a.shape) != (self.n_frames, self.height, self.width):
                    raise store.StoreError(
                        f"{self.gt_path}/{grp}/{name}: shape {a.shape} does not match features "
                        f"{(self.n_frames, self.height, self.width)} of {self.features_path}")
            gA = gg.attrs.get("A")
            if self.A is not None and gA is not None and not np.isclose(float(gA), float(self.A)):
                raise store.StoreError(f"{self.gt_path}/{grp}: A={gA} but {self.features_path} has A={self.A}")
        self.cache: dict[str, np.ndarray] | None = None
        need_mb = self.n_frames * (len(self.channels) + 3) * self.height * self.width * 4 / 2**20
        if need_mb <= cache_mb:
            self._load_all()

    @property
    def cached(self) -> bool:
        return self.cache is not None

    def _inputs(self, block: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """``(N, C_store, H, W)`` store frames -> network channels ``(N, C, H, W)`` and the
        prior's ``(offset, scale)`` ``(N, H, W)`` each (None without a prior)."""
        x = np.ascontiguousarray(block[:, self._idx], dtype=np.float32)
        if self.prior is None:
            return x, None
        guide = block[:, self._guide_idx] if self._guide_idx is not None else None
        pri, offset, scale = self.prior.inputs(block[:, self._inv_idx], guide)
        return np.concatenate([x, pri], axis=1), (offset, scale)

    def _load_all(self) -> None:
        feats, valid, offsets, inv_c = [], [], [], []
        step = int(self._feat.shards[0]) if self._feat.shards else 16
        for start in range(0, self.n_frames, step):
            block = store.read_frames(self._feat, slice(start, min(self.n_frames, start + step)),
                                      self.features_path)
            x, off = self._inputs(block)
            feats.append(x)
            offsets.append(off)
            valid.append(block[:, self._valid_idx] > 0.5)
            inv_c.append(block[:, self._cam_idx])
            del block
        cache = {"features": np.concatenate(feats), "valid": np.concatenate(valid)}
        if self._delta is not None:
            cache["delta"] = store.read_frames(self._delta, slice(None), self.gt_path).astype(np.float32)
            cache["mask"] = self._kept(store.read_frames(self._mask, slice(None), self.gt_path) > 0,
                                       cache["delta"], np.concatenate(inv_c))
            if self.prior is not None:
                cache["delta"] = ((cache["delta"] - np.concatenate([o for o, _ in offsets]))
                                  / np.concatenate([sc for _, sc in offsets]))
        self._check_finite(cache["features"], "all frames")
        self.cache = cache

    def _check_finite(self, x: np.ndarray, where: str) -> None:
        if not np.isfinite(x).all():
            raise store.StoreError(f"{self.features_path}: non-finite feature values in {where}")

    def features(self, i: int) -> np.ndarray:
        """``(C, H, W)`` float32 raw (un-normalised) selected channels of frame ``i``."""
        if self.cache is not None:
            return self.cache["features"][i]
        x = self._inputs(store.read_frames(self._feat, slice(i, i + 1), self.features_path))[0][0]
        self._check_finite(x, f"frame {i}")
        return x

    def valid(self, i: int) -> np.ndarray:
        """``(H, W)`` bool, camera mesh surface present."""
        if self.cache is not None:
            return self.cache["valid"][i]
        return store.read_frames(self._feat, i, self.features_path)[self._valid_idx] > 0.5

    def target(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Training target ``(H, W)`` float32 (A/m) and ``mask`` ``(H, W)`` bool of frame ``i``:
        ``delta`` = Δgt, or with a prior the residual ``(Δgt - offset) / scale`` (:mod:`meshedup.learn.prior`)."""
        if self._delta is None:
            raise DataError(f"{self.features_path}: no ground-truth store given")
        if self.cache is not None:
            return self.cache["delta"][i], self.cache["mask"][i]
        delta = store.read_frames(self._delta, i, self.gt_path).astype(np.float32)
        block = store.read_frames(self._feat, slice(i, i + 1), self.features_path)
        mask = self._kept(store.read_frames(self._mask, i, self.gt_path) > 0, delta, block[0, self._cam_idx])
        if self.prior is not None:
            offset, scale = self._inputs(block)[1]
            delta = (delta - offset[0]) / scale[0]
        return delta, mask

    def abstain_output(self, i: int) -> np.ndarray | None:
        """``(H, W)`` float32: what the model ships where it abstains (``model.abstain``) as a
        network output, r0 (:meth:`meshedup.learn.prior.Prior.abstain_output`), for frame ``i``;
        None when that is the prior itself (r0 = 0)."""
        if self.prior is None or self.prior.abstain is None:
            return None
        block = store.read_frames(self._feat, slice(i, i + 1), self.features_path)
        guide = block[:, self._guide_idx] if self._guide_idx is not None else None
        offset, scale = self._inputs(block)[1]
        return self.prior.abstain_output(block[:, self._inv_idx], guide, offset, scale)[0]

    def _kept(self, mask: np.ndarray, delta_gt: np.ndarray, inv_c: np.ndarray) -> np.ndarray:
        """``mask`` without the camera-surface outliers of ``outlier_ratio`` (Δgt = A/d_c - A/d_l,
        so the laser's inverse depth is ``inv_c - delta_gt``)."""
        if self.outlier_ratio <= 1:
            return mask
        inv_l = inv_c - delta_gt
        surf = mask & (inv_c > 0) & (inv_l > 0)
        ratio = np.maximum(inv_c, inv_l) / np.where(surf, np.minimum(inv_c, inv_l), 1)
        return mask & ~(surf & (ratio > self.outlier_ratio))


def split_frames(n_frames: int, val_fraction: float) -> tuple[list[int], list[int]]:
    """Training and validation frame indices of one sequence: validation = the last
    ``ceil(val_fraction * n)`` frames (a contiguous tail, so few views are shared)."""
    if not 0 <= val_fraction < 1:
        raise DataError(f"train.val_fraction must be in [0, 1), got {val_fraction}")
    n_val = int(np.ceil(val_fraction * n_frames)) if val_fraction > 0 else 0
    n_val = min(n_val, n_frames - 1)
    return list(range(n_frames - n_val)), list(range(n_frames - n_val, n_frames))


def compute_stats(sources: Sequence[SequenceFrames], frames: Sequence[Sequence[int]]) -> NormStats:
    """Mean/std per channel over the camera-valid pixels of ``frames[k]`` of ``sources[k]``."""
    if not sources:
        raise DataError("compute_stats: no training sources")
    channels = sources[0].channels
    c = len(channels)
    s1, s2, n = np.zeros(c), np.zeros(c), 0
    for src, idx in zip(sources, frames):
        if src.channels != channels:
            raise DataError(f"{src.features_path}: channels {src.channels} differ from {channels}")
        for i in idx:
            x, v = src.features(i), src.valid(i)
            sel = x[:, v].astype(np.float64)  # (C, n_valid)
            s1 += sel.sum(axis=1)
            s2 += (sel * sel).sum(axis=1)
            n += sel.shape[1]
    if n == 0:
        raise DataError("compute_stats: the training frames have no camera-valid pixel "
                        f"({[str(s.features_path) for s in sources]})")
    mean = s1 / n
    std = np.sqrt(np.maximum(s2 / n - mean * mean, 0.0))
    std[std < 1e-12] = 1.0
    return NormStats(list(channels), mean, std)


class CropDataset(Dataset):
    """Random training crops: item -> ``(x (C, h, w), delta (h, w), mask (h, w))`` tensors.

    Call :meth:`set_epoch` before each epoch (new crop offsets and mirrors).
    """

    def __init__(self, sources: Sequence[SequenceFrames], frames: Sequence[Sequence[int]],
                 stats: NormStats, crop_height: int, crop_width: int, crops_per_frame: int,
                 seed: int, hflip: bool = True) -> None:
        self.sources, self.stats = list(sources), stats
        self.items = [(k, int(i)) for k, idx in enumerate(frames) for i in idx]
        if not self.items:
            raise DataError("CropDataset: no training frames")
        for s in self.sources:
            stats.check(s.channels, str(s.features_path))
            if s.height < crop_height or s.width < crop_width:
                raise DataError(f"{s.features_path}: frames {s.height}x{s.width} smaller than the "
                                f"crop {crop_height}x{crop_width}")
        if crops_per_frame < 1:
            raise DataError(f"train.crops_per_frame must be >= 1, got {crops_per_frame}")
        self.ch, self.cw, self.k, self.seed, self.hflip = crop_height, crop_width, crops_per_frame, seed, hflip
        self._sign = np.array([-1.0 if c in MIRROR_SIGN_CHANNELS else 1.0 for c in stats.channels],
                              dtype=np.float32)[:, None, None]
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        """Draw the crop offsets and mirrors of ``epoch`` (deterministic in seed and epoch)."""
        rng = np.random.default_rng([self.seed, epoch])
        n = len(self)
        hs = np.array([self.sources[k].height for k, _ in self.items]).repeat(self.k)
        ws = np.array([self.sources[k].width for k, _ in self.items]).repeat(self.k)
        self.y0 = (rng.random(n) * (hs - self.ch + 1)).astype(int)
        self.x0 = (rng.random(n) * (ws - self.cw + 1)).astype(int)
        self.flip = (rng.random(n) < 0.5) & self.hflip

    def __len__(self) -> int:
        return len(self.items) * self.k

    def __getitem__(self, j: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        k, i = self.items[j // self.k]
        src = self.sources[k]
        y, x = self.y0[j], self.x0[j]
        win = (slice(y, y + self.ch), slice(x, x + self.cw))
        feat = self.stats.apply(src.features(i)[(slice(None), *win)])
        delta, mask = (a[win] for a in src.target(i))
        if self.flip[j]:
            feat = feat[..., ::-1] * self._sign
            delta, mask = delta[..., ::-1], mask[..., ::-1]
        return (torch.from_numpy(np.ascontiguousarray(feat, dtype=np.float32)),
                torch.from_numpy(np.ascontiguousarray(delta, dtype=np.float32)),
                torch.from_numpy(np.ascontiguousarray(mask)))


def pad_frame(x: np.ndarray, stride: int = STRIDE, mode: str = "edge") -> np.ndarray:
    """Pad ``(..., H, W)`` at the bottom/right to multiples of ``stride``."""
    h, w = x.shape[-2:]
    pad = [(0, 0)] * (x.ndim - 2) + [(0, (-h) % stride), (0, (-w) % stride)]
    return np.pad(x, pad, mode=mode) if mode == "edge" else np.pad(x, pad)


class FrameDataset(Dataset):
    """Whole frames, padded to the stride: item -> ``(x (C, Hp, Wp), delta, mask)`` tensors,
    and with a ``model.abstain`` other than the prior a fourth, what the model ships where it
    abstains as a network output (:meth:`SequenceFrames.abstain_output`), for validation.

    ``x`` is edge-padded; ``delta``/``mask`` (and the fourth) are zero-padded (padding never counts).
    """

    def __init__(self, sources: Sequence[SequenceFrames], frames: Sequence[Sequence[int]],
                 stats: NormStats) -> None:
        self.sources, self.stats = list(sources), stats
        self.items = [(k, int(i)) for k, idx in enumerate(frames) for i in idx]
        for s in self.sources:
            stats.check(s.channels, str(s.features_path))

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, j: int) -> tuple[torch.Tensor, ...]:
        k, i = self.items[j]
        src = self.sources[k]
        feat = pad_frame(self.stats.apply(src.features(i)))
        delta, mask = src.target(i)
        item = (torch.from_numpy(np.ascontiguousarray(feat, dtype=np.float32)),
                torch.from_numpy(pad_frame(delta, mode="zero")),
                torch.from_numpy(pad_frame(mask, mode="zero")))
        r0 = src.abstain_output(i)
        return item if r0 is None else (*item, torch.from_numpy(pad_frame(r0, mode="zero")))


def collate(batch: Sequence[tuple[torch.Tensor, ...]]) -> tuple[torch.Tensor, ...]:
    """Stack items with numpy (single-threaded): torch's default collate runs ``torch.stack``
    on the intra-op thread pool, which is many times slower on a busy 2-core machine. Frames of
    sequences of different image sizes (KITTI odometry 04 is 1226x370, the raw drives 1242x375)
    are padded to the batch's largest: the input edge-padded, targets and masks with zeros
    (padding never counts), as :func:`pad_frame` pads to the stride."""
    h = max(item[0].shape[-2] for item in batch)
    w = max(item[0].shape[-1] for item in batch)

    def grown(a: np.ndarray, k: int) -> np.ndarray:
        ph, pw = h - a.shape[-2], w - a.shape[-1]
        if not (ph or pw):
            return a
        widths = [(0, 0)] * (a.ndim - 2) + [(0, ph), (0, pw)]
        return np.pad(a, widths, mode="edge") if k == 0 else np.pad(a, widths)

    return tuple(torch.from_numpy(np.stack([grown(item[k].numpy(), k) for item in batch]))
                 for k in range(len(batch[0])))
