"""Training regimes on the real leave-one-out folds: an experiment run by hand, not a stage.

Run from a project checkout whose data/ holds the real leave-one-out's data stages (the
`dvc exp run -n real-loo ...` of docs/kitti.md), with a synthetic run's data/models in SYN:
  python docs/scripts/real_regimes.py synthetic|pretrained|mixed SYN data.real_root=/abs/path [overrides]
(the overrides of the real-loo command, e.g. train.loss=laplace model.prior=guided_fill).
With --apply the synthetic models are scored as they would correct the real frames (out of their
training domain they abstain as they ship, meshedup.learn.domain). --tag=NAME writes data/regimes/<regime>_NAME
(the regime with another synthetic run's models); --folds=13b,09 runs those folds only.

Regimes:
synthetic only (the synthetic run's three fold models, trained on synthetic streets) and
synthetic pre-training then real fine-tuning (the synthetic fold-06 model as the start of the
real fold's training, the real-only schedule and gate) and, `mixed`, the synthetic run's
three sequences added to each real fold's training sequences (SYN is then that run's data/,
holding features/ and gt/; best with a run fused as the real ones, fusion.camera_sdf_trunc=1.5). Writes data/regimes/<regime>[/seed<N>]/<fold>/... and data/regimes/<regime>[/seed<N>].md."""
import sys, json, time
from pathlib import Path
from meshedup.core.config import load_params
from meshedup.eval.evaluate import evaluate_fold
from meshedup.learn.predict import load_fold_predictor
from meshedup.learn.train import fold_stores, train_model
from meshedup.core import store

OUT_OF_DOMAIN = "apply" if "--apply" in sys.argv else "abstain"   # synthetic: score the transfer itself
TAG = "".join(f"_{a[6:]}" for a in sys.argv if a.startswith("--tag="))   # another SYN: its own folder
FOLDS = next((a[8:].split(",") for a in sys.argv if a.startswith("--folds=")), ["13a", "13b", "09", "04"])
sys.argv = [a for a in sys.argv if a != "--apply" and not a.startswith(("--tag=", "--folds="))]
OV = ["data.sequences=[13a,13b,'09','04',real]", "folds=[13a,13b,'09','04']",
      "fusion.camera_sdf_trunc=1.5"] + sys.argv[3:]
p = load_params("params.yaml", OV)
SYN = Path(sys.argv[2])   # a synthetic run's data/models (folds 06, 05, 00)
what = sys.argv[1]
SYN_SEQS = ("06", "05", "00")
run = (f"{what}{TAG}/seed{p.train.seed}" if what in ("pretrained", "mixed")    # train.seed=N: another seed
       else what + TAG + ("_apply" if OUT_OF_DOMAIN == "apply" else ""))
feats_dir, gt_dir = Path("data/features"), Path("data/gt")
out = {}
for fold in FOLDS:
    fs, gs = feats_dir / f"{fold}.zarr", gt_dir / f"{fold}.zarr"
    t0 = time.perf_counter()
    if what == "synthetic":
        for m in ("06", "05", "00"):
            pred = load_fold_predictor(SYN / m / "model.pt", fold, p)
            d = Path(f"data/regimes/{run}/{fold}_{m}")
            with store.atomic_dir(d) as tmp:
                out[f"{fold}_{m}"] = evaluate_fold(pred, fold, fs, gs, p, tmp, ablation=False, outputs=[],
                                                   out_of_domain=OUT_OF_DOMAIN)
    else:
        tf, tg = fold_stores(p, fold, feats_dir, gt_dir)
        init = SYN / "06" / "model.pt"
        if what == "mixed":   # SYN: a synthetic run's data/: its three sequences join the training set
            tf, tg = tf + [SYN / "features" / f"{s}.zarr" for s in SYN_SEQS], tg + [SYN / "gt" / f"{s}.zarr" for s in SYN_SEQS]
            init = None
        mdir = Path(f"data/regimes/{run}/{fold}/model")
        with store.atomic_dir(mdir) as tmp:
            train_model(p, tf, tg, tmp, init_from=init, checkpoint_dir=Path(f"data/regimes/ck/{run}/{fold}"))
        pred = load_fold_predictor(mdir / "model.pt", fold, p)
        d = Path(f"data/regimes/{run}/{fold}/eval")
        with store.atomic_dir(d) as tmp:
            out[fold] = evaluate_fold(pred, fold, fs, gs, p, tmp, ablation=False, outputs=[])
    print(fold, f"{time.perf_counter() - t0:.0f} s", flush=True)
rows = []
for k, r in out.items():
    for s in ("s0.25", "s0.5"):
        x = r[s]
        rows.append(f"| {k} | {s[1:]} | {x['corrected']['pooled']['rmse']:.4f} / {x['corrected']['pooled']['delta1']:.3f} | "
                    f"{x['sets']['corrected']['surface']['rmse']:.4f} / {x['sets']['corrected']['surface']['delta1']:.3f} | "
                    f"{x['strongest_reference']} {x[x['strongest_reference']]['pooled']['rmse']:.4f} / {x[x['strongest_reference']]['pooled']['delta1']:.3f} | "
                    f"{x['baseline']['pooled']['rmse']:.4f} / {x['baseline']['pooled']['delta1']:.3f} | "
                    f"{x['sets']['baseline']['surface']['rmse']:.4f} / {x['sets']['baseline']['surface']['delta1']:.3f} | "
                    f"k {x.get('confidence', {}).get('gate_k')} | {(r['model'].get('fallback') or 'no')[:60]} |")
Path(f"data/regimes/{run}.md").write_text("\n".join(rows) + "\n")
print("\n".join(rows))
