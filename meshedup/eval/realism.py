"""Realism: the camera-mesh error statistics of two datasets, side by side.

The same statistics of the uncorrected camera mesh against the laser mesh, computed from a
feature store and its ground-truth store at one scale, frame by frame:

- ``hole_share``: share of the laser-surface pixels X where the camera mesh has no surface;
- ``surface_rmse`` (1/m, A divided out) and ``surface_delta1`` on the camera-surface pixels of X;
- the Δgt quantiles ``delta_p10/p50/p90`` on those pixels (1/m) and a pooled Δgt histogram;
- all three by laser depth (``evaluate.range_edges``);
- near depth edges and away from them: a laser-surface pixel whose 4-neighbour's laser depth
  differs by more than ``realism.edge_ratio``, dilated by ``realism.edge_px`` pixels.

:func:`compare` puts a training dataset (synthetic) beside a real one: a statistic is
*within* when the training data's median of per-frame values lies between the real data's
per-frame quantiles ``realism.spread``. Pooled values (all pixels of all frames) are given too.

The real drive itself is the sequence ``realism.sequence``, built by the data stages.
:func:`seen_in_training` names a model's training sequences that hold frames of that drive, so
that a transfer score on frames a model was trained on is marked as such.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
from scipy import ndimage

from meshedup.core import store
from meshedup.core.config import Params, RealismConfig, sequence_input, training_sequences
from meshedup.eval.evaluate import open_scale


def seen_in_training(params: Params, fold: str, frames: int) -> list[str]:
    """The training sequences of ``fold``'s model (every training sequence but the fold) that
    take a frame of the realism drive, whose sequence holds ``frames`` frames from
    ``realism.first`` on: a ``kitti_raw`` input of the same drive folder
    (``<date>_drive_XXXX_sync``, wherever it lies) whose frames ``first, first + step, ...,
    last`` meet that range. Each entry reads ``"<seq> (frames a..b)"``, the shared frames'
    first and last. An odometry sequence cut from a raw drive (odometry 04 is raw
    2011_09_30_drive_0016) is not recognised: KITTI names them apart."""
    real = sequence_input(params, params.realism.sequence)
    name = Path(real.drive).name
    r_lo, r_hi = real.first, real.first + frames - 1
    seen = []
    for s in training_sequences(params):
        if s == fold:
            continue
        t = sequence_input(params, s)
        if t.source != "kitti_raw" or Path(t.drive).name != name:
            continue
        lo = t.first + -(-max(0, r_lo - t.first) // t.step) * t.step  # first taken frame >= r_lo
        hi = r_hi if t.last is None else min(t.last, r_hi)
        if lo <= hi:
            seen.append(f"{s} (frames {lo}..{t.first + (hi - t.first) // t.step * t.step})")
    return seen


def depth_edges(inv_l: np.ndarray, laser: np.ndarray, ratio: float, grow_px: int) -> np.ndarray:
    """``(H, W)`` bool: laser-surface pixels within ``grow_px`` of a depth discontinuity.

    A pixel is on an edge when it and a 4-neighbour both have a laser surface and their depths
    differ by more than ``ratio`` (``max(d_p/d_q, d_q/d_p) > ratio``).
    """
    inv = np.where(laser, inv_l, np.nan).astype(np.float64)
    edge = np.zeros(inv.shape, bool)
    for a, b in ((inv[1:, :], inv[:-1, :]), (inv[:, 1:], inv[:, :-1])):
        with np.errstate(invalid="ignore", divide="ignore"):
            jump = np.maximum(a / b, b / a) > ratio  # NaN (no laser) compares False
        if a.shape[0] < inv.shape[0]:
            edge[1:, :] |= jump
            edge[:-1, :] |= jump
        else:
            edge[:, 1:] |= jump
            edge[:, :-1] |= jump
    if grow_px > 0 and edge.any():
        edge = ndimage.binary_dilation(edge, iterations=grow_px)
    return edge & laser


class FrameStats:
    """Per-frame statistics and pooled sums of one dataset (see the module docstring)."""

    def __init__(self, A: float, range_edges: Sequence[float], cfg: RealismConfig,
                 threshold: float) -> None:
        self.A, self.cfg, self.threshold = float(A), cfg, float(threshold)
        self.range_edges = [float(e) for e in range_edges]
        self.delta_edges = np.asarray(cfg.delta_edges, np.float64)
        self.per_frame: dict[str, list[float]] = {}
        self.sums: dict[str, np.ndarray] = {}
        self.hist = np.zeros(len(self.delta_edges) - 1, np.int64)
        self.frames = 0

    def _set(self, name: str, x: np.ndarray, surface: np.ndarray, err: np.ndarray,
             ratio: np.ndarray) -> None:
        """Hole share, surface RMSE and δ1 of pixel set ``x`` (bool) into ``name``_*."""
        n_x, s = int(x.sum()), x & surface
        n_s = int(s.sum())
        sq, good = float(np.sum(err[s] ** 2)), int(np.sum(ratio[s] < self.threshold))
        frame = {"hole_share": (n_x - n_s) / n_x if n_x else np.nan,
                 "surface_rmse": np.sqrt(sq / n_s) if n_s else np.nan,
                 "surface_delta1": good / n_s if n_s else np.nan}
        for k, v in frame.items():
            self.per_frame.setdefault(f"{name}{k}", []).append(float(v))
        self.sums[name] = self.sums.get(name, np.zeros(4)) + (n_x, n_s, sq, good)

    def add(self, inv_c: np.ndarray, inv_l: np.ndarray, mask: np.ndarray) -> None:
        """Add one frame: camera and laser inverse depth (A/m, 0 = no surface), laser mask."""
        laser = mask.astype(bool) & (inv_l > 0)
        surface = inv_c > 0
        err = np.zeros(inv_c.shape, np.float64)
        ratio = np.full(inv_c.shape, np.inf)
        both = laser & surface
        err[both] = (inv_c[both].astype(np.float64) - inv_l[both]) / self.A
        ratio[both] = np.maximum(inv_c[both] / inv_l[both], inv_l[both] / inv_c[both])
        self._set("", laser, surface, err, ratio)
        d = np.zeros(inv_l.shape, np.float64)
        d[laser] = self.A / inv_l[laser]
        for lo, hi in zip(self.range_edges, self.range_edges[1:]):
            self._set(f"range_{lo:g}_{hi:g}m/", laser & (d >= lo) & (d < hi), surface, err, ratio)
        near = depth_edges(inv_l, laser, self.cfg.edge_ratio, self.cfg.edge_px)
        self._set("near_edges/", near, surface, err, ratio)
        self._set("away_from_edges/", laser & ~near, surface, err, ratio)
        e = err[both]
        q = np.quantile(e, (0.1, 0.5, 0.9)) if e.size else np.full(3, np.nan)
        for k, v in zip(("delta_p10", "delta_p50", "delta_p90"), q):
            self.per_frame.setdefault(k, []).append(float(v))
        self.hist += np.histogram(np.clip(e, self.delta_edges[0], self.delta_edges[-1]),
                                  bins=self.delta_edges)[0]
        self.frames += 1

    def pooled(self) -> dict[str, float]:
        """Each statistic over all pixels of all frames (the Δgt quantiles: per-frame median)."""
        out: dict[str, float] = {}
        for name, (n_x, n_s, sq, good) in self.sums.items():
            out[f"{name}hole_share"] = (n_x - n_s) / n_x if n_x else float("nan")
            out[f"{name}surface_rmse"] = float(np.sqrt(sq / n_s)) if n_s else float("nan")
            out[f"{name}surface_delta1"] = good / n_s if n_s else float("nan")
        for k in ("delta_p10", "delta_p50", "delta_p90"):
            out[k] = _nanquantile(self.per_frame.get(k, []), 0.5)
        return out

    def result(self) -> dict[str, Any]:
        """JSON-ready: frames, pooled values, per-frame values, the Δgt histogram."""
        total = int(self.hist.sum())
        return {"frames": self.frames, "pooled": self.pooled(), "per_frame": self.per_frame,
                "delta_histogram": {"edges_per_m": self.delta_edges.tolist(), "counts": self.hist.tolist(),
                                    "share": (self.hist / total).tolist() if total else None}}


def _nanquantile(values: Iterable[float], q: float) -> float:
    a = np.asarray(list(values), np.float64)
    a = a[np.isfinite(a)]
    return float(np.quantile(a, q)) if a.size else float("nan")


def dataset_stats(stores: Sequence[tuple[Path, Path]], scale: float, params: Params) -> dict[str, Any]:
    """Statistics of the (feature store, ground-truth store) pairs at ``scale``, pooled over
    their frames (StoreError naming a store that lacks the scale or its arrays)."""
    fs = FrameStats(params.data.A, params.evaluate.range_edges, params.realism,
                    params.evaluate.thresholds[0])  # δ1's threshold
    for features, gt in stores:
        inp = open_scale(features, gt, scale)
        ci = {c: i for i, c in enumerate(inp.channels)}
        for start in range(0, inp.n, params.evaluate.batch_frames):
            sl = slice(start, min(start + params.evaluate.batch_frames, inp.n))
            feats = store.read_frames(inp.features, sl, features)
            mask = store.read_frames(inp.mask, sl, gt)
            for j in range(feats.shape[0]):
                fs.add(feats[j, ci["invdepth"]], feats[j, ci["laser_invdepth"]], mask[j])
    return {"stores": [str(f) for f, _ in stores], **fs.result()}


def compare(train: dict[str, Any], real: dict[str, Any], spread: Sequence[float]) -> list[dict[str, Any]]:
    """One row per statistic: the training data's per-frame median and pooled value, the real
    data's pooled value and per-frame spread, and whether the former lies within the latter."""
    rows = []
    lo_q, hi_q = spread
    for key, values in real["per_frame"].items():
        lo, hi = _nanquantile(values, lo_q), _nanquantile(values, hi_q)
        t = _nanquantile(train["per_frame"].get(key, []), 0.5)
        within = bool(np.isfinite([lo, hi, t]).all() and lo <= t <= hi)
        rows.append({"statistic": key, "train_median": t, "train_pooled": train["pooled"].get(key),
                     "real_pooled": real["pooled"].get(key), "real_lo": lo, "real_hi": hi,
                     "within": within})
    return rows


def transfer_row(metrics: dict[str, Any], scale_key: str) -> dict[str, Any]:
    """Baseline, fillers and corrected of one model's evaluation on the real drive, on X and on
    its camera-surface and camera-hole pixels (from :func:`meshedup.eval.evaluate.evaluate_fold`)."""
    res = metrics[scale_key]
    names = [k for k in res if isinstance(res[k], dict) and "pooled" in res[k] and k != "zero"]
    out: dict[str, Any] = {}
    for k in names:
        sets = res["sets"].get(k, {})
        out[k] = {"all": {m: res[k]["pooled"][m] for m in ("rmse", "delta1")},
                  **{s: (None if sets.get(s) is None else {m: sets[s][m] for m in ("rmse", "delta1", "pixels")})
                     for s in ("surface", "holes")}}
    out["strongest_reference"] = res.get("strongest_reference")
    out["abstains"] = (metrics.get("model") or {}).get("abstains")
    return out


def _f(v: Any, nd: int = 4) -> str:
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{nd}f}"


def markdown(result: dict[str, Any]) -> list[str]:
    """The realism section of the report: the comparison table and the transfer rows."""
    t, r = result["train"], result["real"]
    lo, hi = result["spread"]
    lines = [f"## Realism: training data against a real drive (scale {result['scale']:g})", "",
             f"Training data: {t['frames']} frames of {', '.join(result['train_sequences'])} "
             f"(`data.source: {result['train_source']}`). Real: {r['frames']} frames of "
             f"`{result['drive']}` (KITTI raw, camera truncation {result['camera_sdf_trunc']:g} m). "
             f"Uncorrected camera mesh against the laser mesh. *within*: the training data's median "
             f"of per-frame values lies between the real frames' {lo:.0%} and {hi:.0%} quantiles.", "",
             "| statistic | training (median of frames) | training (pooled) | real (pooled) | "
             f"real {lo:.0%}–{hi:.0%} of frames | within |", "| --- | --- | --- | --- | --- | --- |"]
    for row in result["comparison"]:
        lines.append(f"| {row['statistic']} | {_f(row['train_median'])} | {_f(row['train_pooled'])} | "
                     f"{_f(row['real_pooled'])} | {_f(row['real_lo'])}–{_f(row['real_hi'])} | "
                     f"{'yes' if row['within'] else '**no**'} |")
    n_in = sum(r_["within"] for r_ in result["comparison"])
    lines += ["", f"{n_in} of {len(result['comparison'])} statistics within.", ""]
    h_t, h_r = t["delta_histogram"], r["delta_histogram"]
    if h_t["share"] and h_r["share"]:
        e = h_t["edges_per_m"]
        lines += ["Δgt on camera-surface pixels (1/m), share of pixels per bin:", "",
                  "| bin | training | real |", "| --- | --- | --- |"]
        for i, (a, b) in enumerate(zip(h_t["share"], h_r["share"])):
            lines.append(f"| {e[i]:g} to {e[i + 1]:g} | {a:.3f} | {b:.3f} |")
        lines.append("")
    if result.get("transfer"):
        lines += [f"### Transfer: models trained on the training data, scored on the real drive "
                  f"(scale {result['scale']:g})", "",
                  f"Against the laser mesh; {r['frames']} frames of one drive is a small test, and the "
                  "camera-surface and camera-hole splits hold fewer pixels still (counts given).", "",
                  "| model (fold) | corrector | X RMSE | X δ1 | surface RMSE | surface δ1 | hole RMSE | hole δ1 |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        transfer = result["transfer"]
        first = transfer[next(iter(transfer))]
        fixed = [k for k in ("baseline", "median") if k in first]
        rows = [("–", k, first[k]) for k in fixed + sorted(k for k in first if k not in
                                                            (*fixed, "corrected", "strongest_reference",
                                                             "seen_in_training", "abstains"))]
        rows += [(f"{fold} (seen)" if v.get("seen_in_training") else fold,
                  "corrected (abstains)" if v.get("abstains") else "corrected", v["corrected"])
                 for fold, v in transfer.items()]
        for label, k, v in rows:  # the non-learnt rows are the same for every model: shown once
            s, h = v.get("surface") or {}, v.get("holes") or {}
            lines.append(f"| {label} | {k} | {_f(v['all']['rmse'])} | {_f(v['all']['delta1'], 3)} | "
                         f"{_f(s.get('rmse'))} | {_f(s.get('delta1'), 3)} | {_f(h.get('rmse'))} | "
                         f"{_f(h.get('delta1'), 3)} |")
        s, h = first["baseline"].get("surface") or {}, first["baseline"].get("holes") or {}
        lines += ["", f"Pixels: camera surface {s.get('pixels', 0)}, camera holes {h.get('pixels', 0)}.", ""]
        why = sorted({v["abstains"] for v in transfer.values() if v.get("abstains")})
        if why:
            lines += ["*(abstains)*: the model is out of its training domain (meshedup.learn.domain): "
                      + "; ".join(why) + ".", ""]
        seen = {f: v["seen_in_training"] for f, v in transfer.items() if v.get("seen_in_training")}
        if seen:
            lines += ["*(seen)*: the model was trained on frames of this drive, so its row is not a "
                      "transfer score: " + "; ".join(f"{f}: {', '.join(v)}" for f, v in seen.items()) + ".", ""]
    return lines
