"""A fold's seed models averaged into one corrector (a deep ensemble): an experiment run by hand,
not a stage (docs/kitti.md, "Three seeds averaged"): it averages models already trained alone;
the train stage's ``train.members`` trains an average as one model.

    .venv/bin/python docs/scripts/real_ensemble.py [folds] [--members 0,1,2] [--gate 0,0.1,0.5] [--json OUT]

Run from a checkout whose data/ holds a finished leave-one-out with `seed_spread` (the members:
data/models/<fold>/model.pt, seed 0 or train.seed, and data/seeds/<fold>/<seed>/model.pt; by
default all of them, with --members those seeds only, e.g. 3,4,5; one model is scored as it is,
its gate chosen again). --gate: other candidate k than train.gate. The members' outputs are
combined per pixel as a mixture of their Laplace distributions: the correction is the members'
mean, its scale b the mixture's, sqrt(mean(2 b_i^2 + mu_i^2) - mean(mu_i)^2) / sqrt(2) (a
Laplace of scale b has variance 2 b^2), so members that disagree make the pixel less confident.
The gate and the fallback are chosen for the ensemble as the train stage chooses them for one
network (meshedup.learn.train.gate_entry, on the training sequences' validation frames; other
scales get the output resized, gated as at the training scale; nothing here reads the held-out
sequence before scoring). Each fold is scored by the
evaluation's own harness (evaluate_fold), gated as it would ship and, as a diagnostic,
ungated (the correction on every pixel)."""
import argparse
import json
from pathlib import Path

import numpy as np

from _score import fold_rows, ungated   # docs/scripts/_score.py
from meshedup.core.config import load_params
from meshedup.core.device import select_device
from meshedup.learn.model import Ensemble
from meshedup.learn.predict import load_fold_predictor
from meshedup.learn.train import fold_stores, gate_entry, prepare_data
from meshedup.learn.validation import validate


ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
ap.add_argument("folds", nargs="*", help="folds to score (default: params.yaml's folds)")
ap.add_argument("--members", help="the seeds to average, comma-separated (default: every model of the fold)")
ap.add_argument("--gate", help="the gate's candidate k, comma-separated (default: train.gate)")
ap.add_argument("--json", type=Path, help="also write every row here")
args = ap.parse_args()
params = load_params("params.yaml", [f"train.gate=[{args.gate}]"] if args.gate else [])
tp = params.train
device = select_device(tp.device, tp.threads)
out = {}
for fold in args.folds or [str(f) for f in params.folds]:
    if args.members:
        paths = [Path(f"data/models/{fold}/model.pt") if s == str(tp.seed)
                 else Path(f"data/seeds/{fold}/{s}/model.pt") for s in args.members.split(",")]
        missing = [str(p) for p in paths if not p.is_file()]
        if missing:
            raise SystemExit(f"--members {args.members}: no model at {missing}")
    else:
        paths = [Path(f"data/models/{fold}/model.pt"), *sorted(Path(f"data/seeds/{fold}").glob("*/model.pt"))]
    members = [load_fold_predictor(mp, fold, params) for mp in paths]
    pred = members[0]
    for m, mp in zip(members[1:], paths[1:]):   # one normalisation and one prior for all
        if not (np.array_equal(m.stats.mean, pred.stats.mean) and np.array_equal(m.stats.std, pred.stats.std)
                and m.meta["surface_offset"] == pred.meta["surface_offset"] and m.channels == pred.channels):
            raise SystemExit(f"{mp}: normalisation, prior offset or channels differ from {paths[0]}'s")
    if len(members) > 1:   # one model (itself a train.members average, or alone): its gate chosen again
        pred.model = Ensemble([m.model for m in members]).eval()
    feats, gts = fold_stores(params, fold, Path("data/features"), Path("data/gt"))
    data = prepare_data(params, feats, gts, pred.channels, pred.prior)
    ks = list(tp.gate)
    chosen = gate_entry(validate(pred.model, data.val_loader, device, tp.berhu_c, data.val_depth, ks), tp.fallback)
    print(fold, f"{len(members)} members; gate k {chosen['k']}", chosen["fallback"] or "", flush=True)
    shipped = dict(pred.meta, fallback=chosen["fallback"], gate={"k": chosen["k"], "rows": chosen["rows"]})
    for mode, meta in (("gated", shipped), ("ungated", ungated(pred.meta))):
        pred.meta = meta
        for s, row in fold_rows(pred, fold, params).items():
            out[f"{fold} {s} {mode}"] = row
            print(fold, s, mode, " ".join(f"{k} {v:.5f}" if isinstance(v, float) else f"{k} {v}"
                                          for k, v in row.items()), flush=True)
if args.json:
    args.json.write_text(json.dumps(out, indent=1))
