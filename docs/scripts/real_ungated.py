"""The real leave-one-out's models with the gate and the fallback switched off: a diagnostic
run by hand, not a stage, and not a way to choose anything (it reads the held-out sequences).

Run from a checkout whose data/ holds a finished real leave-one-out with `seed_spread`
(the `dvc exp run -n real-fill-seeds ...` of docs/kitti.md, applied to the workspace):
    python docs/scripts/real_ungated.py [--all] [--json OUT] [folds]
Scores each fold's shipped model (and with --all its seed-spread models) with the network's
correction applied to every pixel, on the held-out sequence, by the evaluation's own harness
(meshedup.eval.evaluate.evaluate_fold, no outputs written), against the guided reference."""
import json
import sys
import tempfile
from pathlib import Path

from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.eval.evaluate import evaluate_fold
from meshedup.learn.predict import load_fold_predictor

args = sys.argv[1:]
ALL = "--all" in args
out_json = args[args.index("--json") + 1] if "--json" in args else None
folds = [a for a in args if a != "--all" and a != "--json" and a != out_json]
params = load_params("params.yaml")
folds = folds or [str(f) for f in params.folds]
out = {}
for fold in folds:
    models = [("0", Path(f"data/models/{fold}/model.pt"))]
    if ALL:
        models += [(p.parent.name, p) for p in sorted(Path(f"data/seeds/{fold}").glob("*/model.pt"))]
    for seed, mp in models:
        pr = load_fold_predictor(mp, fold, params)
        pr.meta = dict(pr.meta, fallback=None, gate={"k": 0.0, "rows": []})  # the correction everywhere
        with tempfile.TemporaryDirectory() as tmp:
            m = evaluate_fold(pr, fold, Path(f"data/features/{fold}.zarr"), Path(f"data/gt/{fold}.zarr"),
                              params, Path(tmp), ablation=False, outputs=[])
        for s in [store.scale_group(x) for x in params.evaluate.scales]:
            c, su = m[s]["corrected"]["pooled"], m[s]["sets"]["corrected"]["surface"]
            g, gs = m[s]["guided"]["pooled"], m[s]["sets"]["baseline"]["surface"]
            row = dict(rmse=c["rmse"], delta1=c["delta1"], surface_rmse=su["rmse"], surface_delta1=su["delta1"],
                       guided_rmse=g["rmse"], guided_delta1=g["delta1"], uncorrected_surface_delta1=gs["delta1"])
            out[f"{fold} {s} seed {seed}"] = row
            print(fold, s, "seed", seed, " ".join(f"{k} {v:.4f}" for k, v in row.items()), flush=True)
if out_json:
    Path(out_json).write_text(json.dumps(out, indent=1))
