"""The real leave-one-out's models with the gate and the fallback switched off: a diagnostic
run by hand, not a stage, and not a way to choose anything (it reads the held-out sequences).

Run from a checkout whose data/ holds a finished real leave-one-out with `seed_spread`
(the `dvc exp run -n real-fill-seeds ...` of docs/kitti.md, applied to the workspace):
    python docs/scripts/real_ungated.py [--all] [--json OUT] [folds]
Scores each fold's shipped model (and with --all its seed-spread models) with the network's
correction applied to every pixel, on the held-out sequence, by the evaluation's own harness
(meshedup.eval.evaluate.evaluate_fold, no outputs written), against the strongest reference."""
import argparse
import json
from pathlib import Path

from _score import fold_rows, ungated   # docs/scripts/_score.py
from meshedup.core.config import load_params
from meshedup.learn.predict import load_fold_predictor

ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
ap.add_argument("folds", nargs="*", help="folds to score (default: params.yaml's folds)")
ap.add_argument("--all", action="store_true", help="the seed-spread models too (data/seeds/<fold>/<seed>)")
ap.add_argument("--json", type=Path, help="also write every row here")
args = ap.parse_args()
params = load_params("params.yaml")
out = {}
for fold in args.folds or [str(f) for f in params.folds]:
    models = [("0", Path(f"data/models/{fold}/model.pt"))]
    if args.all:
        models += [(p.parent.name, p) for p in sorted(Path(f"data/seeds/{fold}").glob("*/model.pt"))]
    for seed, mp in models:
        pr = load_fold_predictor(mp, fold, params)
        pr.meta = ungated(pr.meta)   # the correction everywhere
        for s, row in fold_rows(pr, fold, params).items():
            out[f"{fold} {s} seed {seed}"] = row
            print(fold, s, "seed", seed, " ".join(f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}"
                                                  for k, v in row.items()), flush=True)
if args.json:
    args.json.write_text(json.dumps(out, indent=1))
