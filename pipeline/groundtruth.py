"""Stage groundtruth: ``python -m pipeline.groundtruth <features.zarr> <gt.zarr> --raw <raw dir>``.

Δgt = A/d_c - A/d_l and its mask per scale group (meshedup.targets.groundtruth); with
``data.laser_support: nearest_return`` the sequence's laser scans (``--raw``, the synthesize
stage's output) say where the laser measured.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core.config import Params
from meshedup.core.errors import InputError
from meshedup.io.kitti import open_raw
from meshedup.targets.groundtruth import build_groundtruth, nearest_return
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("features", type=Path, help="feature store data/features/<seq>.zarr")
    ap.add_argument("out", type=Path, help="ground-truth store data/gt/<seq>.zarr")
    ap.add_argument("--raw", type=Path, help="the sequence's data/raw/<seq> (its laser scans); "
                    "needed by data.laser_support=nearest_return")


def main(args: argparse.Namespace, params: Params) -> str:
    near, rule = 0.0, ""
    if params.data.laser_support == "nearest_return":
        if args.raw is None:
            raise InputError("data.laser_support=nearest_return needs --raw data/raw/<seq>")
        depth, frame = nearest_return(open_raw(args.raw), params.fusion.laser_min_depth)
        near = depth - params.fusion.voxel_length
        rule = (f"; laser surfaces nearer than {near:.2f} m left out (nearest return {depth:.2f} m, "
                f"frame {frame}, less fusion.voxel_length)")
    summary = build_groundtruth(args.features, args.out, params.data.A, min_laser_depth=max(near, 0.0))
    fr = ", ".join(f"{k}: {v:.1%} valid" for k, v in summary.items())
    return f"{args.out}: {fr}{rule}"


if __name__ == "__main__":
    run_stage("groundtruth", _paths, main)
