"""Stage ``remesh@<fold>``: ``python -m pipeline.remesh <fold> <features.zarr> <eval_dir>
<fused_dir> <raw_dir> <out_dir> [--truth truth.zarr] [overrides]``.

Re-fusion of the held-out sequence's inverse depth along the virtual cameras at the model's training scale
(control = camera mesh uncorrected, reference = the strongest filler, corrected = the network's
output) into ``control.ply``, ``reference.ply``, ``corrected.ply``, and the mesh metrics of those
and of the camera and laser meshes against the true scene (or the laser mesh on real data):
``metrics.json``, ``errors/<mesh>.ply``, ``errors.png`` (meshedup.eval.remesh). The re-fusion
uses the sequence's own fusion settings, as its fuse stage did (:func:`meshedup.core.config.sequence_fusion`).
Published atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from meshedup.core.config import Params, sequence_fusion
from meshedup.eval.remesh import Inputs, run
from meshedup.core.store import atomic_dir
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("fold", help="held-out sequence (names the fold)")
    ap.add_argument("features", type=Path, help="features store of the held-out sequence (data/features/<fold>.zarr)")
    ap.add_argument("eval_dir", type=Path, help="the fold's evaluation (data/eval/<fold>: pred.zarr, details.json)")
    ap.add_argument("fused", type=Path, help="camera and laser meshes (data/fused/<fold>)")
    ap.add_argument("raw_dir", type=Path, help="raw sequence (data/raw/<fold>; truth.ply if synthetic)")
    ap.add_argument("out", type=Path, help="output folder (data/corrected/<fold>)")
    ap.add_argument("--truth", type=Path, default=None,
                    help="truth store (data/truth/<fold>.zarr): counts integrated fills without a true surface")


def main(args: argparse.Namespace, params: Params) -> str:
    inp = Inputs(features=args.features, pred=args.eval_dir / "pred.zarr",
                 details=args.eval_dir / "details.json", fused=args.fused, raw=args.raw_dir,
                 truth_store=args.truth)
    params = dataclasses.replace(params, fusion=sequence_fusion(params, args.fold))
    with atomic_dir(args.out) as tmp:
        m = run(inp, tmp, params, args.fold)
    tau = f"{min(params.remesh.taus, key=lambda t: abs(t - params.fusion.completeness_tol)):g}"
    rows = ", ".join(f"{k} {v['fscore'][tau]['f']:.3f}" for k, v in m["meshes"].items())
    return (f"{args.out}: F@{tau} m vs {m['reference_surface']}: {rows}; "
            f"{m['seconds']['total']:.1f} s")


if __name__ == "__main__":
    run_stage("remesh", _paths, main)
