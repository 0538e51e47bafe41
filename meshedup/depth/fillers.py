"""Non-learnt hole fillers: the references a learnt corrector has to beat.

Each filler maps one camera inverse-depth image ``A/d_c`` (``(H, W)``, 0 = no surface) to a
filled image of the same shape: **surface pixels are returned unchanged**, holes get an inverse
depth > 0 wherever the filler can make one up (a frame without any surface stays 0). They are
the strongest simple methods that do the network's job on holes, so the evaluation scores them
beside it (:mod:`meshedup.eval.evaluate`), and one of them can be the network's starting point
(``model.prior``, :mod:`meshedup.learn.prior`).

- ``nearest``: each hole pixel takes the value of the nearest surface pixel (Euclidean, scipy's
  exact distance transform).
- ``inpaint``: OpenCV's Navier-Stokes inpainting (Bertalmio et al. 2001, ``cv2.INPAINT_NS``) of
  the inverse-depth image, radius ``references.inpaint_radius``. (OpenCV's Telea method was
  tried first: on float images whose holes touch the image border it returns values outside
  the data, -0.78 to 2.03 on a constant 0.5 image; ``tests/test_references.py`` keeps the case.)
- ``ipbasic``: the morphological depth completion of Ku, Harakeh and Waslander, "In Defense of
  Classical Image Processing: Fast Depth Completion on the CPU" (CRV 2018), the classical KITTI
  depth-completion baseline, applied to the camera depth: invert (``max_depth - d``, so a
  dilation prefers the nearer surface), diamond dilation, closing, small-hole dilation fill,
  top extension, large-hole dilation fill, median blur; its values are used on holes only.

None of them knows where the laser (or the truth) has a surface, so they also fill sky; the
evaluation reports how often (``fill_no_reference``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from meshedup.core.config import FILLER_NAMES, ReferencesConfig
from meshedup.core.errors import InputError

Filler = Callable[[np.ndarray, ReferencesConfig, float], np.ndarray]


class FillerError(InputError):
    """A filler got an image it cannot fill (wrong shape, non-finite or negative values)."""


def _check(inv_c: np.ndarray) -> np.ndarray:
    inv_c = np.asarray(inv_c, dtype=np.float32)
    if inv_c.ndim != 2:
        raise ValueError(f"filler: inverse depth must be (H, W), got shape {inv_c.shape}")
    if not np.isfinite(inv_c).all() or (inv_c < 0).any():
        raise ValueError("filler: inverse depth must be finite and >= 0 (0 = no surface)")
    return inv_c


def nearest_fill(inv_c: np.ndarray, cfg: ReferencesConfig, A: float = 1.0) -> np.ndarray:
    """Each hole takes the inverse depth of the nearest surface pixel (ties: scipy's order)."""
    from scipy.ndimage import distance_transform_edt

    inv_c = _check(inv_c)
    surface = inv_c > 0
    if surface.all() or not surface.any():
        return inv_c.copy()
    idx = distance_transform_edt(~surface, return_distances=False, return_indices=True)
    return inv_c[idx[0], idx[1]]


def inpaint_fill(inv_c: np.ndarray, cfg: ReferencesConfig, A: float = 1.0) -> np.ndarray:
    """OpenCV Navier-Stokes inpainting of the holes (float32 inverse depth)."""
    import cv2

    inv_c = _check(inv_c)
    surface = inv_c > 0
    if surface.all() or not surface.any():
        return inv_c.copy()
    out = cv2.inpaint(inv_c, (~surface).astype(np.uint8), float(cfg.inpaint_radius), cv2.INPAINT_NS)
    out = np.where(surface, inv_c, np.maximum(out, 0)).astype(np.float32)
    return out


def _kernel(size: int, what: str, diamond: bool = False) -> np.ndarray:
    if size < 1 or size % 2 != 1:
        raise FillerError(f"references.{what} must be an odd size >= 1, got {size}")
    if not diamond:
        return np.ones((size, size), np.uint8)
    r = size // 2
    y, x = np.mgrid[-r:r + 1, -r:r + 1]
    return (np.abs(x) + np.abs(y) <= r).astype(np.uint8)


def ipbasic_fill(inv_c: np.ndarray, cfg: ReferencesConfig, A: float = 1.0) -> np.ndarray:
    """IP-Basic (Ku et al. 2018) completion of the camera depth, used on holes only."""
    import cv2
    from scipy.ndimage import median_filter

    inv_c = _check(inv_c)
    surface = inv_c > 0
    if surface.all() or not surface.any():
        return inv_c.copy()
    dmax = float(cfg.ipbasic_max_depth)
    depth = np.zeros_like(inv_c)
    depth[surface] = np.minimum(A / inv_c[surface], dmax * (1 - 1e-6))
    inv = np.where(surface, dmax - depth, 0).astype(np.float32)   # > 0 on surface, 0 empty
    inv = cv2.dilate(inv, _kernel(cfg.ipbasic_dilate, "ipbasic_dilate", diamond=True))
    inv = cv2.morphologyEx(inv, cv2.MORPH_CLOSE, _kernel(cfg.ipbasic_close, "ipbasic_close"))
    empty = inv <= 0
    inv[empty] = cv2.dilate(inv, _kernel(cfg.ipbasic_small_fill, "ipbasic_small_fill"))[empty]
    if cfg.ipbasic_extend_top:
        filled = inv > 0
        top = filled.argmax(0)                                 # first filled row per column
        above = (np.arange(inv.shape[0])[:, None] < top[None, :]) & filled.any(0)[None, :]
        inv = np.where(above, inv[top, np.arange(inv.shape[1])][None, :], inv).astype(np.float32)
    empty = inv <= 0
    inv[empty] = cv2.dilate(inv, _kernel(cfg.ipbasic_large_fill, "ipbasic_large_fill"))[empty]
    if cfg.ipbasic_median > 1:
        _kernel(cfg.ipbasic_median, "ipbasic_median")
        blurred = median_filter(inv, size=int(cfg.ipbasic_median), mode="nearest")
        keep = inv > 0
        inv[keep] = blurred[keep]
    out = inv_c.copy()
    hole_filled = ~surface & (inv > 0)
    out[hole_filled] = A / (dmax - inv[hole_filled])
    return out


FILLERS: dict[str, Filler] = {"nearest": nearest_fill, "inpaint": inpaint_fill, "ipbasic": ipbasic_fill}
"""Filler name (``references.fillers``, ``model.prior``) -> function; its keys are the config's
``FILLER_NAMES`` (tests/test_references.py checks both lists agree)."""


def fill(name: str, inv_c: np.ndarray, cfg: ReferencesConfig, A: float = 1.0) -> np.ndarray:
    """Fill ``(H, W)`` or ``(N, H, W)`` camera inverse depth with the filler ``name``."""
    if name not in FILLERS:
        raise FillerError(f"unknown filler '{name}'; known: {sorted(FILLERS)}")
    f = FILLERS[name]
    inv_c = np.asarray(inv_c, dtype=np.float32)
    if inv_c.ndim == 3:
        return np.stack([f(x, cfg, A) for x in inv_c]) if len(inv_c) else inv_c.copy()
    return f(inv_c, cfg, A)
