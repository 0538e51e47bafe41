"""Stage ``truth@<seq>``: ``python -m pipeline.truth <raw_dir> <truth.zarr> [overrides]``.

The true synthetic scene (``truth.ply``, and the moving cars of ``meta.json``) ray-cast at the
render stage's virtual cam2 views, per ``render.scales``: ``invdepth`` (A/m, 0 = no truth
surface) and ``dynamic`` (pixels the truth lacks) per scale group (meshedup.targets.truth). Published
atomically (:func:`meshedup.core.store.atomic_dir`, inside :func:`meshedup.targets.truth.render_truth`); for
real KITTI data (no ``truth.ply``) the store says ``available: false``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core.config import Params
from meshedup.targets.truth import render_truth
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("raw_dir", type=Path, help="output of the synthesize stage (data/raw/<seq>)")
    ap.add_argument("out", type=Path, help="zarr store to write (data/truth/<seq>.zarr)")


def main(args: argparse.Namespace, params: Params) -> str:
    s = render_truth(args.raw_dir, args.out, params)
    if not s["available"]:
        return f"{args.out}: no truth (available: false): {s['reason']}"
    per = ", ".join(f"{k}: {v['surface']:.1%} truth surface, {v['dynamic']:.2%} dynamic"
                    for k, v in s["scales"].items())
    return f"{args.out}: {s['frames']} frames, {s['moving_cars']} moving cars; {per}"


if __name__ == "__main__":
    run_stage("truth", _paths, main)
