"""Stage seeds: ``python -m pipeline.seeds [--checkpoints DIR] <fold> <features_dir> <gt_dir> <out_dir>``.

The spread over training seeds: trains the fold's model again with every seed of
``params.seed_spread`` (everything else as the train stage: :func:`meshedup.learn.train.train_fold`
with ``train.seed`` replaced) into ``<out_dir>/<seed>/model.pt``, and writes
``<out_dir>/seeds.json`` (the fold, the shipped model's seed and the extra seeds). The evaluate
stage scores these models beside the shipped one. With ``seed_spread: []`` only ``seeds.json``
is written. Resumable checkpoints in ``--checkpoints`` (default ``<out_dir>.checkpoints``, outside
the stage's DVC output), one folder per seed. Publishes ``<out_dir>`` atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from meshedup.core import store
from meshedup.core.config import Params
from pipeline._stage import run_stage

SEEDS_JSON = "seeds.json"
"""The listing the evaluate stage reads (``{"fold", "train_seed", "seeds"}``)."""


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("fold", help="held-out sequence name, e.g. 06")
    ap.add_argument("features_dir", type=Path, help="folder of <seq>.zarr feature stores")
    ap.add_argument("gt_dir", type=Path, help="folder of <seq>.zarr ground-truth stores")
    ap.add_argument("out_dir", type=Path, help="output folder data/seeds/<fold> (<seed>/model.pt, seeds.json)")
    ap.add_argument("--checkpoints", type=Path, default=None,
                    help="resumable checkpoints, <seed>/ per seed (default <out_dir>.checkpoints)")


def main(args: argparse.Namespace, params: Params) -> str:
    from meshedup.learn.train import train_fold

    ckpt_root = args.checkpoints or args.out_dir.with_name(args.out_dir.name + ".checkpoints")
    with store.atomic_dir(args.out_dir) as tmp:
        for seed in params.seed_spread:
            p = dataclasses.replace(params, train=dataclasses.replace(params.train, seed=int(seed)))
            res = train_fold(p, args.fold, args.features_dir, args.gt_dir, tmp / str(seed),
                             checkpoint_dir=ckpt_root / str(seed))
            if not res.finished:
                raise RuntimeError(f"fold {args.fold}, seed {seed}: training stopped before its schedule ended")
        store.write_json(tmp / SEEDS_JSON, {"fold": args.fold, "train_seed": int(params.train.seed),
                                            "seeds": [int(s) for s in params.seed_spread]})
    return (f"{args.out_dir}: fold {args.fold}: {len(params.seed_spread)} further seed(s) "
            f"{list(params.seed_spread)} beside train.seed {params.train.seed}")


if __name__ == "__main__":
    run_stage("seeds", _paths, main)
