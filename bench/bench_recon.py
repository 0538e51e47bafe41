"""Benchmark of the reconstruction stages (not a test): stereo and both fusion volumes.

Prints, on the first ``--frames`` frames of a raw sequence (default ``data/raw/00``):

- stereo: seconds per frame (``stereo.workers`` = 1, and 2 when ``--workers 2``);
- fusion, per volume (camera, laser): seconds per frame of the stage's loop (read, prepare,
  integrate; preparation runs ``fusion.prefetch`` frames ahead in a thread) beside a bare
  loop of ``volume.integrate`` over the same prepared frames into a fresh volume, in the same
  run; the ratio is the stage's overhead (aim <= 1.2; the laser's includes projecting each
  scan into its virtual views, the camera's reading depth and PNG);
- mesh extraction seconds vs frames integrated (open3d's legacy extraction is single-threaded).

Usage: ``python bench/bench_recon.py [--raw data/raw/00] [--frames 30] [--workers 2]``.
Wall seconds on a shared machine are noisy; CPU seconds (all threads) are printed beside them.
On a busy machine run it with ``OMP_NUM_THREADS=1`` (open3d's OpenMP threads spin while
waiting, which inflates CPU time under contention): the CPU ratios then measure work.
"""

from __future__ import annotations

import argparse
import itertools
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from targets import pool_bound, report

from meshedup.recon import fusion
from meshedup.core.config import load_params
from meshedup.io.kitti import KittiSequence, open_raw
from meshedup.recon.stereo import depth_frames
from meshedup.core.store import FrameWriter, create_group

CORES = os.cpu_count() or 1


class Clock:
    """Wall and process-CPU seconds of a block."""

    def __enter__(self) -> "Clock":
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self.w0
        self.cpu = time.process_time() - self.c0


class Head(KittiSequence):
    """The first ``n`` frames of a sequence."""

    def __init__(self, seq: KittiSequence, n: int) -> None:
        super().__init__(root=seq.root, seq=seq.seq, meta=seq.meta)
        self.n = min(n, len(seq))

    def __len__(self) -> int:
        return self.n

    @property
    def poses(self) -> np.ndarray:  # type: ignore[override]
        return super().poses[: self.n]


def bench_stereo(seq: KittiSequence, params, workers: list[int], store: Path) -> None:  # noqa: ANN001
    n = len(seq)
    w, h = seq.image_size
    ref = None
    walls, cpus = {}, {}
    for nw in workers:
        cfg = type(params.stereo)(**{**params.stereo.__dict__, "workers": nw})
        kids0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        with Clock() as c:
            frames = list(depth_frames(seq, cfg))
        kids1 = resource.getrusage(resource.RUSAGE_CHILDREN)   # the pool's workers, reaped at its end
        pool_cpu = (kids1.ru_utime + kids1.ru_stime) - (kids0.ru_utime + kids0.ru_stime)
        walls[nw], cpus[nw] = c.wall, c.cpu + pool_cpu
        print(f"stereo  workers={nw}: {c.wall / n:.3f} s/frame wall, {c.cpu / n:.3f} s/frame CPU "
              f"(main process), {cpus[nw] / n:.3f} with its workers [{w}x{h}, {cfg.num_disparities} "
              f"disparities, {cfg.mode}, lr_check={cfg.lr_check}]")
        if ref is None:
            ref = frames
            g = create_group(store)
            wr = FrameWriter(g, "depth", n, (h, w), params.stereo.shard_frames)
            for f in frames:
                wr.append(f)
            wr.close()
        else:
            same = all(np.array_equal(a, b) for a, b in zip(ref, frames))
            # one worker already runs OpenCV's own threads
            print(f"        identical to workers={workers[0]}: {same}; "
                  f"{pool_bound(walls, cpus, nw, CORES)}")
            report(f"stereo: workers={nw} speed-up over workers={workers[0]} (outputs identical: {same})",
                   walls[workers[0]] / walls[nw], 1.6, at_most=False)


def bench_volume(name: str, make_inputs, volume_factory, n: int, ahead: int) -> None:  # noqa: ANN001
    """Stage loop (read + prepare + integrate) vs a bare ``volume.integrate`` loop over the same
    prepared images. The bare loop runs once before (warm-up: allocator, OpenMP pool) and once
    after the stage loop; the ratio uses the faster bare run."""
    items = [x for _, it in make_inputs() for x in (it if isinstance(it, list) else [it]) if x.valid > 0]

    def bare() -> Clock:
        vol = volume_factory()
        with Clock() as c:
            for x in items:
                vol.integrate(x.rgbd, x.intrinsic, x.extrinsic)
        return c

    with Clock() as prep:                   # reading and preparing alone, in this thread
        for _ in make_inputs():
            pass
    first = bare()
    stats = fusion.VolumeStats(frames=n)
    vol = volume_factory()
    with Clock() as stage:
        fusion.integrate_all(vol, make_inputs(), stats, name, ahead)
    loop = min(first, bare(), key=lambda c: c.wall)
    print(f"fusion  {name:6s}: stage {stage.wall / n:.3f} s/frame wall ({stage.cpu / n:.3f} CPU), "
          f"bare integrate loop {loop.wall / n:.3f} s/frame wall ({loop.cpu / n:.3f} CPU), "
          f"overhead ratio {stage.wall / loop.wall:.2f} wall, {stage.cpu / loop.cpu:.2f} CPU "
          f"[{len(items)} depth images]")
    # however well preparation overlaps integration, C cores must do both jobs' CPU seconds
    floor = max(1.0, (prep.cpu + loop.cpu) / (CORES * loop.wall))
    print(f"        preparation alone {prep.wall / n:.3f} s/frame wall ({prep.cpu / n:.3f} CPU); with "
          f"perfect overlap the ratio cannot fall below {floor:.2f} on {CORES} cores")
    report(f"fusion {name}: stage / bare integrate loop (wall)", stage.wall / loop.wall, 1.2, at_most=True)


def bench_extraction(name: str, make_inputs, volume_factory, n: int, marks: list[int]) -> None:  # noqa: ANN001
    vol = volume_factory()
    done = 0
    for i, item in make_inputs():
        for x in item if isinstance(item, list) else [item]:
            if x.valid:
                vol.integrate(x.rgbd, x.intrinsic, x.extrinsic)
        done = i + 1
        if done in marks:
            with Clock() as c:
                mesh = vol.extract_triangle_mesh()
            print(f"extract {name:6s}: {done:3d} frames -> {len(mesh.triangles):7d} triangles in "
                  f"{c.wall:.3f} s wall ({c.cpu:.3f} CPU)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--raw", type=Path, default=Path("data/raw/00"))
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--workers", type=int, default=1, help="also time stereo with this many workers")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    params = load_params(args.params, args.overrides)
    seq = Head(open_raw(args.raw), args.frames)
    n = len(seq)
    print(f"{args.raw}: {n} frames")
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "stereo.zarr"
        bench_stereo(seq, params, sorted({1, args.workers}), store)
        cfg = params.fusion
        depth = fusion.open_depth(store, n, seq.image_size)
        cam_inputs = lambda: fusion.camera_inputs(seq, depth, store, cfg)  # noqa: E731
        las_inputs = lambda: itertools.islice(fusion.laser_inputs(seq, cfg), n)  # noqa: E731
        cam_vol = lambda: fusion.new_volume(cfg, True, cfg.camera_stride, cfg.camera_sdf_trunc)  # noqa: E731
        las_vol = lambda: fusion.new_volume(cfg, False, cfg.laser_stride)  # noqa: E731
        bench_volume("camera", cam_inputs, cam_vol, n, cfg.prefetch)
        bench_volume("laser", las_inputs, las_vol, n, cfg.prefetch)
        marks = sorted({max(1, n // 4), max(1, n // 2), n})
        bench_extraction("camera", cam_inputs, cam_vol, n, marks)
        bench_extraction("laser", las_inputs, las_vol, n, marks)


if __name__ == "__main__":
    main()
