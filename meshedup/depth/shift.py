"""References that learn a little: the camera mesh shifted by one number, then filled or smoothed.

A camera reconstruction often carries a systematic error (a stereo rectification error puts
every surface about one pixel of disparity behind the laser, so its inverse depth is off by a
constant). The strongest simple method that can learn that is one number: the **surface
offset**, the median ground-truth error Δgt = A/d_c − A/d_l over the camera-surface pixels of
the *training* sequences (X ∧ camera surface). Three references use it:

- ``shifted``: the camera surface minus the offset, its holes filled by a non-learnt filler
  (``references.shift_filler``) from the shifted surface;
- ``guided``: ``shifted`` smoothed by an edge-aware guided filter (He, Sun and Tang, "Guided
  Image Filtering", ECCV 2010; OpenCV contrib's ``cv2.ximgproc.guidedFilter``) guided by the
  colour image's grey level, so that the smoothing stops at image edges;
- ``guided_fill``: ``guided`` in the holes, the shifted surface as it is (the smoothing lowers
  RMSE on real surfaces but also δ1, by 0.013-0.019 on two real drives).

The offset is checked leaving one training sequence out (``references.offset_check``,
:func:`checked_offset`): shifted by what the other sequences learnt, no training sequence's
camera-surface δ1 may fall, else the offset shrinks (to 0 if need be).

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


def surface_samples(feature_stores: Sequence[Path], gt_stores: Sequence[Path], scale: float,
                    chunk: int = 16) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per sequence, ``(inv_c, Δgt)`` (float32) over its camera-surface pixels with a laser
    reference (X ∧ camera surface) at ``scale``. StoreError naming the store on a shape mismatch."""
    grp = store.scale_group(scale)
    out: list[tuple[np.ndarray, np.ndarray]] = []
    for fs, gs in zip(feature_stores, gt_stores, strict=True):
        feats = store.open_array(store.open_group(fs, grp), "features", fs)
        gg = store.open_group(gs, grp)
        delta, mask = store.open_array(gg, "delta", gs), store.open_array(gg, "mask", gs)
        (ci,) = store.channel_index(feats, ["invdepth"], fs)
        n = feats.shape[0]
        if tuple(delta.shape) != (n, *feats.shape[2:]):
            raise store.StoreError(f"{gs}/{grp}/delta: shape {delta.shape} does not match "
                                   f"{fs}/{grp}/features {tuple(feats.shape)}")
        inv_parts, d_parts = [], []
        for s in range(0, n, chunk):
            sl = slice(s, min(s + chunk, n))
            inv_c = store.read_frames(feats, (sl, ci), fs)
            d = store.read_frames(delta, sl, gs)
            m = store.read_frames(mask, sl, gs).astype(bool) & (inv_c > 0)
            inv_parts.append(inv_c[m].astype(np.float32))
            d_parts.append(d[m].astype(np.float32))
        out.append((np.concatenate(inv_parts) if inv_parts else np.empty(0, np.float32),
                    np.concatenate(d_parts) if d_parts else np.empty(0, np.float32)))
    return out


def surface_delta1(inv_c: np.ndarray, delta: np.ndarray, offset: float, min_inv: float,
                   threshold: float) -> float:
    """δ1 (share of max(d/d_l, d_l/d) < ``threshold``) of camera-surface pixels ``inv_c`` with
    errors ``delta`` after the shift by ``-offset`` (kept at or above ``min_inv``, as
    :func:`shifted_fill`)."""
    inv_l = inv_c.astype(np.float64) - delta
    ok = inv_l > 0
    if not ok.any():
        return float("nan")
    pred = np.maximum(inv_c[ok].astype(np.float64) - offset, max(min_inv, np.finfo(np.float32).tiny))
    return float(np.mean(np.maximum(pred / inv_l[ok], inv_l[ok] / pred) < threshold))


def checked_offset(samples: Sequence[tuple[np.ndarray, np.ndarray]], shares: Sequence[float],
                   min_inv: float, threshold: float, names: Sequence[str] | None = None
                   ) -> tuple[float, dict]:
    """The surface offset of the training ``samples`` (:func:`surface_samples`), checked leaving
    one sequence out: for each candidate share ``a`` of ``shares`` (largest first) and each
    training sequence j, the other sequences' median Δgt times ``a`` is the shift j would get had
    it not been trained on; the first ``a`` that lowers no sequence's camera-surface δ1 is kept
    (none: 0). ``shares`` empty or fewer than two sequences: the pooled median, unchecked.

    A systematic error shared by every training sequence (the synthetic default's planted
    rectification error) passes at share 1; one that differs between recordings (real drives of
    two calibrations) shrinks towards 0, so the shift does not lower surface δ1 on a sequence
    like none it was learnt from. Returns ``(offset, record)`` with the median, the share and
    each held-out sequence's δ1 before and after at the chosen share."""
    names = list(names) if names is not None else [str(i) for i in range(len(samples))]
    vals = [d for _, d in samples if d.size]
    if not vals:
        raise store.StoreError(f"surface offset: no camera-surface pixel with a laser reference in {names}")
    median = float(np.median(np.concatenate(vals)))
    record: dict = {"median": median, "share": 1.0, "checked": False, "held_out": {}}
    usable = [i for i, (_, d) in enumerate(samples) if d.size]
    if not shares or len(usable) < 2:
        return median, record
    loo = {i: float(np.median(np.concatenate([samples[j][1] for j in usable if j != i]))) for i in usable}
    before = {i: surface_delta1(*samples[i], 0.0, min_inv, threshold) for i in usable}
    record.update(checked=True, share=0.0)
    for a in shares:
        after = {i: surface_delta1(*samples[i], a * loo[i], min_inv, threshold) for i in usable}
        if all(after[i] >= before[i] for i in usable):
            record["share"] = float(a)
            break
    a = record["share"]
    record["held_out"] = {names[i]: {"offset": a * loo[i], "delta1_before": before[i],
                                     "delta1_after": surface_delta1(*samples[i], a * loo[i], min_inv,
                                                                   threshold)}
                          for i in usable}
    return a * median, record


def surface_offset(feature_stores: Sequence[Path], gt_stores: Sequence[Path], scale: float,
                   shares: Sequence[float] = (), min_inv: float = 0.0, threshold: float = 1.25) -> float:
    """The surface offset (A/m) of the given sequences at ``scale`` (pass the *training*
    sequences only): their median Δgt over camera-surface pixels, checked leaving one sequence
    out with ``shares`` (:func:`checked_offset`; ``()``: the median). StoreError naming the
    store if no frame has such a pixel."""
    return surface_offset_record(feature_stores, gt_stores, scale, shares, min_inv, threshold)[0]


def surface_offset_record(feature_stores: Sequence[Path], gt_stores: Sequence[Path], scale: float,
                          shares: Sequence[float] = (), min_inv: float = 0.0, threshold: float = 1.25
                          ) -> tuple[float, dict]:
    """:func:`surface_offset` and the check's record (:func:`checked_offset`)."""
    samples = surface_samples(feature_stores, gt_stores, scale)
    if not any(d.size for _, d in samples):
        raise store.StoreError(f"surface offset: no camera-surface pixel with a laser reference in "
                               f"{[str(p) for p in feature_stores]} at scale {scale:g}")
    return checked_offset(samples, shares, min_inv, threshold, [Path(p).stem for p in feature_stores])


def held_scales(feature_stores: Sequence[Path], gt_stores: Sequence[Path],
                scales: Sequence[float]) -> list[float]:
    """The ``scales`` that every feature and ground-truth store holds a group (``s<scale>``) of."""
    def has(path: Path, grp: str) -> bool:
        return grp in store.open_group(path).group_keys()

    return [s for s in scales if all(has(p, store.scale_group(s)) for p in [*feature_stores, *gt_stores])]


def surface_offsets(feature_stores: Sequence[Path], gt_stores: Sequence[Path],
                    scales: Sequence[float], shares: Sequence[float] = (), min_inv: float = 0.0,
                    threshold: float = 1.25) -> tuple[dict[str, float], dict[str, dict]]:
    """:func:`surface_offset_record` per scale group (``s<scale>``), for the ``scales`` that every
    store was rendered at (a model trained on fewer scales carries fewer offsets): the offsets
    and the checks' records."""
    recs = {store.scale_group(s): surface_offset_record(feature_stores, gt_stores, s, shares, min_inv, threshold)
            for s in held_scales(feature_stores, gt_stores, scales)}
    return {k: v[0] for k, v in recs.items()}, {k: v[1] for k, v in recs.items()}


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
    if name == "shifted":
        return filled
    smooth = guided_frames(filled, rgb, cfg)
    return smooth if name == "guided" else np.where(np.asarray(inv_c) > 0, filled, smooth)
