"""Scoring of many correctors on the pixel sets that tell correcting from hole filling.

For every corrector (its corrected inverse depth and clamp mask, per frame) a
:class:`Scoreboard` keeps one :class:`meshedup.depth.metrics.MetricAccumulator` per pixel set:

- against the laser (the paper's reference), on the valid set X = laser surface (the ground-
  truth mask), split into ``surface`` = X ∧ camera surface and ``holes`` = X ∧ camera hole
  (the two partition X; a test checks it);
- against the **true scene** (synthetic data, :mod:`meshedup.targets.truth`), on ``truth`` = X ∧ truth
  surface ∧ not a moving car (the truth lacks those), split the same way
  (``truth_surface``, ``truth_holes``); the laser itself is scored there too, as the floor;
- ``fill_no_reference``: of the pixels without a laser surface, the fraction where the corrector
  puts a surface (corrected inverse depth above the far plane); with the truth, the same on the
  pixels where the truth has no surface either (sky: every fill there is wrong) and where it has
  one (beyond the laser's range: a fill there can be right).

``shares`` gives each laser set's share of the baseline's squared error (where the error is).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from meshedup.depth.metrics import MetricAccumulator, Reference

LASER_SETS = ("all", "surface", "holes")
TRUTH_SETS = ("truth", "truth_surface", "truth_holes")
LASER_NAME = "laser"
"""The laser reconstruction, scored against the truth only (the floor of the truth table)."""


class Scoreboard:
    """Accumulates every corrector on every set, frame by frame (memory: O(frames)).

    Args:
        names: correctors, in report order.
        A, thresholds, depth_cap, range_edges: as :class:`MetricAccumulator` (the per-range
            error is kept for the ``all`` set only).
        truth: whether truth frames will be given (adds the truth sets and the laser row).
    """

    def __init__(self, names: Sequence[str], A: float, thresholds: Sequence[float], depth_cap: float,
                 range_edges: Sequence[float] = (), truth: bool = False) -> None:
        self.names, self.truth = list(names), truth
        self.A, self.depth_cap = A, depth_cap
        self.acc: dict[str, dict[str, MetricAccumulator]] = {}
        for n in self.names:
            self.acc[n] = {s: MetricAccumulator(A, thresholds, depth_cap, range_edges if s == "all" else ())
                           for s in LASER_SETS}
            if truth:
                self.acc[n].update({s: MetricAccumulator(A, thresholds, depth_cap) for s in TRUTH_SETS})
        if truth:
            self.acc[LASER_NAME] = {s: MetricAccumulator(A, thresholds, depth_cap) for s in TRUTH_SETS}
        # fill_no_reference counts per corrector: no-laser pixels, filled; truth-empty, filled;
        # truth-surface (no laser), filled
        self.fills = {n: np.zeros(6) for n in self.names}

    def add(self, preds: Mapping[str, tuple[np.ndarray, np.ndarray]], inv_c: np.ndarray,
            inv_l: np.ndarray, mask: np.ndarray, min_invdepth: float,
            inv_t: np.ndarray | None = None, dynamic: np.ndarray | None = None) -> None:
        """Add one frame (all ``(H, W)``): ``preds[name] = (corrected inverse depth, clamped)``."""
        surface = inv_c > 0
        x = mask.astype(bool) & (inv_l > 0)
        laser_sets = {"all": x, "surface": x & surface, "holes": x & ~surface}
        no_ref = ~x
        t_sets: dict[str, np.ndarray] = {}
        if self.truth:
            if inv_t is None or dynamic is None:
                raise ValueError("Scoreboard(truth=True).add needs inv_t and dynamic")
            static = ~dynamic.astype(bool)
            t = x & (inv_t > 0) & static
            t_sets = {"truth": t, "truth_surface": t & surface, "truth_holes": t & ~surface}
            t_empty, t_has = no_ref & (inv_t <= 0) & static, no_ref & (inv_t > 0) & static
        # each set's ground truth is prepared once and shared by every corrector (and the laser)
        refs = {s: Reference(inv_l, m, inv_c, self.A, self.depth_cap) for s, m in laser_sets.items()}
        refs.update({s: Reference(inv_t, m, inv_c, self.A, self.depth_cap) for s, m in t_sets.items()})
        for s in t_sets:
            self.acc[LASER_NAME][s].add_reference(inv_l, refs[s])
        for n in self.names:
            inv, clamped = preds[n]
            for s, ref in refs.items():
                self.acc[n][s].add_reference(inv, ref, clamped)
            filled = (inv > min_invdepth) & ~clamped
            f = self.fills[n]
            f[0] += no_ref.sum()
            f[1] += (no_ref & filled).sum()
            if self.truth:
                f[2] += t_empty.sum()
                f[3] += (t_empty & filled).sum()
                f[4] += t_has.sum()
                f[5] += (t_has & filled).sum()

    def result(self) -> dict[str, Any]:
        """``{name: {set: MetricAccumulator.result()}}``, ``fill_no_reference`` and ``shares``."""
        # the whole set X must have pixels (MetricsError otherwise); its parts may be empty (None)
        out: dict[str, Any] = {n: {s: a.result() if s == "all" or a.pixels else None for s, a in sets.items()}
                               for n, sets in self.acc.items()}
        fills = {}
        for n, (nr, nrf, te, tef, th, thf) in self.fills.items():
            e: dict[str, Any] = {"pixels": int(nr), "filled_fraction": float(nrf / nr) if nr else float("nan")}
            if self.truth:
                e.update(truth_empty_pixels=int(te), filled_where_truth_empty=float(tef / te) if te else float("nan"),
                         truth_surface_pixels=int(th), filled_where_truth_surface=float(thf / th) if th else float("nan"))
            fills[n] = e
        shares = {}
        if "baseline" in out:
            b = out["baseline"]
            total = b["all"]["pooled"]["rmse"] ** 2 * b["all"]["pixels"]
            for s in ("surface", "holes"):
                r = b[s]
                sq = r["pooled"]["rmse"] ** 2 * r["pixels"] if r is not None else 0.0
                shares[s] = {"pixel_share": (r["pixels"] if r else 0) / b["all"]["pixels"],
                             "baseline_sq_error_share": sq / total if total > 0 else float("nan")}
        return {"correctors": out, "fill_no_reference": fills, "shares": shares}
