"""Stage evaluate: ``python -m pipeline.evaluate <fold> <model_dir> <features_dir> <gt_dir> <eval_dir>``.

Scores the fold's model on its held-out sequence ``<features_dir>/<fold>.zarr`` (ground truth
``<gt_dir>/<fold>.zarr``) with :func:`meshedup.eval.evaluate.evaluate_fold`; publishes
``<eval_dir>/{metrics.json, timing.json, pred.zarr, plots/, figures/}`` atomically. With
``--seeds`` (the seeds stage's ``data/seeds/<fold>``), the models trained with the other seeds of
``seed_spread`` are scored alike and ``<eval_dir>/seeds.json`` holds every seed's numbers and
their mean ± sd (:mod:`meshedup.eval.seeds`); the headline metrics gain ``seeds``.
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
    ap.add_argument("--seeds", type=Path, default=None,
                    help="data/seeds/<fold> (seeds.json, <seed>/model.pt): score the seed spread too")
    ap.add_argument("--metrics", type=Path, default=None,
                    help="write the headline metrics here (data/metrics/<fold>.json, git-tracked)")


def main(args: argparse.Namespace, params: Params) -> str:
    from meshedup.eval.evaluate import evaluate_fold, headline, headline_key, headline_scale
    from meshedup.eval.seeds import headline_seeds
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
        spread = None
        if args.seeds is not None:
            spread = seed_spread(args, params, m, fs, gs)
            store.write_json(tmp / "seeds.json", nan_to_none(spread))
    if args.metrics is not None:
        h = headline(headline_scale(m))
        seeds = headline_seeds((spread or {}).get(headline_key(m)))
        if seeds is not None:
            h["seeds"] = seeds
        store.write_json(args.metrics, nan_to_none(h))
    parts = []
    for s in params.evaluate.scales:
        r = m[store.scale_group(s)]
        best = r.get("strongest_reference")
        ref = f", {best} {r[best]['pooled']['rmse']:.4f} / {r[best]['pooled']['delta1']:.3f}" if best else ""
        parts.append(f"s{s:g} RMSE {r['baseline']['pooled']['rmse']:.4f} -> {r['corrected']['pooled']['rmse']:.4f}, "
                     f"δ1 {r['baseline']['pooled']['delta1']:.3f} -> {r['corrected']['pooled']['delta1']:.3f}{ref}")
    return f"{args.eval_dir}: fold {args.fold}: " + "; ".join(parts)


def seed_spread(args: argparse.Namespace, params: Params, shipped: dict, fs: Path, gs: Path) -> dict:
    """Score the seeds stage's models like the shipped one (X and camera surface only: no
    ablation, figures or predictions) and put them beside it (:func:`meshedup.eval.seeds.fold_spread`)."""
    import json
    import tempfile

    from meshedup.core.store import StoreError
    from meshedup.eval.evaluate import evaluate_fold, scale_keys
    from meshedup.eval.seeds import fold_spread, seed_row
    from meshedup.learn.predict import load_fold_predictor

    listing = args.seeds / "seeds.json"
    if not listing.is_file():
        raise FileNotFoundError(f"{listing}: not found (run the seeds stage)")
    info = json.loads(listing.read_text())
    want = {"fold": args.fold, "train_seed": params.train.seed, "seeds": list(params.seed_spread)}
    got = {k: info.get(k) for k in want}
    if got != want:
        raise StoreError(f"{listing}: made for {got}, not {want} (rerun the seeds stage)")
    scales = scale_keys(shipped)
    rows = {str(params.train.seed): {k: seed_row(shipped[k]) for k in scales}}
    for seed in info["seeds"]:
        pred = load_fold_predictor(args.seeds / str(seed) / "model.pt", args.fold, params)
        with tempfile.TemporaryDirectory(prefix="seed-eval-") as work:
            r = evaluate_fold(pred, args.fold, fs, gs, params, Path(work), ablation=False, outputs=[],
                              references=False)  # the shipped model's evaluation scored them
        rows[str(seed)] = {k: seed_row(r[k]) for k in scales}
    return fold_spread(rows, shipped, params.train.seed)


if __name__ == "__main__":
    run_stage("evaluate", _paths, main)
