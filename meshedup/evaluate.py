"""Leave-one-out evaluation of one fold: baseline vs corrected, reference correctors, ablation.

:func:`evaluate_fold` runs a predictor over every frame of the held-out sequence at full frame,
for each scale in ``evaluate.scales`` (the network is fully convolutional, so a model trained at
``train.scale`` also runs at the other scales), streaming a batch of frames at a time:

- correctors in one harness (:func:`correctors`), all on the same valid set X (see
  :mod:`meshedup.metrics`): ``baseline`` (d* = d_c), ``zero`` (Δ = 0 through the correction
  code path; must equal the baseline), ``median`` (Δ = A/d_c - median filter of A/d_c, kernel
  ``evaluate.median_filter``; a non-learned smoother), the non-learnt hole fillers of
  ``references.fillers`` (:mod:`meshedup.references`) and ``corrected`` (A/d_c - Δ*); each also
  on the camera-surface and camera-hole parts of X, against the true scene when a truth store
  is given (synthetic data), and for how often it puts a surface where the laser has none
  (:mod:`meshedup.scoring`);
- at the model's training scale (``train.scale``) only, the feature ablation (the paper's
  Fig. 4): δ1 with each group of ``evaluate.ablation`` disabled in turn (set to its training
  mean, 0 after normalisation, by the predictor), and with every group outside
  ``evaluate.reduced_features`` disabled at once
  (Table II, "no area, angle, edge ratio", not fine-tuned);
- the per-depth-range error (``evaluate.range_edges``), figures of evenly spaced frames, and the
  inference time of one frame at ``evaluate.timing_scale`` with the machine it ran on.

Nothing here is tuned on the held-out sequence: it only reads it to score fixed correctors.
"""

from __future__ import annotations

import logging
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, Sequence

import numpy as np

from meshedup import store, viz
from meshedup.config import Params, to_dict
from meshedup.metrics import MetricAccumulator, MetricsError, correct, median_reference, nan_to_none
from meshedup.progress import progress
from meshedup.references import fill
from meshedup.scoring import Scoreboard
from meshedup.render.features import channels_of
from meshedup.store import StoreError

log = logging.getLogger("meshedup")

FIXED_CORRECTORS = ("baseline", "zero", "median")
"""Correctors scored at every scale before the fillers (``references.fillers``) and ``corrected``."""


def correctors(params: Params) -> list[str]:
    """Every corrector scored, in report order: baseline, zero, median, fillers, corrected."""
    return [*FIXED_CORRECTORS, *params.references.fillers, "corrected"]


def reference_corrections(inv_c: np.ndarray, params: Params,
                          min_inv: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The non-learnt correctors of ``(N, H, W)`` camera inverse depth: name -> (corrected
    inverse depth, clamped). ``baseline`` is the camera mesh as it is (holes at the far plane),
    written out apart from :func:`correct` so that ``zero`` (Δ = 0 through it) equalling it is
    a real check; ``median`` smooths the surface; the fillers fill holes only."""
    out = {"baseline": (np.maximum(inv_c, np.float32(min_inv)), inv_c < min_inv),
           "zero": correct(inv_c, np.zeros_like(inv_c), min_inv),
           "median": correct(inv_c, median_reference(inv_c, params.evaluate.median_filter), min_inv)}
    for name in params.references.fillers:
        filled = fill(name, inv_c, params.references, params.data.A)
        out[name] = correct(inv_c, inv_c - filled, min_inv)
    return out


def open_truth(truth_store: Path | None, scale: float, shape: tuple[int, int, int]) -> tuple[Any, Any] | None:
    """``(invdepth, dynamic)`` arrays of the truth store's scale group (:mod:`meshedup.truth`),
    or None when there is no store or it says the truth is unavailable (real data)."""
    if truth_store is None or not Path(truth_store).exists():
        return None
    root = store.open_group(truth_store)
    if not root.attrs.get("available", False):
        return None
    grp = store.scale_group(scale)
    g = store.open_group(truth_store, grp)
    for name in ("invdepth", "dynamic"):
        if name not in g:
            raise StoreError(f"{truth_store}/{grp}: missing array '{name}'")
        if tuple(g[name].shape) != tuple(shape):
            raise StoreError(f"{truth_store}/{grp}/{name}: shape {g[name].shape} does not match the "
                             f"feature store's frames {shape}")
    return g["invdepth"], g["dynamic"]


class PredictorLike(Protocol):
    """What :func:`evaluate_fold` needs of a model (``meshedup.predict.Predictor``)."""

    features: Sequence[str]
    channels: Sequence[str]
    scale: float

    def predict(self, features: np.ndarray, channels: Sequence[str],
                disabled: Sequence[str] = ()) -> np.ndarray:
        """``(N, C_store, H, W)`` float32 features -> Δ* ``(N, H, W)`` float32 (A/m)."""
        ...


@dataclass
class FrameData:
    """One frame kept for figures (all ``(H, W)`` except rgb ``(H, W, 3)``)."""

    index: int
    rgb: np.ndarray
    inv_c: np.ndarray
    delta_pred: np.ndarray
    inv_corr: np.ndarray
    delta_gt: np.ndarray
    inv_l: np.ndarray
    mask: np.ndarray
    features: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class ScaleInputs:
    """Open arrays of one scale of a fold."""

    features: Any
    delta: Any
    mask: Any
    channels: list[str]
    n: int
    h: int
    w: int


def open_scale(features_store: Path, gt_store: Path, scale: float) -> ScaleInputs:
    """Open and check the feature and ground-truth arrays of one scale; StoreError naming files."""
    grp = store.scale_group(scale)
    fg = store.open_group(features_store, grp)
    gg = store.open_group(gt_store, grp)
    for g, path, names in ((fg, features_store, ("features",)), (gg, gt_store, ("delta", "mask"))):
        missing = [k for k in names if k not in g]
        if missing:
            raise StoreError(f"{path}/{grp}: missing array(s) {missing}")
    feats, delta, mask = fg["features"], gg["delta"], gg["mask"]
    if feats.ndim != 4:
        raise StoreError(f"{features_store}/{grp}/features: expected (frame, channel, y, x), got {feats.shape}")
    n, _, h, w = feats.shape
    for name, a in (("delta", delta), ("mask", mask)):
        if tuple(a.shape) != (n, h, w):
            raise StoreError(f"{gt_store}/{grp}/{name}: shape {a.shape} does not match "
                             f"{features_store}/{grp}/features frames {(n, h, w)}")
    if n == 0:
        raise StoreError(f"{features_store}/{grp}/features: no frames")
    channels = list(feats.attrs.get("channels", []))
    store.channel_index(feats, ["invdepth", "laser_invdepth"], features_store)
    return ScaleInputs(feats, delta, mask, channels, n, h, w)


def figure_indices(n: int, k: int) -> list[int]:
    """``k`` evenly spaced frame indices of ``n`` (first and last included), no picking."""
    if k <= 0:
        return []
    return sorted({int(round(i)) for i in np.linspace(0, n - 1, min(k, n))})


def machine_info() -> dict[str, Any]:
    """CPU model, core count and torch threads of this machine (for the timing record)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {"cpu": cpu, "logical_cores": os.cpu_count(), "platform": platform.platform(),
                            "python": platform.python_version()}
    try:
        import torch

        info.update(torch=torch.__version__, torch_threads=torch.get_num_threads(),
                    cuda=bool(torch.cuda.is_available()))
        if torch.cuda.is_available():
            info["gpu"] = torch.cuda.get_device_name(0)
    except ImportError:
        pass
    return info


def time_inference(predictor: PredictorLike, inputs: ScaleInputs, features_store: Path,
                   repeats: int) -> dict[str, Any]:
    """Median (and minimum) wall time of ``repeats`` single-frame predictions after one warm-up,
    ms. On a shared machine the minimum is the least disturbed figure."""
    frame = store.read_frames(inputs.features, slice(0, 1), features_store).astype(np.float32)
    predictor.predict(frame, inputs.channels)
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        predictor.predict(frame, inputs.channels)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"ms_per_frame": float(np.median(times)), "ms_min": float(np.min(times)),
            "ms_all": [round(t, 3) for t in times],
            "height": inputs.h, "width": inputs.w, "repeats": len(times), "machine": machine_info(),
            "device": str(getattr(predictor, "device", "cpu"))}


def _check_delta(d: np.ndarray, shape: tuple[int, ...], what: str) -> np.ndarray:
    d = np.asarray(d, dtype=np.float32)
    if d.shape != shape:
        raise MetricsError(f"{what}: predictor returned shape {d.shape}, expected {shape}")
    if not np.isfinite(d).all():
        raise MetricsError(f"{what}: predictor returned {int((~np.isfinite(d)).sum())} non-finite values")
    return d


def _rgb(feats: np.ndarray, channels: list[str]) -> np.ndarray:
    """``(C, H, W)`` frame -> ``(H, W, 3)`` colour in 0..1 (grey zeros if absent)."""
    names = channels_of(["rgb"])
    if all(c in channels for c in names):
        return np.stack([feats[channels.index(c)] for c in names], -1).clip(0, 1)
    return np.zeros(feats.shape[1:] + (3,), np.float32)


def evaluate_fold(predictor: PredictorLike, fold: str, features_store: Path, gt_store: Path,
                  params: Params, out_dir: Path, *, write_pred: bool = True, ablation: bool = True,
                  figures: bool = True, timing: bool = True,
                  scales: Sequence[float] | None = None, truth_store: Path | None = None) -> dict[str, Any]:
    """Score the fold's held-out sequence; write outputs under ``out_dir``; return the metrics.

    Writes (each switchable): ``pred.zarr`` (groups ``s<scale>`` with ``delta`` = Δ* and
    ``invdepth`` = corrected inverse depth, both ``(frame, y, x)`` float32 A/m), ``details.json``
    (every metric), ``metrics.json`` (the headline subset, :func:`compact`), ``timing.json``,
    ``plots/per_range_s<scale>.json`` and ``figures/*.png``. ``out_dir`` should be a temporary
    directory that the caller publishes atomically.
    """
    ev, A = params.evaluate, float(params.data.A)
    min_inv = A / float(params.render.zfar)
    scales = list(ev.scales if scales is None else scales)
    train_scale = float(predictor.scale)  # the scale the model was trained at (= train.scale)
    out_dir = Path(out_dir)
    metrics: dict[str, Any] = {
        "fold": fold, "A": A, "far_invdepth": min_inv, "train_scale": train_scale,
        "model": {"features": list(predictor.features), "scale": float(predictor.scale)},
        "units": {"rmse": "1/m (inverse depth, A divided out)", "rmse_m": "m", "delta": "fraction"},
    }
    pred_root = None
    if write_pred:
        pred_root = store.create_group(out_dir / "pred.zarr", {
            "fold": fold, "A": A, "far_invdepth": min_inv, "units": "A/m", "source": str(features_store),
            "model_features": list(predictor.features), "params": to_dict(params),
            "description": "delta = predicted error Δ* (estimate of A/d_c - A/d_l; the raw network "
                           "output on every pixel); invdepth = A/d_c - Δ* (A/d_c = 0 in camera-mesh holes, "
                           "so the correction may fill them), 0 where that is <= far_invdepth = "
                           "A/render.zfar (no surface)"})
    plot_dir = out_dir / "plots"
    plot_dir.mkdir(parents=True, exist_ok=True)
    # figures at the scale the model was trained for (the headline table's), else the largest
    fig_scale = train_scale if train_scale in scales else max(scales)
    kept: list[FrameData] = []
    ablation_out: dict[str, Any] | None = None

    names = correctors(params)
    for scale in scales:
        inp = open_scale(features_store, gt_store, scale)
        ci = {c: i for i, c in enumerate(inp.channels)}
        truth = open_truth(truth_store, scale, (inp.n, inp.h, inp.w))
        board = Scoreboard(names, A, ev.thresholds, ev.depth_cap, ev.range_edges, truth=truth is not None)
        abl: dict[str, tuple[list[str], MetricAccumulator]] = {}
        if ablation and scale == train_scale:
            model_groups = list(predictor.features)
            for g in ev.ablation:
                if g in model_groups:
                    abl[g] = ([g], MetricAccumulator(A, ev.thresholds, ev.depth_cap))
            reduced_off = [g for g in model_groups if g not in ev.reduced_features]
            if reduced_off:
                abl["reduced_without_finetune"] = (reduced_off, MetricAccumulator(A, ev.thresholds, ev.depth_cap))
        writers = {}
        if pred_root is not None:
            grp = store.create_group(out_dir / "pred.zarr", {"scale": scale, "A": A}, group=store.scale_group(scale))
            for name, desc in (("delta", "predicted error Δ*, A/m"), ("invdepth", "corrected inverse depth, A/m")):
                writers[name] = store.FrameWriter(grp, name, inp.n, (inp.h, inp.w), ev.shard_frames,
                                                  {"units": "A/m", "description": desc})
        fig_idx = set(figure_indices(inp.n, ev.figure_frames)) if figures and scale == fig_scale else set()
        clamped_total = 0
        for start in progress(range(0, inp.n, ev.batch_frames), desc=f"evaluate {fold} s{scale:g}",
                              total=-(-inp.n // ev.batch_frames), unit="batch"):
            sl = slice(start, min(start + ev.batch_frames, inp.n))
            feats = store.read_frames(inp.features, sl, features_store).astype(np.float32)
            dgt = store.read_frames(inp.delta, sl, gt_store)
            mask = store.read_frames(inp.mask, sl, gt_store).astype(bool)
            inv_c, inv_l = feats[:, ci["invdepth"]], feats[:, ci["laser_invdepth"]]
            if not (np.isfinite(inv_c).all() and np.isfinite(inv_l).all()):
                raise StoreError(f"{features_store}/{store.scale_group(scale)}/features: non-finite "
                                 f"inverse depth in frames {sl.start}..{sl.stop - 1}")
            shape = inv_c.shape
            d_pred = _check_delta(predictor.predict(feats, inp.channels), shape, f"fold {fold} s{scale:g}")
            preds = reference_corrections(inv_c, params, min_inv)
            preds["corrected"] = correct(inv_c, d_pred, min_inv)
            clamped_total += int(preds["corrected"][1].sum())
            t_inv = t_dyn = None
            if truth is not None:
                t_inv = store.read_frames(truth[0], sl, truth_store)
                t_dyn = store.read_frames(truth[1], sl, truth_store).astype(bool)
            abl_pred = {}
            for key, (off, _) in abl.items():
                d = _check_delta(predictor.predict(feats, inp.channels, disabled=off), shape, f"ablation {key}")
                abl_pred[key] = correct(inv_c, d, min_inv)
            for j in range(shape[0]):
                board.add({k: (v[0][j], v[1][j]) for k, v in preds.items()}, inv_c[j], inv_l[j], mask[j],
                          min_inv, None if t_inv is None else t_inv[j], None if t_dyn is None else t_dyn[j])
                for key, (_, a) in abl.items():
                    a.add(abl_pred[key][0][j], inv_l[j], mask[j], inv_c[j], abl_pred[key][1][j])
                corr, clamped = preds["corrected"][0][j], preds["corrected"][1][j]
                if writers:
                    writers["delta"].append(d_pred[j])
                    writers["invdepth"].append(np.where(clamped, np.float32(0), corr))
                i = sl.start + j
                if i in fig_idx:
                    kept.append(FrameData(
                        i, _rgb(feats[j], inp.channels), inv_c[j], d_pred[j], corr, dgt[j], inv_l[j], mask[j],
                        {c: feats[j, ci[c]] for c in inp.channels if c in ci}))
        for w in writers.values():
            w.close()
        scored = board.result()
        res: dict[str, Any] = {k: dict(scored["correctors"][k]["all"]) for k in names}
        per_range = {k: r.pop("per_range") for k, r in res.items()}
        res["sets"] = {k: {s: (None if r is None else {**r["pooled"], "pixels": r["pixels"]})
                           for s, r in sets.items() if s != "all"}
                       for k, sets in scored["correctors"].items()}
        res["fill_no_reference"] = scored["fill_no_reference"]
        res["shares"] = scored["shares"]
        res["truth"] = truth is not None
        b, c = res["baseline"]["pooled"], res["corrected"]["pooled"]
        res["rmse_gain"] = (b["rmse"] - c["rmse"]) / b["rmse"] if b["rmse"] > 0 else float("nan")
        res["delta1_gain"] = c["delta1"] - b["delta1"]
        fillers = params.references.fillers
        if fillers:
            best = min(fillers, key=lambda k: res[k]["pooled"]["rmse"])
            res["strongest_reference"] = best
            r = res[best]["pooled"]["rmse"]
            res["rmse_gain_vs_strongest_reference"] = (r - c["rmse"]) / r if r > 0 else float("nan")
        res["frames"] = inp.n
        res["size"] = [inp.h, inp.w]
        metrics[store.scale_group(scale)] = res
        rows = []
        for i, lo in enumerate(per_range["baseline"]):
            row = {"depth_m": 0.5 * (lo["lo_m"] + lo["hi_m"]), "range": f"{lo['lo_m']:g}-{lo['hi_m']:g} m",
                   "pixels": lo["pixels"]}
            for k in names:
                row[f"{k}_rmse"] = per_range[k][i]["rmse"]
                row[f"{k}_delta1"] = per_range[k][i]["delta1"]
            rows.append(row)
        store.write_json(plot_dir / f"per_range_{store.scale_group(scale)}.json", nan_to_none(rows))
        if figures:
            viz.per_range_figure(rows, out_dir / "figures" / f"per_range_{store.scale_group(scale)}.png",
                                 title=f"fold {fold}, scale {scale:g}")
        if abl:
            ablation_out = {"scale": scale, "all_features": {"delta1": c["delta1"], "rmse": c["rmse"]},
                            "baseline": {"delta1": b["delta1"], "rmse": b["rmse"]}, "disabled": {}}
            for key, (off, a) in abl.items():
                r = a.result()["pooled"]
                entry = {"delta1": r["delta1"], "rmse": r["rmse"], "groups": off}
                if key == "reduced_without_finetune":
                    ablation_out[key] = entry
                else:
                    ablation_out["disabled"][key] = entry
            for g in ev.ablation:
                if g not in ablation_out["disabled"]:
                    ablation_out["disabled"][g] = {"skipped": "not an input of this model"}
        log.info("fold %s s%g: RMSE %.4f -> %.4f, δ1 %.3f -> %.3f (%d frames, %d px, %d clamped)",
                 fold, scale, b["rmse"], c["rmse"], b["delta1"], c["delta1"], inp.n,
                 res["corrected"]["pixels"], clamped_total)
    if ablation_out is not None:
        metrics["ablation"] = ablation_out
        if figures:
            viz.ablation_figure({fold: ablation_out}, out_dir / "figures" / "ablation.png")
    elif ablation:
        metrics["ablation"] = {"skipped": f"the model's training scale {train_scale:g} is not in evaluate.scales"}
    if figures:
        fig = out_dir / "figures"
        for fd in kept:
            viz.correction_figure(fd, A, fig / f"correction_{fd.index:06d}.png",
                                  title=f"fold {fold}, frame {fd.index}, scale {fig_scale:g}")
            viz.features_figure(fd, fig / f"features_{fd.index:06d}.png",
                                title=f"fold {fold}, frame {fd.index}, scale {fig_scale:g}")
        if kept:
            viz.error_grid_figure(kept, fig / "errors.png", A, title=f"fold {fold}, scale {fig_scale:g}")
    if timing:
        ts = float(ev.timing_scale)
        try:
            tin = open_scale(features_store, gt_store, ts)
            t = time_inference(predictor, tin, features_store, ev.timing_repeats)
            t["scale"] = ts
        except StoreError as exc:
            t = {"skipped": f"scale {ts:g} not available: {exc}"}
        store.write_json(out_dir / "timing.json", t)
    store.write_json(out_dir / "details.json", nan_to_none(metrics))
    store.write_json(out_dir / "metrics.json", nan_to_none(compact(metrics)))
    return metrics


COMPACT_POOLED = ("rmse", "delta1", "delta2", "delta3", "abs_rel", "rmse_m")
COMPACT_PER_IMAGE = ("rmse", "delta1")
COMPACT_SETS = ("surface", "holes", "truth")


def compact(metrics: dict[str, Any]) -> dict[str, Any]:
    """The few numbers worth a column in ``dvc metrics show`` / ``dvc exp show`` (``metrics.json``);
    everything is in ``details.json``."""
    out: dict[str, Any] = {"fold": metrics["fold"]}
    for key, res in metrics.items():
        if not (key.startswith("s") and isinstance(res, dict) and "baseline" in res):
            continue
        names = [c for c in res if isinstance(res[c], dict) and "pooled" in res[c] and c != "zero"]
        out[key] = {c: {"pooled": {k: res[c]["pooled"][k] for k in COMPACT_POOLED},
                        "per_image": {k: res[c]["per_image"][k] for k in COMPACT_PER_IMAGE}}
                    for c in names}
        for c, sets in res.get("sets", {}).items():
            if c == "zero":
                continue
            for sname, r in sets.items():
                if r is not None and sname in COMPACT_SETS:
                    out[key].setdefault(c, {})[sname] = {k: r[k] for k in ("rmse", "delta1")}
        for c, f in res.get("fill_no_reference", {}).items():
            if c in out[key]:
                out[key][c]["fill_no_reference"] = f["filled_fraction"]
        for k in ("rmse_gain", "strongest_reference", "rmse_gain_vs_strongest_reference"):
            if k in res:
                out[key][k] = res[k]
        out[key]["pixels_clamped"] = res["corrected"]["pixels_clamped"]
    a = metrics.get("ablation")
    if a and "disabled" in a:
        out["ablation"] = {"scale": a["scale"], "all_features": a["all_features"]["delta1"],
                           "baseline": a["baseline"]["delta1"],
                           "disabled": {g: v.get("delta1") for g, v in a["disabled"].items()}}
        if "reduced_without_finetune" in a:
            out["ablation"]["reduced_without_finetune"] = a["reduced_without_finetune"]["delta1"]
    return out
