"""Depth-correction metrics (the paper's Section IV-A), streamed over frames with flat memory.

Conventions (design §4):

- Inputs are *inverse-depth* images ``A/d`` (A from ``data.A``; d = camera z in metres), 0 where
  a mesh has no surface. Metrics are reported with A divided out, i.e. in 1/m (the paper's
  table uses A = 1).
- The valid set X of a frame is ``mask & (inv_gt > 0)``: the ground-truth mask of
  ``data/gt/<seq>.zarr`` (the laser mesh has a surface; paper and design §4), intersected with
  the pixels where the laser inverse depth really is positive (mask pixels without one are
  counted in ``pixels_dropped`` so an inconsistent mask is visible, never silently used).
  Holes of the camera mesh inside X count: there the uncorrected camera has no surface
  (inverse depth 0), which :func:`correct` puts at the far plane, so a hole is an error of
  about A/d_l, as it is for a user of the mesh; their number is ``pixels_camera_hole``.
- RMSE = sqrt(mean_X (1/d* - 1/d_l)^2) in 1/m; δ_k = mean_X [max(d_l/d*, d*/d_l) < thr_k].
- KITTI-style depth metrics (abs_rel, sq_rel, RMSE in metres, RMSE log) on X restricted to
  laser depths d_l <= ``depth_cap``; predicted depths are capped at ``depth_cap`` (Eigen et al.'s
  protocol).
- **Pooled** metrics pool every valid pixel of the sequence; **per-image** metrics are the mean
  over frames of each frame's metric. A frame with no valid pixel has NaN metrics (documented,
  written as ``null`` in JSON), is left out of the per-image means and counted in
  ``frames_empty``; a sequence with no valid pixel at all raises :class:`MetricsError`.

Correction: corrected inverse depth = A/d_c - Δ* (the algebra of the paper's equation; its
printed "d* = d_c - 1/Δ*" is a typo), at every pixel (A/d_c = 0 in a camera hole, so Δ* < 0
fills it). Where that is below ``min_invdepth`` (≤ 0 means "beyond infinity", 0 < x < min
means beyond the far plane), it is clamped to ``min_invdepth`` — the far plane,
A / ``render.zfar`` — and counted (``pixels_clamped``). The baseline is ``correct(inv_c, 0)``:
the camera mesh as it is, its holes at the far plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from meshedup.core.errors import InputError


class MetricsError(InputError):
    """Metrics that cannot be computed (no valid pixel, bad shapes, non-finite input)."""


# ----------------------------------------------------------------------------- correction
def correct(inv_c: np.ndarray, delta: np.ndarray, min_invdepth: float) -> tuple[np.ndarray, np.ndarray]:
    """Corrected inverse depth ``inv_c - delta``, clamped below at ``min_invdepth``.

    Args:
        inv_c: camera inverse depth A/d_c, any shape (e.g. ``(N, H, W)``), 0 = no surface.
        delta: predicted error Δ* (same shape), A/m.
        min_invdepth: smallest allowed corrected inverse depth (A / far plane), > 0.

    Returns:
        ``(corrected, clamped)``: corrected inverse depth (float32, same shape, > 0 everywhere)
        and the bool mask of pixels clamped to ``min_invdepth`` (e.g. unfilled camera holes).
    """
    inv_c = np.asarray(inv_c, dtype=np.float32)
    delta = np.asarray(delta, dtype=np.float32)
    if inv_c.shape != delta.shape:
        raise ValueError(f"inverse depth {inv_c.shape} and Δ {delta.shape} differ in shape")
    if not min_invdepth > 0:
        raise MetricsError(f"min_invdepth must be > 0, got {min_invdepth}")
    if not np.isfinite(delta).all():
        raise MetricsError(f"Δ has {int((~np.isfinite(delta)).sum())} non-finite values")
    out = (inv_c - delta).astype(np.float32)
    clamped = out < min_invdepth
    out[clamped] = np.float32(min_invdepth)
    return out, clamped


def depth_ratio(inv_pred: np.ndarray, inv_gt: np.ndarray) -> np.ndarray:
    """``max(d_l/d*, d*/d_l)`` from inverse depths (both > 0), the quantity δ_k thresholds."""
    return np.maximum(inv_pred / inv_gt, inv_gt / inv_pred)


def median_reference(inv_c: np.ndarray, kernel: int) -> np.ndarray:
    """Δ of the non-learned reference corrector: ``inv_c - median_k(inv_c)``.

    The median runs over the camera-surface pixels of each ``kernel x kernel`` window only
    (pixels without a surface neither contribute nor receive a correction), so a surface edge
    next to sky is not pulled towards 0.

    Args:
        inv_c: ``(N, H, W)`` or ``(H, W)`` camera inverse depth, 0 = no surface.
        kernel: odd window size, pixels.

    Returns:
        Δ with the shape of ``inv_c`` (float32), 0 where there is no surface.
    """
    if kernel < 1 or kernel % 2 != 1:
        raise MetricsError(f"median kernel must be odd and >= 1, got {kernel}")
    inv_c = np.asarray(inv_c, dtype=np.float32)
    if inv_c.ndim not in (2, 3):
        raise ValueError(f"inverse depth must be (H, W) or (N, H, W), got {inv_c.shape}")
    frames = inv_c[None] if inv_c.ndim == 2 else inv_c
    r = kernel // 2
    out = np.zeros_like(frames)
    for i, f in enumerate(frames):
        surface = f > 0
        if not surface.any():
            continue
        padded = np.pad(np.where(surface, f, np.nan), r, constant_values=np.nan)
        win = np.lib.stride_tricks.sliding_window_view(padded, (kernel, kernel))
        med = np.nanmedian(win[surface], axis=(-2, -1))  # only surface pixels: never all-NaN
        out[i][surface] = f[surface] - med
    return out[0] if inv_c.ndim == 2 else out


# ----------------------------------------------------------------------------- accumulation
def _keys(n_thr: int) -> list[str]:
    return ["rmse"] + [f"delta{k + 1}" for k in range(n_thr)] + ["abs_rel", "sq_rel", "rmse_m", "rmse_log"]


class Reference:
    """One frame's ground truth on one pixel set: what :meth:`MetricAccumulator.add` computes from
    the truth alone (the valid pixels X, their laser inverse and metric depths, the depth-capped
    subset and its logarithm, the per-range bins), computed once and shared by every prediction
    scored on that set.

    Args:
        inv_gt: ``(H, W)`` laser inverse depth A/d_l, 0 = no surface.
        mask: ``(H, W)`` ground-truth valid mask (bool or 0/1).
        inv_c: ``(H, W)`` camera inverse depth (to count camera holes in X), or None: then each
            prediction counts its own.
        A, depth_cap: as :class:`MetricAccumulator`.
    """

    def __init__(self, inv_gt: np.ndarray, mask: np.ndarray, inv_c: np.ndarray | None,
                 A: float, depth_cap: float) -> None:
        inv_gt = np.asarray(inv_gt)
        mask = np.asarray(mask).astype(bool)
        shapes = {inv_gt.shape, mask.shape} | ({np.shape(inv_c)} if inv_c is not None else set())
        if len(shapes) != 1 or inv_gt.ndim != 2:
            raise ValueError(f"frame arrays must share one (H, W) shape, got {sorted(shapes)}")
        self.A, self.depth_cap, self.shape = A, depth_cap, inv_gt.shape
        self.x = x = mask & (inv_gt > 0)
        gx = inv_gt[x].astype(np.float64)
        self.finite = bool(np.isfinite(gx).all())
        self.dropped = float((mask & ~x).sum())
        self.holes = None if inv_c is None else float((x & ~(np.asarray(inv_c) > 0)).sum())
        self.g = gx / A  # 1/m
        self.d_l = 1.0 / self.g
        self.cap = self.d_l <= depth_cap
        self.dl = self.d_l[self.cap]
        self.log_dl = np.log(self.dl)
        self._bins: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def bins(self, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per valid pixel: its laser-depth bin for ``edges`` and whether it falls in one."""
        key = edges.tobytes()
        if key not in self._bins:
            b = np.digitize(self.d_l, edges) - 1
            self._bins[key] = (b, (b >= 0) & (b < len(edges) - 1))
        return self._bins[key]


@dataclass
class MetricAccumulator:
    """Streams frames into pooled sums and per-frame values (memory: O(frames), not pixels).

    Args:
        A: inverse-depth scale of the inputs (inverse depth = A/d).
        thresholds: δ thresholds, e.g. (1.25, 1.25**2, 1.25**3).
        depth_cap: KITTI-style metrics use laser depths <= this, metres.
        range_edges: laser-depth bin edges for the per-range error, metres (increasing).
    """

    A: float
    thresholds: Sequence[float]
    depth_cap: float
    range_edges: Sequence[float] = ()
    _sums: dict[str, float] = field(default_factory=dict, init=False)
    _frames: list[dict[str, float]] = field(default_factory=list, init=False)
    _bins: np.ndarray = field(default=None, init=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if not self.A > 0:
            raise MetricsError(f"A must be > 0, got {self.A}")
        if not self.thresholds or any(t <= 1 for t in self.thresholds):
            raise MetricsError(f"δ thresholds must be > 1, got {list(self.thresholds)}")
        edges = np.asarray(self.range_edges, dtype=np.float64)
        if edges.size == 1 or (edges.size and np.any(np.diff(edges) <= 0)):
            raise MetricsError(f"range_edges must be increasing with >= 2 entries, got {list(edges)}")
        self._edges = edges
        n_bins = max(edges.size - 1, 0)
        # per bin: pixels, sum of squared inverse-depth error, δ1 hits
        self._bins = np.zeros((n_bins, 3), dtype=np.float64)
        for k in ("n", "sq_inv", "n_cap", "abs_rel", "sq_rel", "sq_m", "sq_log", "clamped", "dropped", "holes"):
            self._sums[k] = 0.0
        for k in range(len(self.thresholds)):
            self._sums[f"hit{k}"] = 0.0

    def add(self, inv_pred: np.ndarray, inv_gt: np.ndarray, mask: np.ndarray,
            inv_c: np.ndarray | None = None, clamped: np.ndarray | None = None) -> dict[str, float]:
        """Add one frame; returns its metrics (NaN where it has no valid pixel).

        Args:
            inv_pred: ``(H, W)`` predicted (or baseline) inverse depth A/d*.
            inv_gt: ``(H, W)`` laser inverse depth A/d_l, 0 = no surface.
            mask: ``(H, W)`` ground-truth valid mask (bool or 0/1).
            inv_c: ``(H, W)`` camera inverse depth, to count camera holes in X; default inv_pred.
            clamped: ``(H, W)`` bool, pixels whose corrected inverse depth was clamped.
        """
        return self.add_reference(inv_pred, Reference(inv_gt, mask, inv_c, self.A, self.depth_cap), clamped)

    def add_reference(self, inv_pred: np.ndarray, ref: "Reference",
                      clamped: np.ndarray | None = None) -> dict[str, float]:
        """:meth:`add` against a precomputed :class:`Reference` (the same sums, in the same order)."""
        if ref.A != self.A or ref.depth_cap != self.depth_cap:
            raise ValueError(f"reference built for A={ref.A}, depth_cap={ref.depth_cap}; this "
                               f"accumulator has A={self.A}, depth_cap={self.depth_cap}")
        inv_pred = np.asarray(inv_pred)
        if inv_pred.shape != ref.shape:
            raise ValueError(f"frame arrays must share one (H, W) shape, got "
                               f"{sorted({inv_pred.shape, ref.shape})}")
        x = ref.x
        # select, then widen: float32 -> float64 is exact, so this equals widening the frame first
        p = inv_pred[x].astype(np.float64)
        if not np.isfinite(p).all() or not ref.finite:
            raise MetricsError("non-finite inverse depth on valid pixels")
        if np.any(p <= 0):
            raise ValueError("predicted inverse depth <= 0 on valid pixels (clamp it with correct())")
        s = self._sums
        s["dropped"] += ref.dropped
        s["holes"] += ref.holes if ref.holes is not None else float((x & ~(inv_pred > 0)).sum())
        if clamped is not None:
            s["clamped"] += float((np.asarray(clamped, bool) & x).sum())
        p, g = p / self.A, ref.g  # 1/m
        n = p.size
        frame = {k: math.nan for k in _keys(len(self.thresholds))}
        frame["pixels"] = float(n)
        if n:
            sq = (p - g) ** 2
            ratio = depth_ratio(p, g)
            s["n"] += n
            s["sq_inv"] += sq.sum()
            frame["rmse"] = math.sqrt(sq.mean())
            for k, t in enumerate(self.thresholds):
                hits = float((ratio < t).sum())
                s[f"hit{k}"] += hits
                frame[f"delta{k + 1}"] = hits / n
            if ref.dl.size:
                dl = ref.dl
                ds = np.minimum(1.0 / p[ref.cap], self.depth_cap)
                err = ds - dl
                parts = {"abs_rel": np.abs(err) / dl, "sq_rel": err ** 2 / dl,
                         "sq_m": err ** 2, "sq_log": (np.log(ds) - ref.log_dl) ** 2}
                s["n_cap"] += dl.size
                for k, v in parts.items():
                    s[k] += v.sum()
                frame["abs_rel"] = float(parts["abs_rel"].mean())
                frame["sq_rel"] = float(parts["sq_rel"].mean())
                frame["rmse_m"] = math.sqrt(parts["sq_m"].mean())
                frame["rmse_log"] = math.sqrt(parts["sq_log"].mean())
            if self._bins.size:
                b, inb = ref.bins(self._edges)
                np.add.at(self._bins[:, 0], b[inb], 1.0)
                np.add.at(self._bins[:, 1], b[inb], sq[inb])
                np.add.at(self._bins[:, 2], b[inb], (ratio[inb] < self.thresholds[0]).astype(float))
        self._frames.append(frame)
        return frame

    @property
    def pixels(self) -> int:
        """Valid pixels added so far."""
        return int(self._sums["n"])

    def result(self) -> dict[str, Any]:
        """Pooled and per-image metrics; MetricsError if no frame had a valid pixel."""
        s, keys = self._sums, _keys(len(self.thresholds))
        n_frames = len(self._frames)
        if s["n"] == 0:
            raise MetricsError(f"no valid pixel in any of {n_frames} frame(s): metrics undefined")
        pooled: dict[str, float] = {"rmse": math.sqrt(float(s["sq_inv"]) / s["n"])}
        for k in range(len(self.thresholds)):
            pooled[f"delta{k + 1}"] = s[f"hit{k}"] / s["n"]
        nc = s["n_cap"]
        pooled.update({
            "abs_rel": float(s["abs_rel"] / nc) if nc else math.nan,
            "sq_rel": float(s["sq_rel"] / nc) if nc else math.nan,
            "rmse_m": math.sqrt(s["sq_m"] / nc) if nc else math.nan,
            "rmse_log": math.sqrt(s["sq_log"] / nc) if nc else math.nan,
        })
        per_image = {}
        for k in keys:
            vals = [f[k] for f in self._frames if not math.isnan(f[k])]
            per_image[k] = float(np.mean(vals)) if vals else math.nan
        per_range = []
        for i, (n, sq, hit) in enumerate(self._bins):
            per_range.append({"lo_m": float(self._edges[i]), "hi_m": float(self._edges[i + 1]),
                              "pixels": int(n), "rmse": math.sqrt(sq / n) if n else math.nan,
                              "delta1": hit / n if n else math.nan})
        return {
            "pooled": pooled, "per_image": per_image, "per_range": per_range,
            "pixels": int(s["n"]), "pixels_capped": int(nc), "pixels_clamped": int(s["clamped"]),
            "pixels_dropped": int(s["dropped"]), "pixels_camera_hole": int(s["holes"]),
            "frames": n_frames,
            "frames_empty": sum(1 for f in self._frames if f["pixels"] == 0),
        }

    def frame_values(self) -> list[dict[str, float]]:
        """Per-frame metrics in the order added (NaN for frames without valid pixels)."""
        return [dict(f) for f in self._frames]


def nan_to_none(obj: Any) -> Any:
    """Replace NaN floats by None (JSON ``null``), recursively, for strict JSON readers (DVC)."""
    if isinstance(obj, dict):
        return {k: nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [nan_to_none(v) for v in obj]
    if isinstance(obj, float) and math.isnan(obj):
        return None
    return obj
