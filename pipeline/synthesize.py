"""Stage synthesize@<seq>: ``python -m pipeline.synthesize <seq> <out_raw_dir> [overrides]``.

``data.source: synthetic`` generates the sequence (KITTI layout + truth.ply + meta.json) into
``out_raw_dir``; ``data.source: kitti`` validates ``data.kitti_root`` for ``seq`` and writes
only ``meta.json`` pointing at it (no copying). Published atomically either way.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup import kitti
from meshedup.config import Params
from meshedup.progress import progress
from meshedup.store import atomic_dir, write_json
from meshedup.synth.generate import generate_sequence, seed_of
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("seq", help="sequence name, e.g. 00")
    ap.add_argument("out", type=Path, help="output folder, e.g. data/raw/00")


def main(args: argparse.Namespace, params: Params) -> str:
    seq: str = args.seq
    if params.data.source == "kitti":
        root = Path(params.data.kitti_root).expanduser().resolve()  # type: ignore[arg-type]
        seqobj = kitti.KittiSequence(root, seq).validate()
        with atomic_dir(args.out) as tmp:
            write_json(tmp / kitti.META_FILE, {"source": "kitti", "root": str(root), "seq": seq,
                                               "frames": len(seqobj)})
        return f"kitti {seq}: {len(seqobj)} frames validated under {root}"
    seed_of(params.synth, seq)  # clear error before any work
    with atomic_dir(args.out) as tmp:
        meta = generate_sequence(params, seq, tmp,
                                 wrap=lambda it: progress(it, desc=f"synthesize {seq}", total=params.synth.frames))
    t = meta["timings"]
    n = params.synth.frames
    return (f"synthetic {seq} (seed {meta['seed']}): {n} frames -> {args.out}; per frame "
            f"render {t['render'] / n:.3f} s, lidar {t['lidar'] / n:.3f} s, write {t['write'] / n:.3f} s")


if __name__ == "__main__":
    run_stage("synthesize", _paths, main)
