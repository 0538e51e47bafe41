"""Benchmark of the feature renderer (prints figures; not a test).

1. Frames/s per scale of the full feature set (both meshes: ids, exact features, rgb) on each
   backend, beside a bare pyrender depth-only render of the same mesh at the same scale in the
   same run (the ratio is the cost of exact features over "just rasterise"), and what the two
   id passes alone cost against it.
2. Peak memory (max RSS of a fresh ``python -m pipeline.render`` process) for N and 2N frames:
   streaming frame by frame, it must stay flat. Also the stage's wall time with and without EXR.
3. pyrender vs raycast triangle-id agreement on the same views, raw and after the exact
   refinement (``meshedup.render.triangles.refine_ids``; the stored ids are refined).
4. With ``--workers N``: the stage's wall time with ``render.workers`` = 1 and N on the same
   frames in the same run (the parallel frame loop's speed-up) and whether the stores agree.

Usage::

    python bench/bench_render.py                       # synthetic TSDF scene, KITTI camera
    python bench/bench_render.py --fused data/fused/00 --raw data/raw/00   # the real meshes
    python bench/bench_render.py --frames 20 --memory-frames 8 --workers 2
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from targets import pool_bound, report

from meshedup.core.config import load_params

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import render_fixtures as fx  # noqa: E402  (the tests' scene fixtures)
from meshedup.render.backends import open_backend
from meshedup.render.camera import Camera, pixel_rays, scale_intrinsics
from meshedup.render.sequence import open_inputs, render_frame
from meshedup.render.triangles import load_mesh, refine_ids

ROOT = Path(__file__).resolve().parents[1]


def _synthetic(tmp: Path, frames: int, params) -> tuple[Path, Path]:
    """A street-like TSDF scene and a KITTI-sized raw sequence driving through it."""
    s = params.synth
    v, f, c = fx.fused_like_mesh(voxel=0.03)
    fused = tmp / "fused"
    fx.write_mesh(fused / "camera.ply", v, f, c)
    fx.write_mesh(fused / "laser.ply", v, f, c)
    K = np.array([[s.focal, 0, s.cx], [0, s.focal, s.cy], [0, 0, 1.0]])
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 2, 3] = np.linspace(0.0, 1.5, frames)
    poses[:, 0, 3] = np.linspace(-0.3, 0.3, frames)
    raw = fx.write_sequence(tmp / f"raw{frames}", poses, K, s.image_width, s.image_height)
    return raw, fused


def _fps(fn, n: int) -> float:
    fn(0)                                     # warm-up (shader compile, buffers)
    t = time.perf_counter()
    for i in range(n):
        fn(i)
    return n / (time.perf_counter() - t)


def speed(raw: Path, fused: Path, params, frames: int) -> None:
    inputs = open_inputs(raw, fused)
    meshes = {"camera": load_mesh(inputs.camera_ply), "laser": load_mesh(inputs.laser_ply)}
    print(f"meshes: camera {meshes['camera'].n_triangles} triangles, laser {meshes['laser'].n_triangles}")
    from meshedup.io.kitti import open_raw

    seq = open_raw(raw)
    image = seq.image(2, 0)
    n = min(frames, len(inputs.poses))
    backends = {name: open_backend(name, meshes, params.render.znear, params.render.zfar,
                                   params.render.platform) for name in ("pyrender", "raycast")}
    print(f"\n{'scale':>6} {'size':>9} {'depth-only GL':>14} {'full pyrender':>14} {'full raycast':>13} "
          f"{'ratio GL':>9} {'ratio rc':>9} {'ids agree raw / refined':>24}")
    costs = []
    for scale in params.render.scales:
        K, w, h = scale_intrinsics(inputs.K, inputs.width, inputs.height, scale)
        rays = pixel_rays(K, w, h)
        cams = [Camera(K, w, h, inputs.poses[i % len(inputs.poses)]) for i in range(n)]
        gl_be = backends["pyrender"]
        base = _fps(lambda i: gl_be.depth("camera", cams[i]), n)
        id_pass = {k: _fps(lambda i, k=k: gl_be.ids(k, cams[i]), n) for k in meshes}
        full = {name: _fps(lambda i, b=b: render_frame(b, meshes, cams[i], image, 1.0, rays), n)
                for name, b in backends.items()}
        agree, agree_raw, cover = 0, 0, 0
        for cam in cams[:: max(1, n // 5)]:
            a0, b0 = gl_be.ids("camera", cam), backends["raycast"].ids("camera", cam)
            a, b = (refine_ids(meshes["camera"], x, cam, rays) for x in (a0, b0))
            both = (a >= 0) & (b >= 0)
            agree += int((a[both] == b[both]).sum())
            agree_raw += int((a0[both] == b0[both]).sum())
            cover += int(both.sum())
        print(f"{scale:>6g} {f'{w}x{h}':>9} {base:>10.1f} f/s {full['pyrender']:>10.1f} f/s "
              f"{full['raycast']:>9.1f} f/s {full['pyrender'] / base:>9.3f} {full['raycast'] / base:>9.3f} "
              f"{100 * agree_raw / max(cover, 1):>14.3f}% / {100 * agree / max(cover, 1):.3f}%")
        print(f"{'':>16} one id pass (GL, read back, decoded): camera {1000 / id_pass['camera']:.1f} ms, "
              f"laser {1000 / id_pass['laser']:.1f} ms; depth-only {1000 / base:.1f} ms; both id passes "
              f"= {base / id_pass['camera'] + base / id_pass['laser']:.2f}x the depth-only render")
        costs.append((scale, base / full["pyrender"]))
    print(f"pyrender GL renderer: {backends['pyrender'].renderer}")
    for scale, cost in costs:
        report(f"render: full feature frame / bare depth-only render, pyrender, scale {scale:g}",
               cost, 3.0, at_most=True)
    for b in backends.values():
        b.close()


def _stage(raw: Path, fused: Path, out: Path, *overrides: str) -> tuple[float, float, float]:
    """(wall seconds, peak RSS MiB, CPU seconds with its reaped pool workers) of one fresh
    render-stage process."""
    cmd = [sys.executable, "-m", "pipeline.render", "--params", str(ROOT / "params.yaml"),
           str(raw), str(fused), str(out), str(out.with_suffix(".exr")), *overrides]
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    if status != 0:
        raise RuntimeError(f"render stage failed: {proc.stderr.read().decode()[-2000:]}")
    return wall, usage.ru_maxrss / 1024, usage.ru_utime + usage.ru_stime


def memory(tmp: Path, params, frames: int, fused: Path | None, raw_real: Path | None) -> None:
    print(f"\nstage runs (fresh process each; scales {list(params.render.scales)}):")
    print(f"{'frames':>7} {'backend':>9} {'exr':>5} {'wall s':>8} {'frames/s':>9} {'peak RSS MiB':>13}")
    for n in (frames, 2 * frames):
        raw, fz = _synthetic(tmp / f"m{n}", n, params) if fused is None else (_subset(raw_real, tmp, n), fused)
        for backend, exr in (("pyrender", "true"), ("pyrender", "false"), ("raycast", "false")):
            wall, rss, _ = _stage(raw, fz, tmp / f"out{n}{backend}{exr}.zarr", f"render.backend={backend}",
                               f"render.write_exr={exr}")
            print(f"{n:>7} {backend:>9} {exr:>5} {wall:>8.1f} {n * len(params.render.scales) / wall:>9.1f} {rss:>13.0f}")


def workers(tmp: Path, params, frames: int, n_workers: int, fused: Path | None, raw_real: Path | None) -> None:
    """Stage wall time with render.workers = 1 and ``n_workers`` (pyrender, no EXR), and whether
    every array of the two feature stores is identical."""
    import zarr

    raw, fz = _synthetic(tmp / "w", frames, params) if fused is None else (_subset(raw_real, tmp / "w", frames), fused)
    print(f"\nrender.workers (fresh process each, {frames} frames x scales {list(params.render.scales)}, "
          f"pyrender, no EXR; {os.cpu_count()} CPUs):")
    walls, cpus, stores = {}, {}, {}
    for nw in (1, n_workers):
        stores[nw] = tmp / f"workers{nw}.zarr"
        walls[nw], _, cpus[nw] = _stage(raw, fz, stores[nw], "render.backend=pyrender",
                                        "render.write_exr=false", f"render.workers={nw}")
        print(f"  workers={nw}: {walls[nw]:.1f} s wall, {frames / walls[nw]:.2f} frames/s, "
              f"{cpus[nw]:.1f} CPU s ({cpus[nw] / walls[nw]:.2f} cores busy)")
    # one worker already runs llvmpipe's own threads
    print(f"  {pool_bound(walls, cpus, n_workers, os.cpu_count() or 1)} (each spawned worker imports, "
          f"loads both meshes and sets up GL once, and frames travel to the writer by pickle), which "
          f"longer sequences spread over more frames")
    a, b = zarr.open_group(stores[1], mode="r"), zarr.open_group(stores[n_workers], mode="r")
    same = all(np.array_equal(arr[...], b[k][...]) for k, arr in a.members(max_depth=None)
               if isinstance(arr, zarr.Array))
    print(f"  speed-up workers={n_workers} vs 1: {walls[1] / walls[n_workers]:.2f}x; stores identical: {same}")
    report(f"render: workers={n_workers} speed-up over workers=1 (stores identical: {same})",
           walls[1] / walls[n_workers], 1.6, at_most=False)


def _subset(raw: Path, tmp: Path, n: int) -> Path:
    """The first ``n`` frames of a raw sequence as a new raw folder (same calibration)."""
    from meshedup.io.kitti import open_raw

    seq = open_raw(raw)
    if len(seq) < n:
        raise SystemExit(f"{raw}: only {len(seq)} frames, need {n}")
    out = tmp / f"raw{n}"
    poses = seq.poses_cam(2)[:n]
    fx.write_sequence(out, poses, seq.calib.K(2), *seq.image_size,
                      cam2_offset=float(seq.calib.T_cam_cam0(2)[0, 3]))
    img_dir = out / "dataset" / "sequences" / "00" / "image_2"
    for i in range(n):
        (img_dir / f"{i:06d}.png").write_bytes(seq.image_path(2, i).read_bytes())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fused", type=Path, help="fused mesh folder (camera.ply, laser.ply)")
    ap.add_argument("--raw", type=Path, help="raw sequence folder (with --fused)")
    ap.add_argument("--frames", type=int, default=20, help="frames timed per scale and backend")
    ap.add_argument("--memory-frames", type=int, default=8, help="N for the N / 2N memory runs")
    ap.add_argument("--workers", type=int, default=1, help="also time the stage with this many workers")
    args = ap.parse_args()
    params = load_params(ROOT / "params.yaml")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.fused is None:
            raw, fused = _synthetic(tmp, args.frames, params)
        else:
            if args.raw is None:
                raise SystemExit("--fused needs --raw")
            raw, fused = args.raw, args.fused
        speed(raw, fused, params, args.frames)
        memory(tmp, params, args.memory_frames, args.fused, args.raw)
        if args.workers > 1:
            workers(tmp, params, 2 * args.memory_frames, args.workers, args.fused, args.raw)


if __name__ == "__main__":
    main()
