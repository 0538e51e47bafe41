"""Stage report: ``python -m pipeline.report <eval_dir_root> <report_dir>``.

Averages the folds of ``params.folds`` found under ``<eval_dir_root>/<fold>/`` (and the reduced
models under ``<eval_dir_root>/<fold>_reduced/``) with :func:`meshedup.report.summary.build_report`;
publishes ``<report_dir>/{metrics.json, report.md, figures/}`` atomically.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core import store
from meshedup.core.config import Params
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("eval_root", type=Path, help="data/eval (holds <fold>/metrics.json)")
    ap.add_argument("report_dir", type=Path, help="output folder data/report")
    ap.add_argument("--metrics", type=Path, default=None,
                    help="write the mean headline metrics here (data/metrics/mean.json, git-tracked)")
    ap.add_argument("--meshes", type=Path, default=None,
                    help="mesh scores of the remesh stage (data/corrected: <fold>/metrics.json)")
    ap.add_argument("--realism", type=Path, default=None,
                    help="the realism stage's comparison and transfer (data/realism/realism.json)")


def main(args: argparse.Namespace, params: Params) -> str:
    from meshedup.depth.metrics import nan_to_none
    from meshedup.report.summary import build_report, mean_headline

    with store.atomic_dir(args.report_dir) as tmp:
        s = build_report(args.eval_root, params, tmp, args.meshes, args.realism)
    c = s["checks"]
    m = s["mean"][c["scale"]]
    if args.metrics is not None:
        store.write_json(args.metrics, nan_to_none(mean_headline(s)))
    return (f"{args.report_dir}: mean of {len(s['folds'])} folds at {c['scale']}: RMSE "
            f"{m['baseline']['pooled']['rmse']:.4f} -> {m['corrected']['pooled']['rmse']:.4f}, δ1 "
            f"{m['baseline']['pooled']['delta1']:.3f} -> {m['corrected']['pooled']['delta1']:.3f}; "
            f"beats baseline on every fold: {c['corrected_beats_baseline_every_fold']}")


if __name__ == "__main__":
    run_stage("report", _paths, main)
