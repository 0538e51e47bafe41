"""Stage ``stereo@<seq>``: ``python -m pipeline.stereo <raw_dir> <out.zarr> [overrides]``.

Stereo depth maps of image_2/image_3 (see meshedup.recon.stereo), published atomically.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core.config import Params
from meshedup.recon.stereo import run
from meshedup.core.store import atomic_dir
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("raw_dir", type=Path, help="output of the synthesize stage (data/raw/<seq>)")
    ap.add_argument("out", type=Path, help="zarr store to write (data/stereo/<seq>.zarr)")


def main(args: argparse.Namespace, params: Params) -> str:
    with atomic_dir(args.out) as tmp:
        s = run(args.raw_dir, tmp, params)
    return (f"{args.out}: {s['frames']} frames {s['width']}x{s['height']}, "
            f"valid {100 * s['valid_fraction']:.1f}%")


if __name__ == "__main__":
    run_stage("stereo", _paths, main)
