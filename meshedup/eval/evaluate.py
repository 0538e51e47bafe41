"""Leave-one-out evaluation of one fold: baseline vs corrected, reference correctors, ablation.

:func:`evaluate_fold` runs a predictor over every frame of the held-out sequence at full frame,
for each scale in ``evaluate.scales`` (the network is fully convolutional, so a model trained at
``train.scale`` also runs at the other scales), streaming a batch of frames at a time:

- correctors in one harness (:func:`correctors`), all on the same valid set X (see
  :mod:`meshedup.depth.metrics`): ``baseline`` (d* = d_c), ``zero`` (Δ = 0 through the correction
  code path; must equal the baseline), ``median`` (Δ = A/d_c - median filter of A/d_c, kernel
  ``evaluate.median_filter``; a non-learned smoother), the non-learnt hole fillers of
  ``references.fillers`` (:mod:`meshedup.depth.fillers`) and ``corrected`` (A/d_c - Δ*); each also
  on the camera-surface and camera-hole parts of X, against the true scene when a truth store
  is given (synthetic data), and for how often it puts a surface where the laser has none
  (:mod:`meshedup.depth.scoring`);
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
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from meshedup.core import store

from meshedup.eval import figures as viz
from meshedup.core.config import Params, to_dict
from meshedup.depth.metrics import MetricAccumulator, MetricsError, Reference, correct, median_reference, nan_to_none
from meshedup.core.progress import progress
from meshedup.depth.fillers import fill
from meshedup.depth.bootstrap import BootstrapError, paired_bootstrap
from meshedup.depth.scoring import Scoreboard
from meshedup.depth.sparsification import sparsification
from meshedup.depth.shift import LEARNT_REFERENCES, guided_frames, shifted_fill
from meshedup.core.channels import channels_of
from meshedup.learn.domain import for_calibration, for_domain, store_calibration, store_domain
from meshedup.core.store import StoreError

log = logging.getLogger("meshedup")

FIXED_CORRECTORS = ("baseline", "zero", "median")
"""Correctors scored at every scale before the fillers (``references.fillers``) and ``corrected``."""


def correctors(params: Params, learnt: bool = True) -> list[str]:
    """Every corrector scored, in report order: baseline, zero, median, fillers, the one-number
    references (``learnt``: when the model carries its training data's surface offset), corrected."""
    return [*FIXED_CORRECTORS, *params.references.fillers, *(LEARNT_REFERENCES if learnt else ()),
            "corrected"]


def reference_names(names: Sequence[str]) -> list[str]:
    """The references among correctors ``names``: every one but the uncorrected mesh, ``zero``
    (the same through the correction) and the network."""
    return [n for n in names if n not in ("baseline", "zero", "corrected")]


def reference_corrections(inv_c: np.ndarray, params: Params, min_inv: float,
                          names: Sequence[str] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The non-learnt correctors of ``(N, H, W)`` camera inverse depth (all, or ``names``):
    name -> (corrected inverse depth, clamped). ``baseline`` is the camera mesh as it is (holes
    at the far plane), written out apart from :func:`correct` so that ``zero`` (Δ = 0 through
    it) equalling it is a real check; ``median`` smooths the surface; the fillers fill holes only."""
    names = [*FIXED_CORRECTORS, *params.references.fillers] if names is None else list(names)
    out = {}
    for name in names:
        if name == "baseline":
            out[name] = (np.maximum(inv_c, np.float32(min_inv)), inv_c < min_inv)
        elif name == "zero":
            out[name] = correct(inv_c, np.zeros_like(inv_c), min_inv)
        elif name == "median":
            out[name] = correct(inv_c, median_reference(inv_c, params.evaluate.median_filter), min_inv)
        else:
            out[name] = correct(inv_c, inv_c - fill(name, inv_c, params.references, params.data.A), min_inv)
    return out


def open_truth(truth_store: Path | None, scale: float, shape: tuple[int, int, int]) -> tuple[Any, Any] | None:
    """``(invdepth, dynamic)`` arrays of the truth store's scale group (:mod:`meshedup.targets.truth`),
    or None when there is no store or it says the truth is unavailable (real data)."""
    if truth_store is None or not Path(truth_store).exists():
        return None
    root = store.open_group(truth_store)
    if not root.attrs.get("available", False):
        return None
    grp = store.scale_group(scale)
    g = store.open_group(truth_store, grp)
    arrays = [store.open_array(g, name, truth_store) for name in ("invdepth", "dynamic")]
    for name, a in zip(("invdepth", "dynamic"), arrays):
        if tuple(a.shape) != tuple(shape):
            raise StoreError(f"{truth_store}/{grp}/{name}: shape {a.shape} does not match the "
                             f"feature store's frames {shape}")
    return arrays[0], arrays[1]


class PredictorLike(Protocol):
    """What :func:`evaluate_fold` needs of a model (``meshedup.learn.predict.Predictor``)."""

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
    group: str = ""
    """The stores' group name, ``s<scale>``."""


def open_scale(features_store: Path, gt_store: Path, scale: float) -> ScaleInputs:
    """Open and check the feature and ground-truth arrays of one scale; StoreError naming files."""
    grp = store.scale_group(scale)
    fg = store.open_group(features_store, grp)
    gg = store.open_group(gt_store, grp)
    feats = store.open_array(fg, "features", features_store)
    delta, mask = store.open_array(gg, "delta", gt_store), store.open_array(gg, "mask", gt_store)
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
    return ScaleInputs(feats, delta, mask, channels, n, h, w, grp)


def coarse_frames(predictor: Any, features_store: Path, inp: ScaleInputs, scale: float) -> Any | None:
    """The feature array the network that corrects frames at ``scale`` runs on, when that is
    another scale (its training scale: ``Predictor.runs_at``; it is resized from there), else
    None. StoreError naming the store if that scale's frames do not match ``inp``'s."""
    runs_at = getattr(predictor, "runs_at", None)
    at = float(runs_at(scale)) if runs_at is not None else scale
    if np.isclose(at, scale):
        return None
    grp = store.scale_group(at)
    feats = store.open_array(store.open_group(features_store, grp), "features", features_store)
    if feats.shape[0] != inp.n or list(feats.attrs.get("channels", [])) != inp.channels:
        raise StoreError(f"{features_store}/{grp}/features: {feats.shape[0]} frames of channels "
                         f"{list(feats.attrs.get('channels', []))}, the network's scale for {inp.group} "
                         f"({inp.n} frames of {inp.channels}) must match")
    return feats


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


def _rgb_frames(feats: np.ndarray, channels: list[str]) -> np.ndarray:
    """``(N, C, H, W)`` frames -> their ``(N, 3, H, W)`` colour (zeros if absent)."""
    names = channels_of(["rgb"])
    if all(c in channels for c in names):
        return feats[:, [channels.index(c) for c in names]]
    return np.zeros((feats.shape[0], 3, *feats.shape[2:]), np.float32)


def _rgb(feats: np.ndarray, channels: list[str]) -> np.ndarray:
    """``(C, H, W)`` frame -> ``(H, W, 3)`` colour in 0..1 (grey zeros if absent)."""
    return np.moveaxis(_rgb_frames(feats[None], channels)[0], 0, -1).clip(0, 1)


@dataclass
class Batch:
    """A batch of consecutive frames of one scale, everything a corrector or an output reads
    (arrays ``(N, H, W)``; ``features`` ``(N, C_store, H, W)``)."""

    frames: slice
    features: np.ndarray
    channels: list[str]
    inv_c: np.ndarray
    inv_l: np.ndarray
    delta_gt: np.ndarray
    mask: np.ndarray
    delta_pred: np.ndarray
    """The network's Δ* (computed once per batch; the ``corrected`` corrector reads it)."""
    truth_inv: np.ndarray | None = None
    truth_dynamic: np.ndarray | None = None


Corrected = tuple[np.ndarray, np.ndarray]
"""A corrector's result: (corrected inverse depth, clamped-to-far mask), both ``(N, H, W)``."""

Corrector = Callable[[Batch], Corrected]


def learnt_reference_functions(params: Params, min_inv: float, offset: float) -> list[tuple[str, Corrector]]:
    """The one-number references of :mod:`meshedup.depth.shift` for a surface ``offset`` (A/m):
    ``shifted`` (surface shifted, holes filled), ``guided`` (that, colour-guided smoothing) and
    ``guided_fill`` (the smoothing in the holes only, the shifted surface kept)."""
    cfg, A = params.references, float(params.data.A)
    # (batch, its shifted fill, batch, its smoothing): the references share them
    last: list[Any] = [None, None, None, None]

    def filled(b: Batch) -> np.ndarray:
        if last[0] is not b:  # holding the batch keeps its identity unique
            last[0:2] = [b, shifted_fill(b.inv_c, offset, cfg, A, min_inv)]
        return last[1]

    def shifted(b: Batch) -> Corrected:
        return correct(b.inv_c, b.inv_c - filled(b), min_inv)

    def smooth(b: Batch) -> np.ndarray:
        if last[2] is not b:
            last[2:] = [b, guided_frames(filled(b), _rgb_frames(b.features, b.channels), cfg)]
        return last[3]

    def guided(b: Batch) -> Corrected:
        return correct(b.inv_c, b.inv_c - smooth(b), min_inv)

    def guided_fill(b: Batch) -> Corrected:
        out = np.where(b.inv_c > 0, filled(b), smooth(b))
        return correct(b.inv_c, b.inv_c - out, min_inv)

    return [("shifted", shifted), ("guided", guided), ("guided_fill", guided_fill)]


def corrector_functions(params: Params, min_inv: float,
                        offset: float | None = None) -> list[tuple[str, Corrector]]:
    """Every corrector of :func:`correctors`, as a named function of a batch, in report order
    (the one-number references only with a surface ``offset``)."""
    fns: list[tuple[str, Corrector]] = [
        (name, (lambda b, n=name: reference_corrections(b.inv_c, params, min_inv, [n])[n]))
        for name in (*FIXED_CORRECTORS, *params.references.fillers)]
    if offset is not None:
        fns += learnt_reference_functions(params, min_inv, offset)
    fns.append(("corrected", lambda b: correct(b.inv_c, b.delta_pred, min_inv)))
    return fns


def ablation_functions(predictor: PredictorLike, params: Params,
                       min_inv: float) -> list[tuple[str, list[str], Corrector]]:
    """The feature ablation (the paper's Fig. 4) as named correctors: each group of
    ``evaluate.ablation`` that the model uses disabled in turn, then every group outside
    ``evaluate.reduced_features`` at once (``reduced_without_finetune``). (name, groups, fn)."""
    groups = list(predictor.features)
    sets = [(g, [g]) for g in params.evaluate.ablation if g in groups]
    reduced_off = [g for g in groups if g not in params.evaluate.reduced_features]
    if reduced_off:
        sets.append(("reduced_without_finetune", reduced_off))

    def fn(off: list[str], key: str) -> Corrector:
        return lambda b: correct(b.inv_c, _check_delta(predictor.predict(b.features, b.channels, disabled=off),
                                                       b.inv_c.shape, f"ablation {key}"), min_inv)

    return [(key, off, fn(off, key)) for key, off in sets]


@dataclass
class EvalContext:
    """What outputs know about the run (given to :meth:`EvalOutput.begin`)."""

    fold: str
    out_dir: Path
    params: Params
    predictor: PredictorLike
    features_store: Path
    gt_store: Path
    fig_scale: float
    """The scale figures are drawn at: the model's training scale, else the largest."""


class EvalOutput:
    """An optional output of :func:`evaluate_fold`, fed as frames stream past. Override what
    you need; :func:`default_outputs` lists the stage's."""

    def begin(self, ctx: EvalContext) -> None:
        self.ctx = ctx

    def begin_scale(self, scale: float, inputs: ScaleInputs) -> None:
        pass

    def add_batch(self, scale: float, batch: Batch, preds: dict[str, Corrected]) -> None:
        pass

    def end_scale(self, scale: float, per_range_rows: list[dict[str, Any]], result: dict[str, Any]) -> None:
        pass

    def end(self, metrics: dict[str, Any]) -> None:
        pass


PREDICTION_PARAMS = ("profile", "data", "render", "evaluate", "references")
"""The params sections ``pred.zarr`` records: those the evaluation reads besides the model."""


class PredictionStore(EvalOutput):
    """``pred.zarr``: groups ``s<scale>`` with ``delta`` = Δ* and ``invdepth`` = corrected
    inverse depth (0 where clamped to the far plane), ``(frame, y, x)`` float32 A/m."""

    def begin(self, ctx: EvalContext) -> None:
        super().begin(ctx)
        p = ctx.params
        min_inv = float(p.data.A) / float(p.render.zfar)
        self.path = ctx.out_dir / "pred.zarr"
        store.create_group(self.path, {
            "fold": ctx.fold, "A": float(p.data.A), "far_invdepth": min_inv, "units": "A/m",
            "source": str(ctx.features_store), "model_features": list(ctx.predictor.features),
            "model_scale": float(ctx.predictor.scale),
            # the settings the evaluation used (the model's own are in model.pt): not the whole
            # file, so that a setting the predictions do not depend on (e.g. seed_spread) leaves
            # pred.zarr, and the remesh stage after it, as they were
            "params": {k: v for k, v in to_dict(p).items() if k in PREDICTION_PARAMS},
            "description": "delta = predicted error Δ* (estimate of A/d_c - A/d_l; the raw network "
                           "output on every pixel); invdepth = A/d_c - Δ* (A/d_c = 0 in camera-mesh holes, "
                           "so the correction may fill them), 0 where that is <= far_invdepth = "
                           "A/render.zfar (no surface)"})

    def begin_scale(self, scale: float, inputs: ScaleInputs) -> None:
        p = self.ctx.params
        grp = store.create_group(self.path, {"scale": scale, "A": float(p.data.A)}, group=store.scale_group(scale))
        self.writers = {name: store.FrameWriter(grp, name, inputs.n, (inputs.h, inputs.w), p.evaluate.shard_frames,
                                                {"units": "A/m", "description": desc})
                        for name, desc in (("delta", "predicted error Δ*, A/m"),
                                           ("invdepth", "corrected inverse depth, A/m"))}

    def add_batch(self, scale: float, batch: Batch, preds: dict[str, Corrected]) -> None:
        corr, clamped = preds["corrected"]
        for j in range(batch.inv_c.shape[0]):
            self.writers["delta"].append(batch.delta_pred[j])
            self.writers["invdepth"].append(np.where(clamped[j], np.float32(0), corr[j]))

    def end_scale(self, scale: float, per_range_rows: list[dict[str, Any]], result: dict[str, Any]) -> None:
        for w in self.writers.values():
            w.close()


class Figures(EvalOutput):
    """``figures/``: per-range error, correction/feature pictures of ``evaluate.figure_frames``
    evenly spaced frames at the figure scale, their error grid, and the ablation chart."""

    def begin(self, ctx: EvalContext) -> None:
        super().begin(ctx)
        self.kept: list[FrameData] = []
        self.dir = ctx.out_dir / "figures"

    def begin_scale(self, scale: float, inputs: ScaleInputs) -> None:
        self.idx = (set(figure_indices(inputs.n, self.ctx.params.evaluate.figure_frames))
                    if scale == self.ctx.fig_scale else set())

    def add_batch(self, scale: float, batch: Batch, preds: dict[str, Corrected]) -> None:
        corr = preds["corrected"][0]
        for j in range(batch.inv_c.shape[0]):
            i = batch.frames.start + j
            if i in self.idx:
                self.kept.append(FrameData(
                    i, _rgb(batch.features[j], batch.channels), batch.inv_c[j], batch.delta_pred[j], corr[j],
                    batch.delta_gt[j], batch.inv_l[j], batch.mask[j],
                    {c: batch.features[j, k] for k, c in enumerate(batch.channels)}))

    def end_scale(self, scale: float, per_range_rows: list[dict[str, Any]], result: dict[str, Any]) -> None:
        viz.per_range_figure(per_range_rows, self.dir / f"per_range_{store.scale_group(scale)}.png",
                             title=f"fold {self.ctx.fold}, scale {scale:g}")

    def end(self, metrics: dict[str, Any]) -> None:
        fold, A, fs = self.ctx.fold, float(self.ctx.params.data.A), self.ctx.fig_scale
        if "disabled" in metrics.get("ablation", {}):
            viz.ablation_figure({fold: metrics["ablation"]}, self.dir / "ablation.png")
        for fd in self.kept:
            viz.correction_figure(fd, A, self.dir / f"correction_{fd.index:06d}.png",
                                  title=f"fold {fold}, frame {fd.index}, scale {fs:g}")
            viz.features_figure(fd, self.dir / f"features_{fd.index:06d}.png",
                                title=f"fold {fold}, frame {fd.index}, scale {fs:g}")
        if self.kept:
            viz.error_grid_figure(self.kept, self.dir / "errors.png", A, title=f"fold {fold}, scale {fs:g}")


class InferenceTiming(EvalOutput):
    """``timing.json``: one frame's inference time at ``evaluate.timing_scale`` (:func:`time_inference`)."""

    def end(self, metrics: dict[str, Any]) -> None:
        ev, c = self.ctx.params.evaluate, self.ctx
        ts = float(ev.timing_scale)
        try:
            tin = open_scale(c.features_store, c.gt_store, ts)
            t = time_inference(c.predictor, tin, c.features_store, ev.timing_repeats)
            t["scale"] = ts
        except StoreError as exc:
            t = {"skipped": f"scale {ts:g} not available: {exc}"}
        store.write_json(c.out_dir / "timing.json", t)


def default_outputs() -> list[EvalOutput]:
    """The evaluate stage's outputs: predictions, figures, inference timing."""
    return [PredictionStore(), Figures(), InferenceTiming()]


def read_batch(inp: ScaleInputs, sl: slice, features_store: Path, gt_store: Path,
               truth: tuple[Any, Any] | None, truth_store: Path | None) -> Batch:
    """Read frames ``sl`` of one scale (Δ* left empty); StoreError on non-finite inverse depth."""
    feats = store.read_frames(inp.features, sl, features_store).astype(np.float32)
    ci = {c: i for i, c in enumerate(inp.channels)}
    inv_c, inv_l = feats[:, ci["invdepth"]], feats[:, ci["laser_invdepth"]]
    if not (np.isfinite(inv_c).all() and np.isfinite(inv_l).all()):
        raise StoreError(f"{features_store}/{inp.group}/features: non-finite "
                         f"inverse depth in frames {sl.start}..{sl.stop - 1}")
    b = Batch(sl, feats, inp.channels, inv_c, inv_l, store.read_frames(inp.delta, sl, gt_store),
              store.read_frames(inp.mask, sl, gt_store).astype(bool), np.empty(0, np.float32))
    if truth is not None:
        b.truth_inv = store.read_frames(truth[0], sl, truth_store)
        b.truth_dynamic = store.read_frames(truth[1], sl, truth_store).astype(bool)
    return b


def per_range_rows(per_range: dict[str, list[dict[str, Any]]], names: Sequence[str]) -> list[dict[str, Any]]:
    """One row per depth range: every corrector's RMSE and δ1 (``plots/per_range_s<scale>.json``)."""
    rows = []
    for i, lo in enumerate(per_range["baseline"]):
        row = {"depth_m": 0.5 * (lo["lo_m"] + lo["hi_m"]), "range": f"{lo['lo_m']:g}-{lo['hi_m']:g} m",
               "pixels": lo["pixels"]}
        for k in names:
            row[f"{k}_rmse"] = per_range[k][i]["rmse"]
            row[f"{k}_delta1"] = per_range[k][i]["delta1"]
        rows.append(row)
    return rows


def scale_result(scored: dict[str, Any], names: Sequence[str], params: Params,
                 inp: ScaleInputs) -> tuple[dict[str, Any], dict[str, list[dict[str, Any]]]]:
    """One scale's metrics from the scoreboard: every corrector on X, its sets, fills, the
    gains over the baseline and over the strongest reference; and the per-range results."""
    res: dict[str, Any] = {k: dict(scored["correctors"][k]["all"]) for k in names}
    per_range = {k: r.pop("per_range") for k, r in res.items()}
    res["sets"] = {k: {s: (None if r is None else {**r["pooled"], "pixels": r["pixels"]})
                       for s, r in sets.items() if s != "all"}
                   for k, sets in scored["correctors"].items()}
    res["fill_no_reference"] = scored["fill_no_reference"]
    res["shares"] = scored["shares"]
    res["truth"] = scored.get("truth", False)
    b, c = res["baseline"]["pooled"], res["corrected"]["pooled"]
    res["rmse_gain"] = (b["rmse"] - c["rmse"]) / b["rmse"] if b["rmse"] > 0 else float("nan")
    res["delta1_gain"] = c["delta1"] - b["delta1"]
    fillers = [k for k in params.references.fillers if k in names]
    if fillers:  # the strongest hole filler alone (remesh re-fuses its fills)
        res["strongest_filler"] = min(fillers, key=lambda k: res[k]["pooled"]["rmse"])
    refs = reference_names(names)
    if refs:
        best = min(refs, key=lambda k: res[k]["pooled"]["rmse"])
        res["strongest_reference"] = best
        r = res[best]["pooled"]["rmse"]
        res["rmse_gain_vs_strongest_reference"] = (r - c["rmse"]) / r if r > 0 else float("nan")
    res["frames"] = inp.n
    res["size"] = [inp.h, inp.w]
    return res, per_range


class ConfidenceTally:
    """The network's confidence on X over a scale's frames: its errors and scales for the
    sparsification curve, and how much of X the gate corrects."""

    def __init__(self) -> None:
        self.err: list[np.ndarray] = []
        self.scale: list[np.ndarray] = []
        self.applied = 0

    def add(self, pred: Any, delta_gt: np.ndarray, mask: np.ndarray) -> None:
        """``pred``: a :class:`meshedup.learn.predict.Prediction` of frames with Δgt ``delta_gt``
        on valid pixels ``mask`` (X)."""
        m = np.asarray(mask, bool)
        self.err.append((pred.raw - delta_gt)[m].astype(np.float32))
        self.scale.append(pred.scale[m])
        self.applied += int(pred.applied[m].sum())

    def result(self, fractions: Sequence[float], gate_k: float | None) -> dict[str, Any]:
        """Sparsification of the ungated network's error on X by its Laplace scale
        (:func:`meshedup.depth.sparsification.sparsification`), the gate's k (None: the prior
        everywhere) and ``applied``, the share of X it corrects."""
        err, scale = np.concatenate(self.err), np.concatenate(self.scale)
        if err.size == 0:
            return {"gate_k": gate_k, "applied": None, "sparsification": None}
        return {"gate_k": gate_k, "applied": self.applied / err.size,
                "median_scale": float(np.median(scale)), "overflowed_scale": int(np.isinf(scale).sum()),
                "sparsification": sparsification(err, scale, fractions)}


BOOTSTRAP_SETS = ("all", "surface", "holes", "truth")
"""Pixel sets of the paired bootstrap (meshedup.depth.scoring): X, camera surface, camera holes, truth."""


def bootstrap_vs_reference(board: Scoreboard, reference: str, ev: Any) -> dict[str, Any]:
    """Paired bootstrap over frames of the network (B) against ``reference`` (A) on every pixel
    set of :data:`BOOTSTRAP_SETS` the board scored: differences B - A with their intervals
    (RMSE: negative = the network is better). A set without any pixel gets ``None``."""
    out: dict[str, Any] = {"reference": reference}
    for s in BOOTSTRAP_SETS:
        if s not in board.acc["corrected"]:
            continue
        try:
            out[s] = paired_bootstrap(board.acc[reference][s].frame_values(),
                                      board.acc["corrected"][s].frame_values(),
                                      samples=ev.bootstrap_samples, seed=ev.bootstrap_seed,
                                      level=ev.bootstrap_level)
        except BootstrapError:
            out[s] = None  # no pixel of this set in any frame
    return out


def evaluate_fold(predictor: PredictorLike, fold: str, features_store: Path, gt_store: Path,
                  params: Params, out_dir: Path, *, ablation: bool = True,
                  outputs: Sequence[EvalOutput] | None = None,
                  scales: Sequence[float] | None = None, truth_store: Path | None = None,
                  surface_offset: Mapping[str, float] | None = None,
                  references: bool = True, out_of_domain: str = "abstain") -> dict[str, Any]:
    """Score the fold's held-out sequence; write outputs under ``out_dir``; return the metrics.

    Always writes ``details.json`` (every metric), ``metrics.json`` (the headline subset,
    :func:`compact`) and ``plots/per_range_s<scale>.json``; ``outputs`` (default
    :func:`default_outputs`: ``pred.zarr``, ``figures/``, ``timing.json``) add the rest.
    ``ablation``: score the feature ablation at the training scale. ``out_dir`` should be a
    temporary directory that the caller publishes atomically. ``surface_offset``: per scale
    group, the training data's checked median surface Δgt for the one-number references (default: the
    model's, ``predictor.meta["surface_offset"]``; scales without one score without them).
    A model whose offset was learnt on other camera calibrations than the fold's
    (:func:`meshedup.learn.domain.for_calibration`) is scored without it, and so are the
    one-number references (``model.offset_withheld`` says why). ``references``: score the
    references too (False: only the uncorrected mesh and the model,
    for a second model of a fold whose references the first one's evaluation already scored:
    the fine-tuned reduced model, the other seeds; no bootstrap then). ``out_of_domain``: a model
    trained in another domain than the fold's frames (meshedup.learn.domain) ``abstain`` s (as it
    ships) or, ``apply``, is scored as it would correct (to measure the transfer itself).
    """
    ev, A = params.evaluate, float(params.data.A)
    min_inv = A / float(params.render.zfar)
    scales = list(ev.scales if scales is None else scales)
    train_scale = float(predictor.scale)  # the scale the model was trained at (= train.scale)
    if out_of_domain not in ("abstain", "apply"):
        raise ValueError(f"evaluate_fold: out_of_domain must be 'abstain' or 'apply', got {out_of_domain!r}")
    # the learnt offset only on frames of a calibration it was learnt on (the references' too)
    predictor = for_calibration(predictor, store_calibration(Path(features_store), train_scale))
    if out_of_domain == "abstain":
        predictor = for_domain(predictor, store_domain(Path(features_store)))
    out_dir = Path(out_dir)
    outputs = default_outputs() if outputs is None else list(outputs)
    metrics: dict[str, Any] = {
        "fold": fold, "A": A, "far_invdepth": min_inv, "train_scale": train_scale,
        "model": {"features": list(predictor.features), "scale": float(predictor.scale),
                  "scales_trained": [float(x) for x in getattr(predictor, "scales", [predictor.scale])],
                  "fallback": (getattr(predictor, "meta", None) or {}).get("fallback"),
                  "abstains": getattr(predictor, "abstains", None),
                  "offset_withheld": (getattr(predictor, "meta", None) or {}).get("offset_withheld")},
        "units": {"rmse": "1/m (inverse depth, A divided out)", "rmse_m": "m", "delta": "fraction"},
    }
    plot_dir = out_dir / "plots"
    plot_dir.mkdir(parents=True, exist_ok=True)
    ctx = EvalContext(fold, out_dir, params, predictor, Path(features_store), Path(gt_store),
                      train_scale if train_scale in scales else max(scales))
    for o in outputs:
        o.begin(ctx)

    if surface_offset is None:
        surface_offset = (getattr(predictor, "meta", None) or {}).get("surface_offset") or {}
    # not "s..." (scale groups are the keys starting with "s")
    metrics["one_number_offset"] = {k: float(v) for k, v in surface_offset.items()}
    metrics["one_number_offset_check"] = (getattr(predictor, "meta", None) or {}).get("surface_offset_check") or {}
    for scale in scales:
        offset = surface_offset.get(store.scale_group(scale))
        names = correctors(params, learnt=offset is not None) if references else ["baseline", "corrected"]
        fns = [(n, f) for n, f in corrector_functions(params, min_inv, None if offset is None else float(offset))
               if n in names]
        inp = open_scale(features_store, gt_store, scale)
        truth = open_truth(truth_store, scale, (inp.n, inp.h, inp.w))
        board = Scoreboard(names, A, ev.thresholds, ev.depth_cap, ev.range_edges, truth=truth is not None)
        abl = ablation_functions(predictor, params, min_inv) if ablation and scale == train_scale else []
        abl_acc = {key: MetricAccumulator(A, ev.thresholds, ev.depth_cap) for key, _, _ in abl}
        for o in outputs:
            o.begin_scale(scale, inp)
        clamped_total = 0
        conf = ConfidenceTally() if getattr(predictor, "has_confidence", False) else None
        coarse_store = coarse_frames(predictor, Path(features_store), inp, scale)
        for start in progress(range(0, inp.n, ev.batch_frames), desc=f"evaluate {fold} s{scale:g}",
                              total=-(-inp.n // ev.batch_frames), unit="batch"):
            sl = slice(start, min(start + ev.batch_frames, inp.n))
            b = read_batch(inp, sl, features_store, gt_store, truth, truth_store)
            at = {"scale": scale}
            if coarse_store is not None:
                at["coarse"] = store.read_frames(coarse_store, sl, features_store).astype(np.float32)
            if conf is not None:
                pr = predictor.predict_all(b.features, inp.channels, **at)
                conf.add(pr, b.delta_gt, b.mask)
                b.delta_pred = _check_delta(pr.delta, b.inv_c.shape, f"fold {fold} s{scale:g}")
            else:
                b.delta_pred = _check_delta(predictor.predict(b.features, inp.channels, **at), b.inv_c.shape,
                                            f"fold {fold} s{scale:g}")
            preds = {name: fn(b) for name, fn in fns}
            clamped_total += int(preds["corrected"][1].sum())
            abl_pred = {key: fn(b) for key, _, fn in abl}
            for j in range(b.inv_c.shape[0]):
                board.add({k: (v[0][j], v[1][j]) for k, v in preds.items()}, b.inv_c[j], b.inv_l[j], b.mask[j],
                          min_inv, None if b.truth_inv is None else b.truth_inv[j],
                          None if b.truth_dynamic is None else b.truth_dynamic[j])
                if abl_acc:
                    ref = Reference(b.inv_l[j], b.mask[j], b.inv_c[j], A, ev.depth_cap)
                    for key, (inv, clamped) in abl_pred.items():
                        abl_acc[key].add_reference(inv[j], ref, clamped[j])
            for o in outputs:
                o.add_batch(scale, b, preds)
        scored = board.result()
        scored["truth"] = truth is not None
        res, per_range = scale_result(scored, names, params, inp)
        if conf is not None:
            res["confidence"] = conf.result(ev.sparsification, predictor.gate_at(scale))
        if res.get("strongest_reference"):
            res["bootstrap"] = bootstrap_vs_reference(board, res["strongest_reference"], ev)
        metrics[store.scale_group(scale)] = res
        rows = per_range_rows(per_range, names)
        store.write_json(plot_dir / f"per_range_{store.scale_group(scale)}.json", nan_to_none(rows))
        for o in outputs:
            o.end_scale(scale, rows, res)
        b0, c0 = res["baseline"]["pooled"], res["corrected"]["pooled"]
        if abl:
            a_out: dict[str, Any] = {"scale": scale, "all_features": {"delta1": c0["delta1"], "rmse": c0["rmse"]},
                                     "baseline": {"delta1": b0["delta1"], "rmse": b0["rmse"]}, "disabled": {}}
            for key, off, _ in abl:
                r = abl_acc[key].result()["pooled"]
                entry = {"delta1": r["delta1"], "rmse": r["rmse"], "groups": off}
                if key == "reduced_without_finetune":
                    a_out[key] = entry
                else:
                    a_out["disabled"][key] = entry
            for g in ev.ablation:
                if g not in a_out["disabled"]:
                    a_out["disabled"][g] = {"skipped": "not an input of this model"}
            metrics["ablation"] = a_out
        log.info("fold %s s%g: RMSE %.4f -> %.4f, δ1 %.3f -> %.3f (%d frames, %d px, %d clamped)",
                 fold, scale, b0["rmse"], c0["rmse"], b0["delta1"], c0["delta1"], inp.n,
                 res["corrected"]["pixels"], clamped_total)
    if ablation and "ablation" not in metrics:
        metrics["ablation"] = {"skipped": f"the model's training scale {train_scale:g} is not in evaluate.scales"}
    for o in outputs:
        o.end(metrics)
    store.write_json(out_dir / "details.json", nan_to_none(metrics))
    store.write_json(out_dir / "metrics.json", nan_to_none(compact(metrics)))
    return metrics


HEADLINE_KEYS = ("rmse", "delta1")
"""The metrics DVC compares across experiments (``data/metrics/*.json``, git-tracked)."""


def headline(res: dict[str, Any]) -> dict[str, Any]:
    """The few numbers ``dvc metrics show`` and ``dvc exp show`` compare, from one scale's result
    of :func:`evaluate_fold` (or the report's mean over folds): pooled RMSE and δ1 of the
    uncorrected camera mesh (``baseline``), the network (``corrected``) and the strongest
    non-learnt reference by RMSE (``reference``; which one it is: ``strongest_reference`` in
    details.json)."""
    out = {k: {m: res[k]["pooled"][m] for m in HEADLINE_KEYS} for k in ("baseline", "corrected")}
    best = res.get("strongest_reference")
    if best:
        out["reference"] = {m: res[best]["pooled"][m] for m in HEADLINE_KEYS}
    return out


def scale_keys(metrics: Mapping[str, Any]) -> list[str]:
    """The scale groups (``s<scale>``) of an :func:`evaluate_fold` result, by increasing scale."""
    return sorted((k for k in metrics if k.startswith("s") and isinstance(metrics[k], dict)
                   and "baseline" in metrics[k]), key=lambda k: float(k[1:]))


def headline_key(metrics: Mapping[str, Any]) -> str:
    """The scale group of the headline: the model's training scale, else the smallest scale."""
    key = store.scale_group(metrics["train_scale"])
    return key if key in metrics else scale_keys(metrics)[0]


def headline_scale(metrics: dict[str, Any]) -> dict[str, Any]:
    """The result at the model's training scale (the paper's headline table), else the first."""
    return metrics[headline_key(metrics)]


COMPACT_POOLED = ("rmse", "delta1", "delta2", "delta3", "abs_rel", "rmse_m")
COMPACT_PER_IMAGE = ("rmse", "delta1")
COMPACT_SETS = ("surface", "holes", "truth")


def compact(metrics: dict[str, Any]) -> dict[str, Any]:
    """The few numbers worth a column in ``dvc metrics show`` / ``dvc exp show`` (``metrics.json``);
    everything is in ``details.json``."""
    out: dict[str, Any] = {"fold": metrics["fold"]}
    for key in scale_keys(metrics):
        res = metrics[key]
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
        cf = res.get("confidence")
        if cf:
            sp = cf.get("sparsification") or {}
            out[key]["confidence"] = {"gate_k": cf["gate_k"], "applied": cf["applied"],
                                      "ause": sp.get("ause"), "aurg": sp.get("aurg")}
        bs = res.get("bootstrap")
        if bs:
            out[key]["bootstrap"] = {"reference": bs["reference"], **{
                s: {f"{m}_{k}": v[m][k] for m in ("rmse", "delta1") for k in ("diff", "lo", "hi")}
                for s, v in bs.items() if s != "reference" and v is not None}}
    a = metrics.get("ablation")
    if a and "disabled" in a:
        out["ablation"] = {"scale": a["scale"], "all_features": a["all_features"]["delta1"],
                           "baseline": a["baseline"]["delta1"],
                           "disabled": {g: v.get("delta1") for g, v in a["disabled"].items()}}
        if "reduced_without_finetune" in a:
            out["ablation"]["reduced_without_finetune"] = a["reduced_without_finetune"]["delta1"]
    return out
