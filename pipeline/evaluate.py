"""Stage evaluate: ``python -m pipeline.evaluate <fold> <model_dir> <features_dir> <gt_dir> <eval_dir>``.

Scores the fold's model on its held-out sequence ``<features_dir>/<fold>.zarr`` (ground truth
``<gt_dir>/<fold>.zarr``) with :func:`meshedup.eval.evaluate.evaluate_fold`; publishes
``<eval_dir>/{metrics.json, timing.json, pred.zarr, plots/, figures/}`` atomically.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core import store
from meshedup.core.config import Params
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("fold", help="fold name = held-out sequence, e.g. 06")
    ap.add_argument("model_dir", type=Path, help="data/models/<fold> (holds model.pt)")
    ap.add_argument("features_dir", type=Path, help="data/features (holds <seq>.zarr)")
    ap.add_argument("gt_dir", type=Path, help="data/gt (holds <seq>.zarr)")
    ap.add_argument("eval_dir", type=Path, help="output folder data/eval/<fold>")
    ap.add_argument("--truth", type=Path, default=None,
                    help="data/truth (holds <seq>.zarr: the true scene's inverse depth, synthetic data)")
    ap.add_argument("--metrics", type=Path, default=None,
                    help="write the headline metrics here (data/metrics/<fold>.json, git-tracked)")


def main(args: argparse.Namespace, params: Params) -> str:
    from meshedup.eval.evaluate import evaluate_fold, headline, headline_scale
    from meshedup.depth.metrics import nan_to_none
    from meshedup.learn.predict import load_fold_predictor

    predictor = load_fold_predictor(args.model_dir / "model.pt", args.fold, params)
    fs = args.features_dir / f"{args.fold}.zarr"
    gs = args.gt_dir / f"{args.fold}.zarr"
    with store.atomic_dir(args.eval_dir) as tmp:
        ts = args.truth / f"{args.fold}.zarr" if args.truth is not None else None
        if ts is not None and not ts.exists():
            raise FileNotFoundError(f"{ts}: truth store not found (run the truth stage)")
        m = evaluate_fold(predictor, args.fold, fs, gs, params, tmp, truth_store=ts)
    if args.metrics is not None:
        store.write_json(args.metrics, nan_to_none(headline(headline_scale(m))))
    parts = []
    for s in params.evaluate.scales:
        r = m[store.scale_group(s)]
        best = r.get("strongest_reference")
        ref = f", {best} {r[best]['pooled']['rmse']:.4f} / {r[best]['pooled']['delta1']:.3f}" if best else ""
        parts.append(f"s{s:g} RMSE {r['baseline']['pooled']['rmse']:.4f} -> {r['corrected']['pooled']['rmse']:.4f}, "
                     f"δ1 {r['baseline']['pooled']['delta1']:.3f} -> {r['corrected']['pooled']['delta1']:.3f}{ref}")
    return f"{args.eval_dir}: fold {args.fold}: " + "; ".join(parts)


if __name__ == "__main__":
    run_stage("evaluate", _paths, main)
