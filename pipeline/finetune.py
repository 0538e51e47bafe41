"""Stage finetune (the paper's Table II): ``python -m pipeline.finetune <fold> <model_dir>
<features_dir> <gt_dir> <out_model_dir> <eval_dir>``.

Fine-tunes the fold's model (``<model_dir>/model.pt``) with only the feature groups
``evaluate.reduced_features`` for ``evaluate.finetune_epochs`` epochs at the low learning rate
``train.lr_low`` (it starts from trained weights; the first convolution keeps the filters of the
kept channels) on the fold's *training* sequences (every training sequence except
the fold), publishes ``<out_model_dir>/model.pt``, then scores it on the held-out sequence at
the model's training scale (its checkpoint's) in the same harness as stage evaluate, publishing ``<eval_dir>/metrics.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core import store
from meshedup.core.config import Params
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("fold", help="fold name = held-out sequence, e.g. 06")
    ap.add_argument("model_dir", type=Path, help="data/models/<fold> (the all-features model)")
    ap.add_argument("features_dir", type=Path, help="data/features (holds <seq>.zarr)")
    ap.add_argument("gt_dir", type=Path, help="data/gt (holds <seq>.zarr)")
    ap.add_argument("out_model_dir", type=Path, help="output data/models/<fold>_reduced")
    ap.add_argument("eval_dir", type=Path, help="output data/eval/<fold>_reduced")


def main(args: argparse.Namespace, params: Params) -> str:
    from meshedup.eval.evaluate import evaluate_fold
    from meshedup.learn.predict import load_fold_predictor
    from meshedup.learn.train import fold_stores, train_model

    ev = params.evaluate
    init = args.model_dir / "model.pt"
    if not init.is_file():
        raise FileNotFoundError(f"{init}: model to fine-tune not found")
    feats, gts = fold_stores(params, args.fold, args.features_dir, args.gt_dir)
    seqs = [f.name.removesuffix(".zarr") for f in feats]
    with store.atomic_dir(args.out_model_dir) as tmp:
        train_model(params, feats, gts, tmp, features=list(ev.reduced_features), init_from=init,
                    epochs=ev.finetune_epochs, epochs_low=0, lr=params.train.lr_low)
    predictor = load_fold_predictor(args.out_model_dir / "model.pt", args.fold, params)
    with store.atomic_dir(args.eval_dir) as tmp:
        m = evaluate_fold(predictor, args.fold, args.features_dir / f"{args.fold}.zarr",
                          args.gt_dir / f"{args.fold}.zarr", params, tmp, ablation=False,
                          outputs=[], scales=[predictor.scale], references=False)
    r = m[store.scale_group(predictor.scale)]["corrected"]["pooled"]
    return (f"{args.out_model_dir}: fine-tuned on {seqs} with {list(ev.reduced_features)} for "
            f"{ev.finetune_epochs} epochs; held-out {args.fold}: δ1 {r['delta1']:.3f}, RMSE {r['rmse']:.4f}")


if __name__ == "__main__":
    run_stage("finetune", _paths, main)
