"""Stage train: ``python -m pipeline.train [--checkpoints DIR] <fold> <features_dir> <gt_dir>
<model_dir> [key=value ...]`` (options before the paths: argparse cannot take an option
between the paths and the trailing overrides).

Trains the FCRN of one leave-one-out fold (the held-out sequence ``fold``) on the other
sequences (meshedup.learn.train); writes ``<model_dir>/model.pt`` and DVCLive logs in
``<model_dir>/live``; resumable checkpoints in ``--checkpoints`` (default
``<model_dir>/checkpoints``, kept outside the stage's DVC outputs). Multi-GPU:
``torchrun --nproc-per-node=N -m pipeline.train ...``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core.config import Params
from meshedup.learn.train import TrainCallback, train_fold
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("fold", help="held-out sequence name, e.g. 06")
    ap.add_argument("features_dir", type=Path, help="folder of <seq>.zarr feature stores")
    ap.add_argument("gt_dir", type=Path, help="folder of <seq>.zarr ground-truth stores")
    ap.add_argument("model_dir", type=Path, help="output folder (model.pt, live/)")
    ap.add_argument("--checkpoints", type=Path, default=None,
                    help="resumable checkpoint folder (default <model_dir>/checkpoints)")


class LiveLogger(TrainCallback):
    """Every epoch's metrics to DVCLive (``<model_dir>/live``: metrics.json and plots). A resumed
    run replays its checkpointed history first (DVC removes the files before rerunning a stage,
    so they are rebuilt from the checkpoint)."""

    def __init__(self, live_dir: Path) -> None:
        self.live_dir = live_dir
        self.live = None

    def on_start(self, history) -> None:
        from dvclive import Live

        self.live = Live(dir=str(self.live_dir), dvcyaml=False, save_dvc_exp=False, report=None)
        for m in history:
            self.on_epoch(-1, m)

    def on_epoch(self, epoch: int, metrics: dict[str, float]) -> None:
        for k, v in metrics.items():
            self.live.log_metric(k, v)
        self.live.next_step()

    def on_end(self) -> None:
        self.live.end()


def main(args: argparse.Namespace, params: Params) -> str:
    res = train_fold(params, args.fold, args.features_dir, args.gt_dir, args.model_dir,
                     checkpoint_dir=args.checkpoints, callbacks=[LiveLogger(args.model_dir / "live")])
    last = res.history[-1] if res.history else {}
    return (f"fold {args.fold}: {res.epochs_run} epochs run, "
            + ", ".join(f"{k} {last[k]:.4g}" for k in ("train/loss", "val/rmse", "val/rmse_zero") if k in last)
            + f" -> {res.model_path}")


if __name__ == "__main__":
    run_stage("train", _paths, main)
