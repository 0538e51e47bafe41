"""Stage synthesize@<seq>: ``python -m pipeline.synthesize <seq> <out_raw_dir> [overrides]``.

Each sequence has a source (``data.inputs.<seq>``, else ``data.source``; see
:func:`meshedup.core.config.sequence_input`): ``synthetic`` generates it (KITTI layout +
truth.ply + meta.json) into ``out_raw_dir``; ``kitti`` validates an odometry tree and writes only
``meta.json`` pointing at it (no copying), or, for a frame selection, links the selected frames
into ``out_raw_dir/dataset``; ``kitti_raw`` converts a raw drive's frame selection into the
odometry layout under ``out_raw_dir/dataset`` (calib, times and poses computed, images and
scans hard-linked or copied; meshedup.io.kitti_raw). Published atomically either way.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from meshedup.io import kitti, kitti_raw
from meshedup.core.config import Params, SequenceInput, sequence_input
from meshedup.core.progress import progress
from meshedup.core.store import atomic_dir, write_json
from meshedup.synth.generate import generate_sequence, seed_of
from pipeline._stage import run_stage

log = logging.getLogger("meshedup")


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("seq", help="sequence name, e.g. 00")
    ap.add_argument("out", type=Path, help="output folder, e.g. data/raw/00")


def main(args: argparse.Namespace, params: Params) -> str:
    seq: str = args.seq
    spec = sequence_input(params, seq)
    if spec.source == "kitti":
        return _kitti(seq, args.out, spec)
    if spec.source == "kitti_raw":
        return _kitti_raw(seq, args.out, spec)
    seed_of(params.synth, seq)  # clear error before any work
    with atomic_dir(args.out) as tmp:
        meta = generate_sequence(params, seq, tmp,
                                 wrap=lambda it: progress(it, desc=f"synthesize {seq}", total=params.synth.frames))
    # the machine's description goes to the log only: meta.json is cached and hashed by DVC
    log.info("OpenGL renderer: %s", meta["gl_renderer"])
    t = meta["timings"]
    n = params.synth.frames
    return (f"synthetic {seq} (seed {meta['seed']}): {n} frames -> {args.out}; per frame "
            f"render {t['render'] / n:.3f} s, lidar {t['lidar'] / n:.3f} s, write {t['write'] / n:.3f} s")


def _kitti(seq: str, out: Path, spec: SequenceInput) -> str:
    """An odometry sequence: validated and read where it is, or (a frame selection) linked."""
    root = Path(spec.root).expanduser().resolve()  # type: ignore[arg-type]
    src = kitti.KittiSequence(root, spec.seq or seq)
    whole = spec.first == 0 and spec.last in (None, len(src) - 1) and spec.step == 1
    if whole:
        src.validate()
    elif len(src.poses) != len(src):  # a selection: only its frames' files must exist
        raise kitti.KittiFormatError(f"{src.poses_path}: {len(src.poses)} poses but {len(src)} "
                                     f"frames in {src.seq_dir / 'times.txt'}")
    meta = {"source": "kitti", "root": str(root), "seq": src.seq, "frames": len(src)}
    what = "validated"
    with atomic_dir(out) as tmp:
        if not whole:
            last = len(src) - 1 if spec.last is None else spec.last
            sel = kitti.write_subset(src, tmp / "dataset", seq, range(spec.first, last + 1, spec.step))
            meta.update(seq=seq, frames_of={"seq": src.seq, "first": spec.first, "last": last,
                                            "step": spec.step}, frames=len(sel))
            what = f"frames {spec.first}..{last} step {spec.step} linked"
        write_json(tmp / kitti.META_FILE, meta)
    return f"kitti {seq}: {meta['frames']} frames of {root} sequence {src.seq} {what}"


def _kitti_raw(seq: str, out: Path, spec: SequenceInput) -> str:
    drive = kitti_raw.read_drive(Path(spec.drive), Path(spec.calib_dir) if spec.calib_dir else None,  # type: ignore[arg-type]
                                 spec.first, spec.last, spec.step)
    with atomic_dir(out) as tmp:
        kitti_raw.write_raw_dir(drive, tmp, seq)
    return (f"kitti_raw {seq}: frames {drive.first}..{drive.last} step {drive.step} of {drive.drive_dir} "
            f"-> {out}/dataset ({len(drive)} frames)")


if __name__ == "__main__":
    run_stage("synthesize", _paths, main)
