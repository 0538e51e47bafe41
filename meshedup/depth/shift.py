"""References that learn a little: the camera mesh shifted by one number, then filled or smoothed.

A camera reconstruction often carries a systematic error (a stereo rectification error puts
every surface about one pixel of disparity behind the laser, so its inverse depth is off by a
constant). The strongest simple method that can learn that is one number: the **surface
offset**, the median ground-truth error Δgt = A/d_c − A/d_l over the camera-surface pixels of
the *training* sequences (X ∧ camera surface). Two references use it:

- ``shifted``: the camera surface minus the offset, its holes filled by a non-learnt filler
  (``references.shift_filler``) from the shifted surface;
- ``guided``: ``shifted`` smoothed by an edge-aware guided filter (He, Sun and Tang, "Guided
  Image Filtering", ECCV 2010; OpenCV contrib's ``cv2.ximgproc.guidedFilter``) guided by the
  colour image's grey level, so that the smoothing stops at image edges.

A network that only matches these has learnt one number; the report scores both beside it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from meshedup.core import store
from meshedup.core.config import LEARNT_REFERENCE_NAMES, ReferencesConfig
from meshedup.depth.fillers import fill

LEARNT_REFERENCES = LEARNT_REFERENCE_NAMES
"""Corrector names of the one-number references, in report order."""


def surface_offset(feature_stores: Sequence[Path], gt_stores: Sequence[Path], scale: float,
                   chunk: int = 16) -> float:
    """Median Δgt (A/m) over the camera-surface pixels of every frame of the given sequences at
    ``scale`` (pass the *training* sequences only). StoreError naming the store if no frame has
    such a pixel."""
    grp = store.scale_group(scale)
    parts: list[np.ndarray] = []
    for fs, gs in zip(feature_stores, gt_stores, strict=True):
        feats = store.open_array(store.open_group(fs, grp), "features", fs)
        gg = store.open_group(gs, grp)
        delta, mask = store.open_array(gg, "delta", gs), store.open_array(gg, "mask", gs)
        (ci,) = store.channel_index(feats, ["invdepth"], fs)
        n = feats.shape[0]
        if tuple(delta.shape) != (n, *feats.shape[2:]):
            raise store.StoreError(f"{gs}/{grp}/delta: shape {delta.shape} does not match "
                                   f"{fs}/{grp}/features {tuple(feats.shape)}")
        for s in range(0, n, chunk):
            sl = slice(s, min(s + chunk, n))
            inv_c = store.read_frames(feats, (sl, ci), fs)
            d = store.read_frames(delta, sl, gs)
            m = store.read_frames(mask, sl, gs).astype(bool) & (inv_c > 0)
            parts.append(d[m].astype(np.float64))
    vals = np.concatenate(parts) if parts else np.empty(0)
    if not vals.size:
        raise store.StoreError(f"surface offset: no camera-surface pixel with a laser reference in "
                               f"{[str(p) for p in feature_stores]} at scale {scale:g}")
    return float(np.median(vals))


def held_scales(feature_stores: Sequence[Path], gt_stores: Sequence[Path],
                scales: Sequence[float]) -> list[float]:
    """The ``scales`` that every feature and ground-truth store holds a group (``s<scale>``) of."""
    def has(path: Path, grp: str) -> bool:
        return grp in store.open_group(path).group_keys()

    return [s for s in scales if all(has(p, store.scale_group(s)) for p in [*feature_stores, *gt_stores])]


def surface_offsets(feature_stores: Sequence[Path], gt_stores: Sequence[Path],
                    scales: Sequence[float]) -> dict[str, float]:
    """:func:`surface_offset` per scale group (``s<scale>``), for the ``scales`` that every store
    was rendered at (a model trained on fewer scales carries fewer offsets)."""
    return {store.scale_group(s): surface_offset(feature_stores, gt_stores, s)
            for s in held_scales(feature_stores, gt_stores, scales)}


def shifted_fill(inv_c: np.ndarray, offset: float, cfg: ReferencesConfig, A: float,
                 min_inv: float) -> np.ndarray:
    """``(N, H, W)`` or ``(H, W)`` camera inverse depth with its surface shifted by ``-offset``
    (kept at or above the far plane ``min_inv``, so no surface pixel becomes a hole) and its
    holes filled by ``cfg.shift_filler`` from the shifted surface."""
    inv_c = np.asarray(inv_c, np.float32)
    surf = inv_c > 0
    shifted = np.where(surf, np.maximum(inv_c - np.float32(offset), np.float32(min_inv)),
                       np.float32(0)).astype(np.float32)
    return fill(cfg.shift_filler, shifted, cfg, A)


def guided_smooth(filled: np.ndarray, rgb: np.ndarray, cfg: ReferencesConfig) -> np.ndarray:
    """Edge-aware smoothing of a filled ``(H, W)`` inverse depth guided by the grey level of
    ``(H, W, 3)`` colour in 0..1 (``cfg.guided_radius`` pixels, regularisation ``cfg.guided_eps``
    in grey units²)."""
    import cv2

    if not hasattr(cv2, "ximgproc"):
        raise RuntimeError("cv2.ximgproc is missing: install opencv-contrib-python-headless "
                           "(pyproject.toml pins it) instead of opencv-python-headless")
    filled = np.ascontiguousarray(filled, np.float32)
    rgb = np.ascontiguousarray(rgb, np.float32)
    if rgb.shape != (*filled.shape, 3):
        raise ValueError(f"guide {rgb.shape} is not the (H, W, 3) colour of depth {filled.shape}")
    # a grey guide: OpenCV's three-channel guided filter smears edges where the colour channels
    # are (nearly) collinear, as they are in street images (tests/test_shift.py)
    guide = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    out = cv2.ximgproc.guidedFilter(guide, filled, int(cfg.guided_radius), float(cfg.guided_eps))
    # the smoother may not put surface where the filled image had none (frames without surface)
    return np.where(filled > 0, np.maximum(out, 0), 0).astype(np.float32)


def guided_frames(filled: np.ndarray, rgb: np.ndarray | None, cfg: ReferencesConfig) -> np.ndarray:
    """:func:`guided_smooth` of each of ``(N, H, W)`` filled inverse depths, guided by the frames'
    colour ``rgb`` ``(N, 3, H, W)`` (a feature store's ``rgb`` channels; clipped to 0..1)."""
    if rgb is None or np.shape(rgb) != (len(filled), 3, *np.shape(filled)[1:]):
        raise ValueError(f"guided: colour must be (N, 3, H, W) for depth {np.shape(filled)}, "
                         f"got {None if rgb is None else np.shape(rgb)}")
    return np.stack([guided_smooth(f, np.moveaxis(c, 0, -1).clip(0, 1), cfg) for f, c in zip(filled, rgb)])


def learnt_reference(name: str, inv_c: np.ndarray, rgb: np.ndarray | None, offset: float,
                     cfg: ReferencesConfig, A: float, min_inv: float) -> np.ndarray:
    """The one-number reference ``name`` (``shifted`` or ``guided``) of ``(N, H, W)`` camera
    inverse depth; ``guided`` needs ``rgb`` (:func:`guided_frames`). The evaluation's references
    are the same functions."""
    if name not in LEARNT_REFERENCES:
        raise ValueError(f"unknown one-number reference '{name}'; known: {list(LEARNT_REFERENCES)}")
    filled = shifted_fill(inv_c, offset, cfg, A, min_inv)
    return filled if name == "shifted" else guided_frames(filled, rgb, cfg)
