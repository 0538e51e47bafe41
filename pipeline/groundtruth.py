"""Stage groundtruth: ``python -m pipeline.groundtruth <features.zarr> <gt.zarr>``.

Δgt = A/d_c - A/d_l and its mask per scale group (meshedup.targets.groundtruth).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core.config import Params
from meshedup.targets.groundtruth import build_groundtruth
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("features", type=Path, help="feature store data/features/<seq>.zarr")
    ap.add_argument("out", type=Path, help="ground-truth store data/gt/<seq>.zarr")


def main(args: argparse.Namespace, params: Params) -> str:
    summary = build_groundtruth(args.features, args.out, params.data.A)
    fr = ", ".join(f"{k}: {v:.1%} valid" for k, v in summary.items())
    return f"{args.out}: {fr}"


if __name__ == "__main__":
    run_stage("groundtruth", _paths, main)
