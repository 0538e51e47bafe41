"""Benchmark: seconds per synthetic frame, split into stereo-pair render, lidar scan and write.

    python bench/bench_synth.py [--frames 10] [--seq 00] [overrides ...]

Prints, per phase, seconds per frame for the full-size default config and ratios against an
in-run baseline (one render of the colour stereo pair, i.e. cam2 + cam3, with the same rig).
The grey pair (cam0/cam1) is rendered too (KITTI layout), so "render" is 4 camera renders.
CPU time is shown beside wall time because other processes may share the cores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from meshedup.core.config import load_params
from meshedup.synth.camera import CameraRig
from meshedup.synth.generate import generate_sequence, plan_sequence


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seq", default="00")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    default_frames = load_params(args.params, args.overrides).synth.frames
    params = load_params(args.params, [f"synth.frames={args.frames}", *args.overrides])
    cfg = params.synth

    t0 = time.perf_counter()
    plan = plan_sequence(cfg, args.seq)
    t_plan = time.perf_counter() - t0
    t0 = time.perf_counter()
    rig = CameraRig(plan.scene, cfg, params.render.platform)
    t_rig = time.perf_counter() - t0
    gl = rig.gl_renderer()
    T_cam0_cam = [np.linalg.inv(plan.calib.T_cam_cam0(c)) for c in (2, 3)]
    rig.render(plan.trajectory.T_G_cam0[0] @ T_cam0_cam[0])  # warm-up (shader compile, uploads)
    pair = []
    for i in range(args.frames):
        t = time.perf_counter()
        for T in T_cam0_cam:
            rig.render(plan.trajectory.T_G_cam0[i] @ T)
        pair.append(time.perf_counter() - t)
    rig.close()
    baseline = float(np.median(pair))

    with tempfile.TemporaryDirectory() as tmp:
        w0, c0 = time.perf_counter(), time.process_time()
        meta = generate_sequence(params, args.seq, Path(tmp))
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    n = args.frames
    t = {k: v / n for k, v in meta["timings"].items()}
    faces = sum(len(p.faces) for p in plan.scene.static)
    print(f"synthetic frame benchmark: seq {args.seq}, {n} frames, {cfg.image_width}x{cfg.image_height}, "
          f"lidar {cfg.lidar.rings}x{cfg.lidar.azimuth_steps} rays, {faces} static triangles; GL: {gl}")
    print(f"  scene plan (once)            {t_plan:7.3f} s")
    print(f"  renderer set-up (once)       {t_rig:7.3f} s")
    print(f"  baseline: stereo pair render {baseline:7.3f} s/frame  (median, 2 renders)")
    print(f"  render, 4 cameras            {t['render']:7.3f} s/frame  ({t['render'] / baseline:4.2f}x baseline)")
    print(f"  lidar scan                   {t['lidar']:7.3f} s/frame  ({t['lidar'] / baseline:4.2f}x baseline)")
    print(f"  noise + PNG/bin write        {t['write']:7.3f} s/frame  ({t['write'] / baseline:4.2f}x baseline)")
    per_frame = sum(t.values())
    print(f"  total per frame              {per_frame:7.3f} s/frame")
    print(f"  whole sequence               {wall:7.2f} s wall, {cpu:7.2f} s CPU of this process "
          f"(EGL/llvmpipe threads included)")
    setup = wall - per_frame * n
    print(f"  => default {default_frames} frames x 3 sequences ~ "
          f"{3 * (setup + default_frames * per_frame):.0f} s wall at this load")


if __name__ == "__main__":
    main()
