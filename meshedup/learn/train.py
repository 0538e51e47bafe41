"""Training loop: Adam + step-down learning rate, BerHu (and the confidence's Laplace likelihood),
callbacks for logging. Its parts live beside it: :mod:`meshedup.learn.checkpoint` (resumable
checkpoints, RNG state, the run's fingerprint), :mod:`meshedup.learn.distributed` (``torchrun``)
and :mod:`meshedup.learn.validation` (validation scores, the fallback checks, the gate).

Entry points (the pieces — data set-up, resume, one epoch, the model.pt payload — are
functions of their own, testable alone):

- :func:`train_fold` — one leave-one-out fold: trains on the training sequences minus the fold,
  reading ``<features_dir>/<seq>.zarr`` and ``<gt_dir>/<seq>.zarr`` (the held-out sequence's
  stores are never opened), writes ``<model_dir>/model.pt``.
- :func:`train_model` — the same on explicit store lists; also for fine-tuning (``init_from``).

Schedule: ``epochs`` epochs at ``lr`` then ``epochs_low`` at ``lr_low`` (MultiStepLR, stepped
per epoch), Adam with ``weight_decay`` (L2), global batch ``batch_size``. Validation: the last
``val_fraction`` of each *training* sequence's frames, full frames, every epoch; logged:
``train/loss``, ``val/loss``, ``val/rmse`` (RMSE of Δ* - Δgt over valid pixels, pooled),
``val/rmse_zero`` (the same for Δ* = 0, the uncorrected mesh), ``val/delta1`` and
``val/delta1_zero`` (δ1 of the corrected and of the uncorrected inverse depth, when the
features include ``invdepth``), ``lr``. Hyper-parameters are chosen on these, never on the
held-out sequence.

Checkpoints: after every epoch ``<checkpoint_dir>/last.pt`` is replaced atomically (temp file +
``os.replace``) with model, optimizer, scheduler, completed epochs, RNG states, history and a
fingerprint of the run (config, features, stores' metadata, init model). A run finding a
checkpoint with the same fingerprint resumes after its last epoch (crop offsets and shuffles are
functions of seed and epoch, so a resumed run sees exactly the data of an uninterrupted one); a
different fingerprint starts afresh. The fingerprint includes the code (:func:`code_identity`),
so a checkpoint left behind by an interrupted run of other code is never resumed: its epochs
would carry that code's numerics into this run's ``model.pt``. The checkpoint directory is
*not* a DVC output (DVC deletes outputs before rerunning a stage), default ``<model_dir>/checkpoints``; it is removed
when ``model.pt`` has been published.

Distributed: under ``torchrun`` (``WORLD_SIZE > 1``) the process group is initialised from the
environment (``nccl`` on CUDA, ``gloo`` on CPU), the model is wrapped in
DistributedDataParallel, each rank takes an equal share of each epoch's shuffled crops with a
per-rank batch of ``batch_size // WORLD_SIZE``, BN buffers are broadcast from rank 0 before
every checkpoint, and only rank 0 validates, logs and writes files.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from meshedup.core import store
from meshedup.core.config import Params, to_dict, training_sequences
from meshedup.core.device import select_device
from meshedup.depth.shift import held_scales, surface_offset, surface_offsets
from meshedup.learn.checkpoint import CHECKPOINT_NAME, resume, rng_state, run_fingerprint, save_atomic
from meshedup.learn.data import (CropDataset, DataError, FrameDataset, SequenceFrames, collate, compute_stats,
                                 expand_features, split_frames)
from meshedup.learn.domain import store_calibrations
from meshedup.learn.distributed import Dist, broadcast_buffers, broadcast_object, init_dist, reduce_mean
from meshedup.learn.losses import berhu, laplace_nll
from meshedup.learn.model import FCRN, INPUT_CONVS, Ensemble, count_parameters, member_states, model_from_config
from meshedup.learn.predict import MODEL_FORMAT, load_checkpoint
from meshedup.learn.prior import PRIOR_CHANNELS, Prior, input_channels
from meshedup.learn.validation import ValDepth, choose_gate, validate, validate_pooled

log = logging.getLogger("meshedup.learn.train")


@dataclass
class TrainResult:
    """What :func:`train_model` returns (on every rank)."""

    model: FCRN | Ensemble
    """The trained network (unwrapped, eval mode, on CPU); with ``train.members``, the members
    averaged (:class:`meshedup.learn.model.Ensemble`; of a run stopped early, the last member trained)."""
    history: list[dict[str, float]] = field(default_factory=list)
    """Per-epoch metrics, as logged."""
    model_path: Path | None = None
    """``<out_dir>/model.pt`` (None on ranks > 0 and for runs stopped early)."""
    epochs_run: int = 0
    """Epochs run by this invocation (after a resume: fewer than the schedule)."""
    finished: bool = False
    """True when the whole schedule is complete."""
    stats: Any = None
    """:class:`meshedup.learn.data.NormStats` of the training frames (the network's input normalisation)."""
    prior: Prior | None = None
    """The network's prior, with its offset learnt from the training sequences."""
    val_depth: ValDepth | None = None
    """How validation scores this network's δ1 (:class:`meshedup.learn.validation.ValDepth`)."""


def _init_from(model: FCRN, path: Path, channels: Sequence[str], member: int = 0) -> None:
    """Copy weights from another model.pt (of an ensemble, ``train.members``: member
    ``member`` modulo its members). The convolutions that read the network input
    (:data:`meshedup.learn.model.INPUT_CONVS`, whose last input channels are the features) have
    those channels mapped by name; a channel the old model lacks starts at zero weight."""
    ckpt = load_checkpoint(path)
    k = int(ckpt.get("members", 1))
    old = member_states(ckpt["state_dict"], k)[member % k]
    old_channels = list(ckpt["channels"])
    own = model.state_dict()
    for k, v in old.items():
        if k not in own:
            raise DataError(f"{path}: parameter '{k}' does not exist in the new network "
                            "(model config differs)")
        if k in INPUT_CONVS:
            lead = v.shape[1] - len(old_channels)  # decoder channels before the input's
            w = torch.zeros_like(own[k])
            w[:, :lead] = v[:, :lead]
            for j, c in enumerate(channels):
                if c in old_channels:
                    w[:, lead + j] = v[:, lead + old_channels.index(c)]
            own[k] = w
        elif own[k].shape != v.shape:
            raise DataError(f"{path}: parameter '{k}' has shape {tuple(v.shape)}, new network "
                            f"{tuple(own[k].shape)} (model config differs)")
        else:
            own[k] = v
    model.load_state_dict(own)


# ----------------------------------------------------------------------------- callbacks
class TrainCallback:
    """Hooks a caller passes to :func:`train_model` (rank 0 only), e.g. the train stage's
    DVCLive logger; this module knows nothing of DVC. Override what you need."""

    def on_start(self, history: Sequence[dict[str, float]]) -> None:
        """Before the first epoch of this invocation; ``history``: a resumed run's epochs."""

    def on_epoch(self, epoch: int, metrics: dict[str, float]) -> None:
        """After each epoch (0-based ``epoch``), with that epoch's metrics."""

    def on_end(self) -> None:
        """After the last epoch of this invocation."""


@dataclass
class OnEpoch(TrainCallback):
    """A plain function as a callback: ``fn(epoch, metrics)`` after every epoch."""

    fn: Callable[[int, dict[str, float]], None]

    def on_epoch(self, epoch: int, metrics: dict[str, float]) -> None:
        self.fn(epoch, metrics)


# ----------------------------------------------------------------------------- pieces
@dataclass
class TrainData:
    """Everything the loop reads, from the training sequences only."""

    sources: list[SequenceFrames]
    train_frames: list[list[int]]
    val_frames: list[list[int]]
    stats: Any
    """:class:`meshedup.learn.data.NormStats` of the training frames."""
    crops: CropDataset
    val_loader: DataLoader
    val_depth: ValDepth | None


def prepare_data(params: Params, feature_stores: Sequence[Path], gt_stores: Sequence[Path],
                 channels: Sequence[str], prior: Prior | None) -> TrainData:
    """Open the stores, split frames into training and validation (the last
    ``train.val_fraction`` of each sequence), normalise on the training frames, and build the
    epoch's random crops and the full-frame validation loader."""
    tp = params.train
    t0 = time.perf_counter()
    sources = [SequenceFrames(f, g, tp.scale, list(channels), tp.cache_mb, prior, tp.outlier_ratio)
               for f, g in zip(feature_stores, gt_stores)]
    for s in sources:
        if s.A is not None and not np.isclose(float(s.A), params.data.A):
            raise DataError(f"{s.features_path}: rendered with A={s.A}, params data.A={params.data.A}")
    splits = [split_frames(s.n_frames, tp.val_fraction) for s in sources]
    train_frames = [tr for tr, _ in splits]
    val_frames = [va for _, va in splits]
    if sum(len(t) for t in train_frames) == 0:
        raise DataError(f"train: no training frames in {[str(p) for p in feature_stores]}")
    stats = compute_stats(sources, train_frames)
    val_depth = None
    # the inverse depth the network's Δ* is relative to: the camera's, or the filled prior
    base = PRIOR_CHANNELS[0] if prior is not None else "invdepth"
    if base in stats.channels:
        i = stats.channels.index(base)
        j = stats.channels.index(PRIOR_CHANNELS[1]) if prior is not None else None
        val_depth = ValDepth(i, float(stats.mean[i]), float(stats.std[i]),
                             params.data.A / params.render.zfar, params.evaluate.thresholds[0],
                             j, float(stats.mean[j]) if j is not None else 0.0,
                             float(stats.std[j]) if j is not None else 1.0, params.model.relative)
    crops = CropDataset(sources, train_frames, stats, tp.crop_height, tp.crop_width,
                        tp.crops_per_frame, tp.seed, tp.hflip)
    val_loader = DataLoader(FrameDataset(sources, val_frames, stats), batch_size=tp.infer_batch,
                            collate_fn=collate)
    log.info("data: %d training crops/epoch from %d frames, %d validation frames, %s (%.1f s)",
             len(crops), sum(map(len, train_frames)), sum(map(len, val_frames)),
             "cached" if all(s.cached for s in sources) else "lazy", time.perf_counter() - t0)
    return TrainData(sources, train_frames, val_frames, stats, crops, val_loader, val_depth)


def gate_entry(val: dict[str, Any], fallback: bool) -> dict[str, Any]:
    """The gate record from validation scores at the training scale: ``{"k", "fallback", "rows"}``
    (:func:`choose_gate`; no scores: the network everywhere)."""
    k, why = choose_gate(val, fallback) if val else (0.0, None)
    return {"k": k, "fallback": why, "rows": val.get("gates", [])}


def cross_validate(params: Params, feature_stores: Sequence[Path], gt_stores: Sequence[Path],
                   features: Sequence[str], channels: Sequence[str], init_from: Path | None,
                   schedule: tuple[int, int, float], work_dir: Path, ks: Sequence[float],
                   main: bool) -> dict[str, Any] | None:
    """Cross-validation over the training sequences (``train.gate_on: sequences``): each training
    sequence is held out in turn, a network is trained as the shipped one (same params,
    ``schedule`` = epochs, epochs_low, lr, and ``init_from``) on the others, in ``work_dir/<seq>``,
    and scored on every frame of the sequence it did not see, at the training scale (the network
    runs only there; other scales get its output resized, :mod:`meshedup.learn.predict`). Returns
    ``{"pooled": scores pooled over the held sequences (:func:`validate_pooled`, with the gate
    rows of ``ks``), "sequences": [each held sequence's own scores and gate rows]}`` on the main
    rank, None on the others (the trainings are collective; scoring is the main rank's). Nothing
    here opens a store outside ``feature_stores`` and ``gt_stores``."""
    tp = params.train
    inner = replace(params, train=replace(tp, gate_on="frames"))  # no cross-validation inside
    parts: list[Any] = []
    per_seq = []
    device = select_device(tp.device, tp.threads)
    n_epochs, n_low, lr0 = schedule
    for i, (f, g) in enumerate(zip(feature_stores, gt_stores)):
        rest_f = [p for j, p in enumerate(feature_stores) if j != i]
        rest_g = [p for j, p in enumerate(gt_stores) if j != i]
        log.info("cross-validation: training without %s (%d of %d)", f.stem, i + 1, len(feature_stores))
        res = train_model(inner, rest_f, rest_g, Path(work_dir) / f.stem, features=features, init_from=init_from,
                          epochs=n_epochs, epochs_low=n_low, lr=lr0)
        if not main:
            continue
        model = res.model.to(device)
        src = SequenceFrames(f, g, tp.scale, list(channels), 0.0, res.prior, tp.outlier_ratio)
        loader = DataLoader(FrameDataset([src], [list(range(src.n_frames))], res.stats),
                            batch_size=tp.infer_batch, collate_fn=collate)
        parts.append((model, loader, res.val_depth))
        own = validate(model, loader, device, tp.berhu_c, res.val_depth, ks)
        per_seq.append({"held": f.stem, "gates": own.pop("gates", []),
                        **{k[4:]: v for k, v in own.items() if k != "val/loss"}})
        log.info("cross-validation: without %s, on it: %s", f.stem,
                 ", ".join(f"{k} {v:.4g}" for k, v in own.items()))
    if not main:
        return None
    return {"pooled": validate_pooled(parts, device, tp.berhu_c, ks), "sequences": per_seq}


def train_epoch(net: torch.nn.Module, crops: CropDataset, epoch: int, params: Params, d: Dist,
                optim: torch.optim.Optimizer, device: torch.device) -> float:
    """One pass over the epoch's crops (shuffled by seed and epoch, this rank's share); returns
    the mean training loss of this rank's batches: BerHu (the confidence's likelihood, trained
    beside it, is not in it), or with ``train.loss: laplace`` the likelihood."""
    tp = params.train
    crops.set_epoch(epoch)
    g = torch.Generator().manual_seed(tp.seed * 1_000_003 + epoch)
    n_per = len(crops) // d.world
    order = torch.randperm(len(crops), generator=g)[d.rank::d.world][:n_per].tolist()
    per_rank = tp.batch_size // d.world
    batches = [order[i:i + per_rank] for i in range(0, len(order), per_rank)]
    if len(batches) > 1 and len(batches[-1]) == 1:
        batches.pop()  # BatchNorm cannot train on one sample with a 1x1 bottleneck
    loader = DataLoader(crops, batch_sampler=batches, num_workers=tp.num_workers, collate_fn=collate)
    net.train()
    losses = []
    for x, delta, mask in loader:
        x, delta, mask = x.to(device), delta.to(device), mask.to(device)
        y = net(x)
        if tp.loss == "laplace":  # one likelihood trains the correction and its confidence
            loss = total = laplace_nll(y[:, 1], y[:, 0] - delta, mask)
        else:
            loss = berhu(y[:, 0], delta, mask, tp.berhu_c)
            total = loss
            if y.shape[1] > 1:  # the confidence: its own loss on the detached residual
                total = loss + laplace_nll(y[:, 1], (y[:, 0] - delta).detach(), mask)
        optim.zero_grad(set_to_none=True)
        total.backward()
        optim.step()
        losses.append(loss.item())
    return float(np.mean(losses)) if losses else 0.0


def model_payload(model: FCRN | Ensemble, params: Params, features: Sequence[str], channels: Sequence[str],
                  stats: Any, history: Sequence[dict[str, float]], feature_stores: Sequence[Path],
                  init_from: Path | None, world: int,
                  surface_offset: dict[str, float] | None = None,
                  fallback: str | None = None, gate: dict[str, Any] | None = None,
                  prior: Prior | None = None, offset_check: dict[str, Any] | None = None,
                  scale_nets: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """``model.pt``'s contents (format: :mod:`meshedup.learn.predict`). No wall-clock times, and JSON
    round trips so that pickle's memo (shared key strings) is the same whether or not the run
    was resumed: same params and data give the same bytes. ``surface_offset``: per scale group,
    the training sequences' checked median camera-surface Δgt (:func:`meshedup.depth.shift.surface_offset`),
    the one number the ``shifted``, ``guided`` and ``guided_fill`` references learn;
    ``offset_check``: per scale group, its leave-one-sequence-out check
    (:func:`meshedup.depth.shift.checked_offset`). ``fallback``: why the network
    ships as its prior (:func:`choose_gate`), or None. ``gate``: ``{"k": the chosen k or None,
    "rows": the validation scores of every candidate}`` (:func:`meshedup.learn.predict.gate`).
    ``prior``: the network's prior, for a one-number reference's offset and far plane.
    ``scale_nets``: the payloads of the networks trained at other scales, by scale group (its
    ``per_scale``). ``calibrations``: the training stores' distinct intrinsics at the training
    scale (:func:`meshedup.learn.domain.store_calibrations`), where the offset applies."""
    pdict = to_dict(params)
    return {
        "format": MODEL_FORMAT, "state_dict": model.state_dict(), "spec": model.spec.to_dict(),
        "members": len(model.members) if isinstance(model, Ensemble) else 1,
        "features": list(features), "channels": list(channels), "norm": stats.to_dict(),
        "prior": params.model.prior, "references": pdict["references"],
        "relative": bool(params.model.relative), **(prior.checkpoint_entries() if prior else {}),
        "scale": float(params.train.scale), "A": float(params.data.A), "infer_batch": int(params.train.infer_batch),
        "train_sequences": [str(p) for p in feature_stores],
        "calibrations": store_calibrations(feature_stores, float(params.train.scale)),
        "history": json.loads(json.dumps([{k: v for k, v in h.items() if k != "epoch_s"} for h in history])),
        "params": json.loads(json.dumps({k: pdict[k] for k in ("data", "model", "train", "profile")})),
        "init_from": str(init_from) if init_from else None,
        "world_size": world,
        "surface_offset": {k: float(v) for k, v in (surface_offset or {}).items()},
        "surface_offset_check": json.loads(json.dumps(offset_check or {})),
        "fallback": fallback,
        "gate": json.loads(json.dumps(gate or {"k": None if fallback else 0.0, "rows": []})),
        "per_scale": dict(scale_nets or {}),
    }


def offset_check_args(params: Params) -> tuple[list[float], float, float]:
    """``shares, min_inv, threshold`` of :func:`meshedup.depth.shift.surface_offset`'s check:
    ``references.offset_check``, A/``render.zfar`` and δ1's ratio ``evaluate.thresholds[0]``."""
    return (list(params.references.offset_check), float(params.data.A) / float(params.render.zfar),
            float(params.evaluate.thresholds[0]))


# ----------------------------------------------------------------------------- training
def member_params(params: Params) -> list[Params]:
    """The params each member of a ``train.members`` ensemble is trained with: ``train.seed``
    ``seed * members + i`` for member i, ``members`` 1 (one network: the params as they are)."""
    tp = params.train
    if tp.members == 1:
        return [params]
    return [replace(params, train=replace(tp, seed=tp.seed * tp.members + i, members=1)) for i in range(tp.members)]


def _fit(params: Params, crops: CropDataset, data: TrainData, channels: Sequence[str], features: Sequence[str],
         schedule: tuple[int, int, float], feature_stores: Sequence[Path], gt_stores: Sequence[Path],
         init_from: Path | None, member: int, d: Dist, device: torch.device, checkpoint_dir: Path,
         stop_after: int | None, callbacks: Sequence[TrainCallback]) -> tuple[FCRN, list[dict[str, float]], int, bool]:
    """One network's schedule (``params.train.seed``), resumed from ``<checkpoint_dir>/last.pt``
    where its fingerprint matches: ``(network on CPU in eval mode, history, epochs run by this
    call, finished)``. ``member``: which member of ``init_from``'s ensemble it starts from."""
    tp = params.train
    n_epochs, n_low, lr0 = schedule
    total = n_epochs + n_low
    torch.manual_seed(tp.seed)
    model = model_from_config(params.model, len(channels))
    if init_from:
        _init_from(model, Path(init_from), channels, member)
    model.to(device)
    log.info("model: %d parameters (width %g, blocks %s, seed %d)", count_parameters(model),
             params.model.width, list(params.model.blocks), tp.seed)
    optim = torch.optim.Adam(model.parameters(), lr=lr0, weight_decay=tp.weight_decay)
    gamma = tp.lr_low / lr0 if lr0 > 0 else 1.0
    sched = torch.optim.lr_scheduler.MultiStepLR(optim, milestones=[n_epochs], gamma=gamma)
    fingerprint = run_fingerprint(params, features, schedule, feature_stores, gt_stores, init_from, d.world)
    ckpt_path = checkpoint_dir / CHECKPOINT_NAME
    start, history = resume(ckpt_path, fingerprint, model, optim, sched, announce=d.main)

    net: torch.nn.Module = model
    if d.world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    cbs = list(callbacks) if d.main else []
    for cb in cbs:
        cb.on_start(history)
    run = 0
    for epoch in range(start, total):
        if stop_after is not None and run >= stop_after:
            break
        te = time.perf_counter()
        loss = train_epoch(net, crops, epoch, params, d, optim, device)
        metrics = {"train/loss": reduce_mean(loss, d, device), "lr": float(optim.param_groups[0]["lr"])}
        sched.step()
        broadcast_buffers(model, d)
        if d.main:
            metrics.update(validate(model, data.val_loader, device, tp.berhu_c, data.val_depth))
            metrics["epoch_s"] = time.perf_counter() - te
            history.append(metrics)
            save_atomic({"model": model.state_dict(), "optimizer": optim.state_dict(),
                         "scheduler": sched.state_dict(), "epoch": epoch + 1, "rng": rng_state(),
                         "history": history, "fingerprint": fingerprint}, ckpt_path)
            log.info("epoch %d/%d: %s", epoch + 1, total,
                     ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()))
            for cb in cbs:
                cb.on_epoch(epoch, metrics)
        if d.world > 1:
            dist.barrier()
        run += 1
    finished = (start + run) >= total
    if d.world > 1:
        history = broadcast_object(history, d)
    for cb in cbs:
        cb.on_end()
    return model.cpu().eval(), history, run, finished


def train_model(params: Params, feature_stores: Sequence[Path], gt_stores: Sequence[Path],
                out_dir: Path, features: Sequence[str] | None = None,
                init_from: Path | None = None, epochs: int | None = None,
                epochs_low: int | None = None, lr: float | None = None,
                checkpoint_dir: Path | None = None, stop_after: int | None = None,
                callbacks: Sequence[TrainCallback] = (),
                scale_nets: dict[str, dict[str, Any]] | None = None) -> TrainResult:
    """Train an FCRN on the given sequences; publish ``<out_dir>/model.pt``.

    With ``train.members`` K > 1, K networks are trained in turn (:func:`member_params`: the
    same data and schedule, seeds ``seed * K + i``), each resumable from
    ``<checkpoint_dir>/m<i>``, and shipped as their average (:class:`meshedup.learn.model.Ensemble`),
    whose gate and fallback are chosen on the validation frames; ``callbacks`` see member 0's epochs,
    the history holds every member's (``member``: i).

    Args:
        params: composed params (uses ``data.A``, ``model``, ``train``).
        feature_stores: ``data/features/<seq>.zarr`` of the *training* sequences only.
        gt_stores: the matching ``data/gt/<seq>.zarr``, same order.
        out_dir: receives ``model.pt`` (atomically).
        features: feature groups (default: ``init_from``'s, else ``params.data.features``).
        init_from: a ``model.pt`` to start from (fine-tuning); weights are copied by name, the
            first convolution's inputs by channel name (so a reduced feature set works).
        epochs: epochs at the high learning rate (default ``train.epochs``).
        epochs_low: epochs at ``train.lr_low`` (default ``train.epochs_low``).
        lr: learning rate of the first phase (default ``train.lr``).
        checkpoint_dir: where ``last.pt`` lives (default ``<out_dir>/checkpoints``); not a DVC out.
        stop_after: stop after this many epochs *of this invocation*, leaving the checkpoint
            and no model.pt (a planned interruption; the next call resumes).
        callbacks: :class:`TrainCallback` s, called on rank 0 (logging, tests).
        scale_nets: the ``model.pt`` contents of networks trained at other scales, by scale
            group, shipped inside this one's (:func:`train_fold` with ``train.per_scale``).
    Returns:
        :class:`TrainResult`.
    Raises:
        DataError: empty training set, unknown feature, mismatched stores.
        StoreError: a store that is missing or lacks a channel (names the file).
    """
    tp = params.train
    out_dir = Path(out_dir)
    checkpoint_dir = Path(checkpoint_dir) if checkpoint_dir else out_dir / "checkpoints"
    feature_stores, gt_stores = [Path(p) for p in feature_stores], [Path(p) for p in gt_stores]
    if not feature_stores:
        raise DataError("train_model: the training set is empty (no feature stores)")
    if len(feature_stores) != len(gt_stores):
        raise DataError(f"train_model: {len(feature_stores)} feature stores but {len(gt_stores)} gt stores")
    if tp.gate_on == "sequences" and len(feature_stores) < 2:
        raise DataError(f"train.gate_on=sequences needs two or more training sequences, got "
                        f"{[str(p) for p in feature_stores]}")
    init_ckpt = load_checkpoint(init_from) if init_from else None
    if features is None:
        features = list(init_ckpt["features"]) if init_ckpt else list(params.data.features)
    features = list(features)
    prior = Prior.from_params(params)
    channels = input_channels(expand_features(features), prior)
    if prior is not None and prior.learnt:  # the one number, from the training sequences only
        prior = Prior.from_params(params, surface_offset(feature_stores, gt_stores, tp.scale,
                                                         *offset_check_args(params)))
    n_epochs = tp.epochs if epochs is None else int(epochs)
    n_low = tp.epochs_low if epochs_low is None else int(epochs_low)
    lr0 = tp.lr if lr is None else float(lr)
    total = n_epochs + n_low
    if n_epochs < 0 or n_low < 0 or total < 1:
        raise DataError(f"train: need at least one epoch (epochs={n_epochs}, epochs_low={n_low})")

    device = select_device(tp.device, tp.threads)
    d = init_dist(device)
    if tp.batch_size % d.world:
        raise DataError(f"train.batch_size={tp.batch_size} is not divisible by WORLD_SIZE={d.world}")
    try:
        data = prepare_data(params, feature_stores, gt_stores, channels, prior)
        schedule = (n_epochs, n_low, lr0)
        nets: list[FCRN] = []
        history: list[dict[str, float]] = []
        run = 0
        for i, member in enumerate(member_params(params)):
            mt = member.train
            crops = data.crops if tp.members == 1 else CropDataset(
                data.sources, data.train_frames, data.stats, mt.crop_height, mt.crop_width,
                mt.crops_per_frame, mt.seed, mt.hflip)
            left = None if stop_after is None else stop_after - run
            net, hist, ran, finished = _fit(member, crops, data, channels, features, schedule, feature_stores,
                                            gt_stores, init_from, i, d, device,
                                            checkpoint_dir if tp.members == 1 else checkpoint_dir / f"m{i}",
                                            left, callbacks if i == 0 else ())
            run += ran
            nets.append(net)
            history += hist if tp.members == 1 else [dict(h, member=i) for h in hist]
            if not finished:
                break
        model: FCRN | Ensemble = Ensemble(nets) if tp.members > 1 and finished else nets[-1]
        result = TrainResult(model, history, None, run, finished, data.stats, prior, data.val_depth)
        ks = list(tp.gate) if model.spec.confidence else []
        cv = None
        if finished and tp.gate_on == "sequences":
            cv = cross_validate(params, feature_stores, gt_stores, features, channels, init_from,
                                (n_epochs, n_low, lr0), checkpoint_dir / "cv", ks, d.main)
        if finished and d.main:
            result.model_path = out_dir / "model.pt"
            offsets, checks = surface_offsets(feature_stores, gt_stores, params.evaluate.scales,
                                              *offset_check_args(params))
            if cv is not None:  # chosen on the training sequences the cross-validation held out
                val = cv["pooled"]
            elif ks or isinstance(model, Ensemble):  # on the shipped network's validation frames
                val = validate(model, data.val_loader, device, tp.berhu_c, data.val_depth, ks)
            else:  # its last epoch's scores
                val = history[-1] if history else {}
            chosen = gate_entry(val, tp.fallback)
            k, why = chosen["k"], chosen["fallback"]
            on = "held-out training sequences" if cv is not None else "validation frames"
            if why:
                base = (f"model.abstain ({prior.abstain})" if prior is not None and prior.abstain
                        else "its prior")
                log.warning("the network does not beat %s on the %s (%s): model.pt ships it "
                            "(train.fallback)", base, on, why)
            else:
                log.info("gate: the correction is applied where |Δ*| > %g b (train.gate, on the %s)", k, on)
            gate = {"k": k, "rows": chosen["rows"], "on": tp.gate_on,
                    "scores": {n: v for n, v in val.items() if n.startswith("val/")}}
            if cv is not None:
                gate["sequences"] = cv["sequences"]
            save_atomic(model_payload(model, params, features, channels, data.stats, history,
                                       feature_stores, init_from, d.world, offsets, why, gate, prior, checks,
                                       scale_nets),
                         result.model_path)
            shutil.rmtree(checkpoint_dir, ignore_errors=True)
        if d.world > 1:
            dist.barrier()
        return result
    finally:
        if d.created:
            dist.destroy_process_group()


def fold_stores(params: Params, fold: str, features_dir: Path, gt_dir: Path) -> tuple[list[Path], list[Path]]:
    """Feature and gt store paths of the training sequences of ``fold``: every training sequence
    (:func:`meshedup.core.config.training_sequences`, not the real drive of ``realism.sequence``)
    but the fold."""
    seqs = training_sequences(params)
    if fold not in seqs:
        raise DataError(f"fold '{fold}' is not one of the training sequences {seqs}")
    train = [s for s in seqs if s != fold]
    if not train:
        raise DataError(f"fold '{fold}': the training set is empty (training sequences {seqs})")
    return ([Path(features_dir) / f"{s}.zarr" for s in train], [Path(gt_dir) / f"{s}.zarr" for s in train])


def train_fold(params: Params, fold: str, features_dir: Path, gt_dir: Path, model_dir: Path,
               checkpoint_dir: Path | None = None, callbacks: Sequence[TrainCallback] = (),
               **kwargs: Any) -> TrainResult:
    """Train the model of one leave-one-out fold (see :func:`train_model` for ``kwargs``).

    With ``train.per_scale`` the networks of the other evaluated scales (those every training
    store holds) are trained first, each by :func:`train_model` with ``train.scale`` set to its
    scale, in ``<checkpoint_dir>/s<scale>``, and shipped inside the training scale's
    ``model.pt`` (its ``per_scale``); ``callbacks`` (the train stage's logs) see the training
    scale's network only. A network stopped early (``stop_after``) returns unfinished, before
    the next is started."""
    feats, gts = fold_stores(params, fold, features_dir, gt_dir)
    model_dir = Path(model_dir)
    ck = Path(checkpoint_dir) if checkpoint_dir else model_dir / "checkpoints"
    tp = params.train
    nets: dict[str, dict[str, Any]] = {}
    for sc in (held_scales(feats, gts, params.evaluate.scales) if tp.per_scale else []):
        if np.isclose(sc, tp.scale):
            continue
        grp = store.scale_group(sc)
        log.info("per_scale: the network of scale %g (%s)", sc, grp)
        sub = replace(params, train=replace(tp, scale=float(sc), per_scale=False))
        res = train_model(sub, feats, gts, ck / grp, checkpoint_dir=ck / grp / "checkpoints", **kwargs)
        if not res.finished:
            return res
        if res.model_path is not None:  # the main rank's
            nets[grp] = load_checkpoint(res.model_path)
    return train_model(params, feats, gts, model_dir, checkpoint_dir=ck, callbacks=callbacks,
                       scale_nets=nets, **kwargs)
