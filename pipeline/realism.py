"""Stage realism: ``python -m pipeline.realism <features_dir> <gt_dir> <models_dir> <out_dir>``.

Puts the training data beside a real KITTI raw drive: the sequence ``realism.sequence`` (the
drive ``realism.drive``, by default the 3 real frames in ``tests/data/kitti_raw``), which the
data stages built like every other sequence (synthesize, stereo, fuse with camera truncation
``realism.camera_sdf_trunc``, render, groundtruth). :mod:`meshedup.eval.realism` compares the
camera-mesh error statistics of the training sequences and of the drive at the models' scale
(from their checkpoints), and every fold's model (``<models_dir>/<fold>/model.pt``) is scored
on the drive: transfer to real data; a model trained on frames of the drive is marked (its
training sequences that hold them, :func:`meshedup.eval.realism.seen_in_training`). Publishes ``<out_dir>/{realism.json, realism.md,
transfer/<fold>/}`` atomically; nothing is built here.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core import store
from meshedup.core.config import ConfigError, Params, sequence_input, training_sequences
from meshedup.core.store import StoreError
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("features_dir", type=Path, help="data/features (holds <seq>.zarr of data.sequences)")
    ap.add_argument("gt_dir", type=Path, help="data/gt (holds <seq>.zarr)")
    ap.add_argument("models_dir", type=Path, help="data/models (holds <fold>/model.pt of params.folds)")
    ap.add_argument("out_dir", type=Path, help="output folder data/realism")


def main(args: argparse.Namespace, params: Params) -> str:
    from meshedup.eval import realism
    from meshedup.eval.evaluate import evaluate_fold
    from meshedup.depth.metrics import nan_to_none
    from meshedup.learn.predict import load_fold_predictor

    real = params.realism.sequence
    if real not in params.data.sequences:
        raise ConfigError(f"realism.sequence '{real}' is not one of data.sequences {params.data.sequences}: "
                          "add it, so that the data stages build the real drive this stage scores")
    train_seqs = training_sequences(params)
    pair = lambda s: (args.features_dir / f"{s}.zarr", args.gt_dir / f"{s}.zarr")  # noqa: E731
    train_stores = [pair(s) for s in train_seqs]
    features, gt = pair(real)
    models = {f: args.models_dir / f / "model.pt" for f in params.folds}
    for p in [x for pr in train_stores for x in pr] + [features, gt] + list(models.values()):
        if not p.exists():
            raise FileNotFoundError(f"{p}: not found (run the stages before realism)")
    predictors = {f: load_fold_predictor(pt, real, params) for f, pt in models.items()}
    scales = {f: float(p.scale) for f, p in predictors.items()}  # one source: the checkpoints
    if len(set(scales.values())) != 1:
        raise StoreError(f"{args.models_dir}: the folds' models were trained at different scales {scales}")
    scale = next(iter(scales.values()))
    drive = sequence_input(params, real)
    with store.atomic_dir(args.out_dir) as tmp:
        result = {"scale": scale, "sequence": real, "drive": drive.drive,
                  "camera_sdf_trunc": drive.camera_sdf_trunc,
                  "train_source": params.data.source, "train_sequences": train_seqs,
                  "spread": list(params.realism.spread),
                  "train": realism.dataset_stats(train_stores, scale, params),
                  "real": realism.dataset_stats([(features, gt)], scale, params)}
        result["comparison"] = realism.compare(result["train"], result["real"], params.realism.spread)
        result["transfer"] = {}
        for fold, pred in predictors.items():
            m = evaluate_fold(pred, real, features, gt, params,
                              tmp / "transfer" / fold, ablation=False, outputs=[], scales=[scale])
            result["transfer"][fold] = {**realism.transfer_row(m, store.scale_group(scale)),
                                        "seen_in_training": realism.seen_in_training(params, fold, result["real"]["frames"])}
        store.write_json(tmp / "realism.json", nan_to_none(result))
        (tmp / "realism.md").write_text("\n".join(realism.markdown(result)) + "\n")
    n_in = sum(r["within"] for r in result["comparison"])
    t = result["transfer"]
    corr = sum(v["corrected"]["all"]["delta1"] for v in t.values()) / len(t) if t else float("nan")
    base = next(iter(t.values()))["baseline"]["all"]["delta1"] if t else float("nan")
    return (f"{args.out_dir}: {result['real']['frames']} real frames; {n_in} of {len(result['comparison'])} "
            f"statistics within the real spread; transfer δ1 {base:.3f} -> {corr:.3f} (mean of {len(t)} models)")


if __name__ == "__main__":
    run_stage("realism", _paths, main)
