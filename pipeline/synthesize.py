"""Stage synthesize@<seq>: ``python -m pipeline.synthesize <seq> <out_raw_dir> [overrides]``.

``data.source: synthetic`` generates the sequence (KITTI layout + truth.ply + meta.json) into
``out_raw_dir``; ``data.source: kitti`` validates ``data.kitti_root`` for ``seq`` and writes
only ``meta.json`` pointing at it (no copying); ``data.source: kitti_raw`` converts the
sequence's drive and frame range (``data.kitti_raw``, same order as ``data.sequences``) into the
odometry layout under ``out_raw_dir/dataset`` (calib, times and poses computed, images and scans
hard-linked or copied; meshedup.kitti_raw). Published atomically either way.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup import kitti, kitti_raw
from meshedup.config import ConfigError, Params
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
    if params.data.source == "kitti_raw":
        return _kitti_raw(seq, args.out, params)
    seed_of(params.synth, seq)  # clear error before any work
    with atomic_dir(args.out) as tmp:
        meta = generate_sequence(params, seq, tmp,
                                 wrap=lambda it: progress(it, desc=f"synthesize {seq}", total=params.synth.frames))
    t = meta["timings"]
    n = params.synth.frames
    return (f"synthetic {seq} (seed {meta['seed']}): {n} frames -> {args.out}; per frame "
            f"render {t['render'] / n:.3f} s, lidar {t['lidar'] / n:.3f} s, write {t['write'] / n:.3f} s")


def _kitti_raw(seq: str, out: Path, params: Params) -> str:
    if seq not in params.data.sequences:
        raise ConfigError(f"sequence '{seq}' is not one of data.sequences {params.data.sequences}, "
                          "so it has no data.kitti_raw entry")
    spec = params.data.kitti_raw[params.data.sequences.index(seq)]
    drive = kitti_raw.read_drive(Path(spec.drive), Path(spec.calib_dir) if spec.calib_dir else None,
                                 spec.first, spec.last)
    with atomic_dir(out) as tmp:
        kitti_raw.write_raw_dir(drive, tmp, seq)
    return (f"kitti_raw {seq}: frames {drive.first}..{drive.last} of {drive.drive_dir} "
            f"-> {out}/dataset ({len(drive)} frames)")


if __name__ == "__main__":
    run_stage("synthesize", _paths, main)
