"""Validation on the training sequences' held-back frames, and what a model ships with: the
scores of the network, of its prior (``_zero``: what it ships where it abstains, the prior or
``model.abstain``) and of each gate, the checks a network must pass
against its prior, and the gate chosen from them. Nothing here reads a held-out sequence."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader

from meshedup.depth.metrics import correct, depth_ratio
from meshedup.learn.losses import berhu
from meshedup.learn.model import FCRN


@dataclass(frozen=True)
class ValDepth:
    """What validation needs to score corrected inverse depth (δ1) besides Δ: where the camera
    inverse depth sits in the normalised input and how to undo the normalisation."""

    channel: int
    mean: float
    std: float
    min_invdepth: float
    """A / render.zfar: the clamp of meshedup.depth.metrics.correct."""
    threshold: float
    """δ1's ratio threshold (evaluate.thresholds[0])."""
    hole_channel: int | None = None
    """Where ``prior.hole`` sits (with a prior), with its normalisation; else holes are base <= 0."""
    hole_mean: float = 0.0
    hole_std: float = 1.0
    relative: bool = False
    """``model.relative``: outputs and targets are relative to ``base`` (scaled back for scoring)."""


def validate(model: FCRN, loader: DataLoader, device: torch.device, c_fraction: float,
             depth: ValDepth | None = None, gates: Sequence[float] = ()) -> dict[str, Any]:
    """BerHu (mean over batches) and pooled RMSE of the network output and of an output of 0 (or,
    with ``model.abstain``, of the abstaining method's output r0, the loader's fourth tensor) on
    full frames; with ``depth``, also δ1 of the corrected inverse depth ``base - out`` (clamped
    as in evaluation) against the laser's ``base - target``, where ``base`` is the camera inverse
    depth (or, with a prior, the filled one, so "0" is the filler), and both split into
    camera-surface pixels (``_surface``) and camera holes (``_hole``). These are the numbers
    hyper-parameters are chosen on: validation frames come from training sequences.

    ``gates`` (a network with a confidence channel): the same scores of the gated output
    (:func:`meshedup.learn.predict.gate`: the output where ``|out - r0| > k * b``, else r0: 0 = the prior)
    for each ``k``, under ``"gates"`` as a list of rows (``k``, ``rmse``, ``delta1``,
    ``delta1_surface``, ``applied``: the share of valid pixels corrected)."""
    return validate_pooled([(model, loader, depth)], device, c_fraction, gates)


@torch.no_grad()
def validate_pooled(parts: Sequence[tuple[FCRN, DataLoader, ValDepth | None]], device: torch.device,
                    c_fraction: float, gates: Sequence[float] = ()) -> dict[str, Any]:
    """:func:`validate` pooled over ``parts``, each a network scored on its own frames with its
    own normalisation (``(model, loader, depth)``): every pixel of every part counts once, as if
    one network had been scored on all the frames. Cross-validation over sequences pools the
    networks that did not see each sequence this way (:func:`meshedup.learn.train.cross_validate`).
    ``depth`` is given for every part or for none."""
    if len({d is None for _, _, d in parts}) > 1:
        raise ValueError("validate_pooled: depth must be given for every part or for none")
    scored = bool(parts) and parts[0][2] is not None
    losses = []
    # per output (the network's, 0, each gate) and set: squared error, δ1 hits, pixels, applied
    outs = ["net", "zero", *[f"k{i}" for i in range(len(gates))]]
    acc = {o: {k: np.zeros(4) for k in ("", "_surface", "_hole")} for o in outs}
    for model, loader, depth in parts:
        _accumulate(model, loader, device, c_fraction, depth, gates, acc, losses)
    if not losses:
        return {}
    out: dict[str, Any] = {"val/loss": float(np.mean(losses))}
    for key in ("", "_surface", "_hole"):
        (se, h, n, _), (se0, h0, _, _) = acc["net"][key], acc["zero"][key]
        if n:
            out[f"val/rmse{key}"], out[f"val/rmse{key}_zero"] = float(np.sqrt(se / n)), float(np.sqrt(se0 / n))
            if scored:  # plain floats: the history goes into weights-only checkpoints
                out[f"val/delta1{key}"], out[f"val/delta1{key}_zero"] = float(h / n), float(h0 / n)
    if gates:
        rows = []
        for i, k in enumerate(gates):
            row: dict[str, Any] = {"k": float(k)}
            for key in ("", "_surface"):
                se, h, n, ap = acc[f"k{i}"][key]
                if n:
                    row[f"rmse{key}"] = float(np.sqrt(se / n))
                    if scored:
                        row[f"delta1{key}"] = float(h / n)
                    if key == "":
                        row["applied"] = float(ap / n)
            rows.append(row)
        out["gates"] = rows
    return out


@torch.no_grad()
def _accumulate(model: FCRN, loader: DataLoader, device: torch.device, c_fraction: float,
                depth: ValDepth | None, gates: Sequence[float], acc: dict[str, dict[str, np.ndarray]],
                losses: list[float]) -> None:
    """Add one network's scores on its ``loader`` to ``acc`` (per output and pixel set: squared
    error, δ1 hits, pixels, corrected pixels) and its batches' BerHu to ``losses``."""
    from meshedup.learn.predict import gate as gate_fn

    was_training = model.training
    model.eval()
    for batch in loader:  # (x, delta, mask[, r0: the abstaining method as an output, model.abstain])
        x, delta, mask = (a.to(device) for a in batch[:3])
        r0 = batch[3].to(device) if len(batch) > 3 else None
        y = model(x)
        pred = y[:, 0]
        if not mask.any():
            continue
        losses.append(float(berhu(pred, delta, mask, c_fraction)))
        p, t = pred[mask].cpu().numpy().astype(np.float64), delta[mask].cpu().numpy().astype(np.float64)
        z = np.zeros_like(p) if r0 is None else r0[mask].cpu().numpy().astype(np.float64)
        cand = {"net": p, "zero": z}
        if gates:
            if y.shape[1] < 2:
                raise ValueError("validate: gates need a network with a confidence channel (model.confidence)")
            b = torch.exp(y[:, 1])[mask].cpu().numpy().astype(np.float64)
            cand.update({f"k{i}": gate_fn(p, b, k, None if r0 is None else z) for i, k in enumerate(gates)})
        if depth is None:
            for o, v in cand.items():
                acc[o][""] += [((v - t) ** 2).sum(), 0, v.size, (v != z).sum()]
            continue
        base = (x[:, depth.channel] * depth.std + depth.mean)[mask].cpu().numpy()
        scale = np.where(base > 0, base, 1.0) if depth.relative else 1.0
        t = t * scale
        if depth.hole_channel is not None:
            hole = (x[:, depth.hole_channel] * depth.hole_std + depth.hole_mean)[mask].cpu().numpy() > 0.5
        else:
            hole = base <= 1e-6  # no surface: inverse depth 0 (up to normalisation round-off)
        inv_l = base - t
        keep = inv_l > 0
        for o, v in cand.items():
            applied = v != z
            v = v * scale
            cv, _ = correct(base[keep], v[keep], depth.min_invdepth)
            hit = depth_ratio(cv, inv_l[keep]) < depth.threshold
            for key, sel in (("", np.ones_like(hole)), ("_surface", ~hole), ("_hole", hole)):
                k = sel[keep]
                acc[o][key] += [((v - t)[keep][k] ** 2).sum(), hit[k].sum(), k.sum(), applied[keep][k].sum()]
    model.train(was_training)


FALLBACK_CHECKS = (("rmse", "lower"), ("delta1", "not lower"), ("delta1_surface", "not lower"))
"""What a network must do on the validation frames, against its prior (``_zero``), to ship."""


def fallback_reason(metrics: dict[str, Any], row: dict[str, Any] | None = None) -> str | None:
    """Why a network output does not beat its prior on the validation frames: the failed checks
    of :data:`FALLBACK_CHECKS` as one line, or None when it beats it (checks without a value are
    skipped). ``metrics``: the last epoch's :func:`validate` result (its ``val/<key>_zero`` are
    the prior's); ``row``: one gate's row of it (default: the ungated network, ``val/<key>``)."""
    failed = []
    for key, need in FALLBACK_CHECKS:
        v = metrics.get(f"val/{key}") if row is None else row.get(key)
        v0 = metrics.get(f"val/{key}_zero")
        if v is None or v0 is None:
            continue
        ok = v < v0 if need == "lower" else v >= v0
        if not ok:
            failed.append(f"{key} {v:.5g} vs the prior's {v0:.5g} (must be {need})")
    return "; ".join(failed) or None


def choose_gate(metrics: dict[str, Any], fallback: bool) -> tuple[float | None, str | None]:
    """The gate ``k`` a model ships with, from the validation ``metrics`` of :func:`validate`
    (with its ``gates`` rows; without them, the ungated network is the one candidate, k = 0):
    the lowest validation RMSE among the candidates that beat the prior (:func:`fallback_reason`).
    When none does: with ``fallback``, ``(None, why)`` — the prior everywhere, k = infinity —
    else the lowest-RMSE candidate. Returns ``(k, why the network falls back or None)``."""
    rows = metrics.get("gates") or [{"k": 0.0, **{key: metrics[f"val/{key}"] for key, _ in FALLBACK_CHECKS
                                                  if f"val/{key}" in metrics}}]
    good = [r for r in rows if fallback_reason(metrics, r) is None]
    if good:
        return float(min(good, key=lambda r: r["rmse"])["k"]), None
    if fallback:
        ungated = fallback_reason(metrics) or "the ungated network passes, no gate does"
        return None, f"{ungated}; no gate k in {[r['k'] for r in rows]} beats the prior either"
    return float(min(rows, key=lambda r: r.get("rmse", np.inf))["k"]), None
