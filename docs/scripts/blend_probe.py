"""The shipped correction blended with the strongest simple method, guided (docs/kitti.md).

    .venv/bin/python docs/scripts/blend_probe.py WORKSPACE FOLD[,FOLD...] [overrides]

WORKSPACE: a checkout whose evaluation ran (data/features, data/gt, data/models/<fold>, and
data/seeds/<fold>/*/model.pt with ``seed_spread``). For each fold and each of its models (the
shipped one, seed 0, and the seeds of data/seeds) the blend Δ_w = w Δ_model + (1 - w) Δ_guided:
a shrinkage of the network's correction towards guided's (the model's own checked surface offset,
the evaluation's references settings). Errors are linear in Δ, so on a set of pixels the blend's
mean squared error is ``w² a + (1 - w)² b + 2 w (1 - w) c`` with ``a``, ``b`` the model's and
guided's and ``c`` their errors' product: the best ``w = (b - c) / (a + b - 2 c)`` (clipped to
0..1) and the errors' correlation ``ρ = c / sqrt(a b)`` bound what any blend can gain.

``w`` is chosen on the validation frames of the fold's training sequences only (each one's last
``train.val_fraction``, at ``train.scale``, target pixels), then the blended model is scored on the
held-out sequence by the evaluation's harness (evaluate_fold) at every ``evaluate.scales``. The
held-out sequence's own best ``w`` and ``ρ`` are printed beside it as a diagnostic (they use the
answer and choose nothing).
"""
from __future__ import annotations

import sys
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.depth.shift import learnt_reference
from meshedup.eval.evaluate import evaluate_fold
from meshedup.learn.data import split_frames
from meshedup.learn.domain import for_calibration, store_calibration
from meshedup.learn.predict import Predictor, load_fold_predictor
from meshedup.learn.prior import GUIDE_CHANNELS as RGB  # the colour guided reads
from meshedup.learn.train import fold_stores

from _score import pair

WS, FOLDS = Path(sys.argv[1]), sys.argv[2].split(",")
p = load_params(WS / "params.yaml", sys.argv[3:])
A, MIN_INV = float(p.data.A), float(p.data.A) / float(p.render.zfar)


def guided_delta(pred: Predictor, features: np.ndarray, channels, scale: float) -> np.ndarray:
    """Δ of guided on store frames at ``scale``, with the model's checked surface offset there."""
    off = float(pred.meta["surface_offset"][store.scale_group(scale)])
    ch = list(channels)
    inv_c = features[:, ch.index("invdepth")]
    rgb = features[:, [ch.index(c) for c in RGB]]
    return (inv_c - learnt_reference("guided", inv_c, rgb, off, p.references, A, MIN_INV)).astype(np.float32)


@dataclass
class Blended(Predictor):
    """A Predictor whose shipped Δ is ``w Δ + (1 - w) Δ_guided`` (a dataclass field, so
    ``dataclasses.replace``, as the calibration rule uses it, keeps ``w``)."""

    w: float = 1.0

    def predict_all(self, features, channels, disabled=(), scale=None, coarse=None):
        pr = Predictor.predict_all(self, features, channels, disabled, scale, coarse)
        s = self.scale if scale is None else scale
        pr.delta = (self.w * pr.delta + (1 - self.w) * guided_delta(self, features, channels, s)).astype(np.float32)
        return pr


def blended(pred: Predictor, w: float) -> Blended:
    return Blended(**{f.name: getattr(pred, f.name) for f in fields(pred) if f.init}, w=w)


def moments(pred: Predictor, fstore: Path, gstore: Path, frames, scale: float) -> np.ndarray:
    """``[a, b, c, n]`` over the target pixels of ``frames`` of one sequence at ``scale``."""
    grp = store.scale_group(scale)
    feats = store.open_group(fstore)[grp]["features"]
    channels = list(feats.attrs["channels"])
    gt = store.open_group(gstore)[grp]
    acc = np.zeros(4)
    for s in range(0, len(frames), p.evaluate.batch_frames):
        sl = frames[s:s + p.evaluate.batch_frames]
        f = store.read_frames(feats, sl, fstore).astype(np.float32)
        dgt = np.asarray(gt["delta"][sl], np.float64)
        mask = np.asarray(gt["mask"][sl]) > 0
        em = pred.predict_all(f, channels, scale=scale).delta - dgt
        eg = guided_delta(pred, f, channels, scale) - dgt
        em, eg = em[mask], eg[mask]
        acc += [(em * em).sum(), (eg * eg).sum(), (em * eg).sum(), mask.sum()]
    return acc


def best_w(m: np.ndarray) -> tuple[float, float]:
    a, b, c, _ = m
    return float(np.clip((b - c) / (a + b - 2 * c), 0, 1)), float(c / np.sqrt(a * b))


print("| fold | model | w (validation) | ρ validation | held-out best w, ρ | scale | model X | blend X | "
      "blend surface (uncorrected) | guided X | margin model → blend |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
for fold in FOLDS:
    models = [("seed 0", WS / "data/models" / fold / "model.pt")]
    models += [(f"seed {d.name}", d / "model.pt") for d in sorted((WS / "data/seeds" / fold).glob("*"))
               if (d / "model.pt").is_file()]
    tf, tg = fold_stores(p, fold, WS / "data/features", WS / "data/gt")
    for name, pt in models:
        pred = load_fold_predictor(pt, fold, p)
        val = np.zeros(4)
        for fs, gs in zip(tf, tg):
            n = store.open_group(fs)[store.scale_group(p.train.scale)]["features"].shape[0]
            val += moments(pred, fs, gs, split_frames(n, p.train.val_fraction)[1], p.train.scale)
        w, rho = best_w(val)
        fst, gst = WS / f"data/features/{fold}.zarr", WS / f"data/gt/{fold}.zarr"
        n = store.open_group(fst)[store.scale_group(p.train.scale)]["features"].shape[0]
        # on the held-out sequence as the evaluation applies it (its offset withheld on another calibration)
        pred = for_calibration(pred, store_calibration(fst, float(pred.scale)))
        w_ho, rho_ho = best_w(moments(pred, fst, gst, list(range(n)), p.train.scale))
        with tempfile.TemporaryDirectory() as tmp:
            m0 = evaluate_fold(pred, fold, fst, gst, p, Path(tmp) / "m", ablation=False, outputs=[])
            m1 = evaluate_fold(blended(pred, w), fold, fst, gst, p, Path(tmp) / "b", ablation=False, outputs=[])
        for grp in (store.scale_group(s) for s in p.evaluate.scales):
            g, c0, c1 = m0[grp]["guided"]["pooled"], m0[grp]["corrected"]["pooled"], m1[grp]["corrected"]["pooled"]
            su, bs = m1[grp]["sets"]["corrected"]["surface"], m1[grp]["sets"]["baseline"]["surface"]
            print(f"| {fold} | {name} | {w:.2f} | {rho:.2f} | {w_ho:.2f}, {rho_ho:.2f} | {grp[1:]} | {pair(c0)} | "
                  f"{pair(c1)} | {pair(su)} ({pair(bs)}) | {pair(g)} | "
                  f"{100 * (c0['rmse'] / g['rmse'] - 1):+.1f} → {100 * (c1['rmse'] / g['rmse'] - 1):+.1f} % |",
                  flush=True)
