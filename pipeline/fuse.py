"""Stage ``fuse@<seq>``: ``python -m pipeline.fuse <seq> <raw_dir> <stereo.zarr> <out_dir> [overrides]``.

TSDF fusion of the camera and laser meshes (see meshedup.recon.fusion) with the sequence's
fusion settings (:func:`meshedup.core.config.sequence_fusion`: its own camera truncation where
its input names one, as the real drive of ``realism.sequence`` does), published atomically:
camera.ply, laser.ply, camera.png, laser.png, report.json; with ``--timing PATH`` the
wall-clock times go to that JSON file (an uncached DVC output beside the folder, so the cached
folder is the same bytes on every machine).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from meshedup.core.config import Params, sequence_fusion
from meshedup.recon.fusion import run
from meshedup.core.store import atomic_dir, write_json
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("seq", help="sequence name, e.g. 00 (its fusion settings: sequence_fusion)")
    ap.add_argument("raw_dir", type=Path, help="output of the synthesize stage (data/raw/<seq>)")
    ap.add_argument("stereo", type=Path, help="stereo depth store (data/stereo/<seq>.zarr)")
    ap.add_argument("out", type=Path, help="output folder (data/fused/<seq>)")
    ap.add_argument("--timing", type=Path, default=None,
                    help="write the stage's timings here (data/fused/<seq>.timing.json)")


def main(args: argparse.Namespace, params: Params) -> str:
    params = dataclasses.replace(params, fusion=sequence_fusion(params, args.seq))
    with atomic_dir(args.out) as tmp:
        r, timing = run(args.raw_dir, args.stereo, tmp, params)
    if args.timing is not None:
        write_json(args.timing, timing)
    c, l = r["camera"], r["laser"]
    q = r["quality"]
    acc = ""
    if "camera" in q:
        acc = (f"; accuracy median camera {q['camera']['accuracy_median']:.3f} m, laser "
               f"{q['laser']['accuracy_median']:.3f} m; completeness camera "
               f"{q['camera']['completeness']:.2f}, laser {q['laser']['completeness']:.2f}")
    carved = ""
    if params.fusion.carve_views > 0:
        carved = (f"; carved {c['vertices_carved']} camera and {l['vertices_carved']} laser "
                  "vertices (seen through)")
    return (f"{args.out}: camera {c['triangles']} triangles ({c['frames_integrated']} frames), "
            f"laser {l['triangles']} triangles ({l['frames_integrated']} frames){acc}{carved}")


if __name__ == "__main__":
    run_stage("fuse", _paths, main)
