"""Stage ``fuse@<seq>``: ``python -m pipeline.fuse <raw_dir> <stereo.zarr> <out_dir> [overrides]``.

TSDF fusion of the camera and laser meshes (see meshedup.fusion), published atomically:
camera.ply, laser.ply, camera.png, laser.png, report.json.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.config import Params
from meshedup.fusion import run
from meshedup.store import atomic_dir
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("raw_dir", type=Path, help="output of the synthesize stage (data/raw/<seq>)")
    ap.add_argument("stereo", type=Path, help="stereo depth store (data/stereo/<seq>.zarr)")
    ap.add_argument("out", type=Path, help="output folder (data/fused/<seq>)")


def main(args: argparse.Namespace, params: Params) -> str:
    with atomic_dir(args.out) as tmp:
        r = run(args.raw_dir, args.stereo, tmp, params)
    c, l = r["camera"], r["laser"]
    q = r["quality"]
    acc = ""
    if "camera" in q:
        acc = (f"; accuracy median camera {q['camera']['accuracy_median']:.3f} m, laser "
               f"{q['laser']['accuracy_median']:.3f} m; completeness camera "
               f"{q['camera']['completeness']:.2f}, laser {q['laser']['completeness']:.2f}")
    return (f"{args.out}: camera {c['triangles']} triangles ({c['frames_integrated']} frames), "
            f"laser {l['triangles']} triangles ({l['frames_integrated']} frames){acc}")


if __name__ == "__main__":
    run_stage("fuse", _paths, main)
