"""Stage evaluate: ``python -m pipeline.evaluate <fold> <model_dir> <features_dir> <gt_dir> <eval_dir>``.

Scores the fold's model on its held-out sequence ``<features_dir>/<fold>.zarr`` (ground truth
``<gt_dir>/<fold>.zarr``) with :func:`meshedup.evaluate.evaluate_fold`; publishes
``<eval_dir>/{metrics.json, timing.json, pred.zarr, plots/, figures/}`` atomically.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup import store
from meshedup.config import Params
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("fold", help="fold name = held-out sequence, e.g. 06")
    ap.add_argument("model_dir", type=Path, help="data/models/<fold> (holds model.pt)")
    ap.add_argument("features_dir", type=Path, help="data/features (holds <seq>.zarr)")
    ap.add_argument("gt_dir", type=Path, help="data/gt (holds <seq>.zarr)")
    ap.add_argument("eval_dir", type=Path, help="output folder data/eval/<fold>")
    ap.add_argument("--truth", type=Path, default=None,
                    help="data/truth (holds <seq>.zarr: the true scene's inverse depth, synthetic data)")


def load_predictor(model_dir: Path, fold: str, params: Params):  # -> meshedup.predict.Predictor
    """Load ``<model_dir>/model.pt``; refuse a model trained on the held-out sequence."""
    import torch

    from meshedup.predict import Predictor

    device = params.train.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu":
        torch.set_num_threads(max(1, params.train.threads))
    model_pt = model_dir / "model.pt"
    p = Predictor.load(model_pt, device=device, batch=params.evaluate.batch_frames)
    # train_sequences holds sequence names or their feature-store paths (<seq>.zarr)
    trained_on = [Path(str(s)).name.removesuffix(".zarr") for s in (p.meta.get("train_sequences") or [])]
    if fold in trained_on:
        raise ValueError(f"{model_pt}: trained on {trained_on}, which includes the held-out "
                         f"sequence {fold}: its scores would not be honest")
    model_A = p.meta.get("A")
    if model_A is not None and abs(float(model_A) - params.data.A) > 1e-9 * params.data.A:
        raise ValueError(f"{model_pt}: trained with A={model_A}, params data.A={params.data.A}")
    return p


def main(args: argparse.Namespace, params: Params) -> str:
    from meshedup.evaluate import evaluate_fold

    predictor = load_predictor(args.model_dir, args.fold, params)
    fs = args.features_dir / f"{args.fold}.zarr"
    gs = args.gt_dir / f"{args.fold}.zarr"
    with store.atomic_dir(args.eval_dir) as tmp:
        ts = args.truth / f"{args.fold}.zarr" if args.truth is not None else None
        if ts is not None and not ts.exists():
            raise FileNotFoundError(f"{ts}: truth store not found (run the truth stage)")
        m = evaluate_fold(predictor, args.fold, fs, gs, params, tmp, truth_store=ts)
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
