"""Write one synthetic street sequence in the KITTI odometry layout.

``out_dir/dataset/sequences/<seq>/`` (calib.txt, times.txt, image_0..3/, velodyne/),
``out_dir/dataset/poses/<seq>.txt``, ``out_dir/truth.ply`` (the true static scene, world frame =
cam0 of the first pose, vertex colours) and ``out_dir/meta.json``. Everything follows from
``params.synth`` and the sequence's seed (:func:`seed_of`: ``synth.seeds[seq]``, else
``synth.seed_base + int(seq)``): same params and seed give byte-identical files, on any x86-64
CPU with SSE4.1 and the same libraries (Mesa/LLVM, numpy, open3d): the geometry is computed
without BLAS (:mod:`meshedup.core.exact`), llvmpipe is pinned to one instruction set
(:func:`meshedup.render.gl.pin_llvmpipe_isa`), and meta.json describes no machine (the GL
renderer string and the timings go to the log). tests/test_cross_isa.py checks it.

Moving cars are rendered and scanned at their per-frame poses but are NOT in truth.ply (there is
no single static pose for them); their per-frame world poses and sizes are in meta.json.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from meshedup.io import kitti
from meshedup.core.config import Params, SynthConfig, sequence_input, to_dict
from meshedup.core.errors import InputError
from meshedup.core.store import write_json
from meshedup.synth.camera import CameraRig, add_noise, make_calib, to_grey
from meshedup.core.exact import mm, rigid_inverse
from meshedup.synth.lidar import Lidar, true_T_cam0_velo, written_T_cam0_velo
from meshedup.synth.scene import Scene, build_scene, truth_mesh
from meshedup.synth.trajectory import Trajectory, make_centreline, make_trajectory, rotation, travel

# Random streams (independent generators per purpose, so one change does not shift the rest).
STREAM_LINE, STREAM_TRAJ, STREAM_CALIB, STREAM_IMAGE, STREAM_LIDAR, STREAM_YAW = 1, 2, 3, 4, 5, 6

TRUTH_NOTE = ("truth.ply: the static scene (road, curbs, sidewalks, yards, buildings, parked cars, "
              "fences, poles, trees, bushes) in the world frame (cam0 of frame 0), vertex colours = "
              "mean texture colour x tint. Moving cars are NOT included; their per-frame "
              "car->world poses and sizes are under 'moving_cars'.")


def seed_of(cfg: SynthConfig, seq: str) -> int:
    """The seed of sequence ``seq``: ``synth.seeds[seq]`` when listed, else
    ``synth.seed_base + int(seq)`` for a numeric name; a clear error for any other name."""
    if seq in cfg.seeds:
        return int(cfg.seeds[seq])
    if re.fullmatch(r"[0-9]+", seq):
        return int(cfg.seed_base) + int(seq)
    raise InputError(f"synth.seeds has no seed for sequence '{seq}' and the name is not a number "
                     f"for synth.seed_base + <seq> (listed: {sorted(cfg.seeds)})")


def check_seeds(cfg: SynthConfig, sequences: Iterable[str]) -> dict[str, int]:
    """The seed of each of ``sequences``; a clear error when two share one (the same street
    twice would put a held-out sequence into the training set)."""
    seeds = {s: seed_of(cfg, s) for s in dict.fromkeys(sequences)}
    by_seed: dict[int, list[str]] = {}
    for s, seed in seeds.items():
        by_seed.setdefault(seed, []).append(s)
    same = {seed: names for seed, names in by_seed.items() if len(names) > 1}
    if same:
        clashes = "; ".join(f"sequences {', '.join(n)} share seed {seed}" for seed, n in sorted(same.items()))
        raise InputError(f"{clashes} (synth.seeds {dict(cfg.seeds)}, synth.seed_base {cfg.seed_base}): "
                         "they would be the same street")
    return seeds


@dataclass
class SynthPlan:
    """Everything of one synthetic sequence before sensors run."""

    seq: str
    seed: int
    trajectory: Trajectory
    scene: Scene
    calib: kitti.Calib
    """The calibration written to calib.txt (Tr with the calibration error)."""
    T_cam0_velo_true: np.ndarray


def plan_sequence(cfg: SynthConfig, seq: str) -> SynthPlan:
    """Street, trajectory, scene and calibration of ``seq`` (no rendering)."""
    if cfg.frames < 1:
        raise InputError(f"synth.frames must be >= 1, got {cfg.frames}")
    seed = seed_of(cfg, seq)
    sc = cfg.scene
    rng_traj = np.random.default_rng([seed, STREAM_TRAJ])
    s = travel(cfg, rng_traj)
    s_start, s_end = -sc.margin_behind, float(s[-1]) + sc.margin_ahead
    line = make_centreline(cfg, np.random.default_rng([seed, STREAM_LINE]), s_start - sc.strip_step,
                           s_end + sc.strip_step, cfg.vehicle.centreline_step)
    traj = make_trajectory(cfg, line, s, rng_traj)
    scene = build_scene(cfg, line, s_start, s_end, cfg.frames, seed)
    T_true = true_T_cam0_velo(cfg)
    calib = make_calib(cfg, written_T_cam0_velo(cfg, np.random.default_rng([seed, STREAM_CALIB])))
    return SynthPlan(seq, seed, traj, scene, calib, T_true)


def stereo_yaw(cfg: SynthConfig, seed: int) -> float:
    """The rectification yaw (degrees) of the sequence with ``seed``: ``cfg.stereo_yaw_deg``, or
    with ``cfg.stereo_yaw_spread_deg`` > 0 a draw uniform in ``stereo_yaw_deg ± spread`` from the
    seed's own stream (domain randomisation; the other streams, and so everything else the
    sequence holds, are the same whatever the spread)."""
    if not cfg.stereo_yaw_spread_deg >= 0:
        raise InputError(f"synth.stereo_yaw_spread_deg must be >= 0, got {cfg.stereo_yaw_spread_deg}")
    if cfg.stereo_yaw_spread_deg == 0:
        return float(cfg.stereo_yaw_deg)
    u = np.random.default_rng([seed, STREAM_YAW]).uniform(-1.0, 1.0)
    return float(cfg.stereo_yaw_deg + cfg.stereo_yaw_spread_deg * u)


def rectification_error(yaw_deg: float) -> np.ndarray:
    """4x4 rotation of the right colour camera (cam3) about its vertical axis that calib.txt does
    not record: cam3's image moves right by about ``focal * tan(yaw)`` pixels, so every stereo
    disparity is that much smaller and surfaces appear farther (positive ``yaw_deg``), a constant
    inverse-depth bias of ``-tan(yaw) / baseline`` 1/m."""
    E = np.eye(4)
    E[:3, :3] = rotation(np.array([0.0, 1.0, 0.0]), -yaw_deg)
    return E


def write_truth_ply(path: Path, seqd: SynthPlan) -> None:
    """The true static mesh (world frame, vertex colours) as binary PLY."""
    import open3d as o3d

    v, f, c = truth_mesh(seqd.scene)
    T = seqd.trajectory.T_W_G
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mm(v, T[:3, :3].T) + T[:3, 3]),
                                     o3d.utility.Vector3iVector(f.astype(np.int32)))
    mesh.vertex_colors = o3d.utility.Vector3dVector(c.astype(np.float64) / 255.0)
    if not o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=False, compressed=False,
                                      write_vertex_normals=False):
        raise RuntimeError(f"{path}: open3d could not write the mesh")


def write_png(path: Path, image: np.ndarray, level: int) -> None:
    """Like :func:`meshedup.io.kitti.write_image`, with the zlib level from ``synth.png_compression``."""
    from PIL import Image

    if not 0 <= level <= 9:
        raise InputError(f"synth.png_compression must be 0..9, got {level}")
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(
        path, format="PNG", optimize=False, compress_level=level)


class FrameTimer:
    """Accumulates wall seconds per phase (render, lidar, write)."""

    def __init__(self) -> None:
        self.total: dict[str, float] = {"render": 0.0, "lidar": 0.0, "write": 0.0}

    def add(self, key: str, t0: float) -> float:
        t = time.perf_counter()
        self.total[key] += t - t0
        return t


def generate_sequence(params: Params, seq: str, out_dir: Path,
                      wrap: Callable[[Iterable[int]], Iterable[int]] = lambda it: it) -> dict[str, Any]:
    """Generate sequence ``seq`` into ``out_dir`` (which must exist and be empty-ish).

    Args:
        params: the whole params (synth section and render.platform used).
        seq: sequence name, a key of ``synth.seeds`` or a number (:func:`seed_of`); its seed
            must differ from those of the other synthetic sequences of ``data.sequences``
            (:func:`check_seeds`).
        out_dir: destination (the caller publishes it atomically).
        wrap: wraps the frame iterator (e.g. a progress bar).

    Returns:
        meta.json's content, plus ``timings`` (seconds per phase) and ``gl_renderer`` (the
        OpenGL vendor / renderer string), neither written to meta.json: meta.json is part of
        the stage's cached output, so it holds nothing that describes the machine (renderer,
        CPU, timings), and the same params give the same bytes on any machine whose renderer
        draws the same pixels.
    """
    cfg = params.synth
    synthetic = [s for s in params.data.sequences if sequence_input(params, s).source == "synthetic"]
    check_seeds(cfg, [*synthetic, seq])
    out_dir = Path(out_dir)
    seqd = plan_sequence(cfg, seq)
    yaw = stereo_yaw(cfg, seqd.seed)
    root = out_dir / "dataset"
    sd = root / "sequences" / seq
    for cam in kitti.CAMERAS:
        (sd / cam).mkdir(parents=True, exist_ok=True)
    (sd / "velodyne").mkdir(parents=True, exist_ok=True)
    (root / "poses").mkdir(parents=True, exist_ok=True)
    kitti.write_calib(sd / "calib.txt", seqd.calib)
    kitti.write_times(sd / "times.txt", np.arange(cfg.frames) / cfg.frame_rate)
    kitti.write_poses(root / "poses" / f"{seq}.txt", seqd.trajectory.poses_world())

    rig = CameraRig(seqd.scene, cfg, params.render.platform)
    lidar = Lidar(seqd.scene, cfg)
    timer = FrameTimer()
    T_cam0_cam = {cam: rigid_inverse(seqd.calib.T_cam_cam0(cam)) for cam in range(4)}
    T_cam0_cam[3] = mm(T_cam0_cam[3], rectification_error(yaw))
    try:
        gl = rig.gl_renderer()
        for i in wrap(range(cfg.frames)):
            t = time.perf_counter()
            rig.set_frame(i)
            T_G_cam0 = seqd.trajectory.T_G_cam0[i]
            images = {}
            for cam in (2, 3, 0, 1):
                rgb, _ = rig.render(mm(T_G_cam0, T_cam0_cam[cam]))
                images[cam] = rgb if cam >= 2 else to_grey(rgb)
            t = timer.add("render", t)
            scan = lidar.scan(mm(T_G_cam0, seqd.T_cam0_velo_true), i,
                              np.random.default_rng([seqd.seed, STREAM_LIDAR, i]))
            t = timer.add("lidar", t)
            for cam, img in images.items():
                noisy = add_noise(img, cfg.image_noise, np.random.default_rng([seqd.seed, STREAM_IMAGE, i, cam]))
                write_png(sd / kitti.CAMERAS[cam] / kitti.frame_name(i, "png"), noisy, cfg.png_compression)
            kitti.write_velodyne(sd / "velodyne" / kitti.frame_name(i, "bin"), scan)
            timer.add("write", t)
    finally:
        rig.close()
    write_truth_ply(out_dir / "truth.ply", seqd)
    T_W_G = seqd.trajectory.T_W_G
    meta = {
        "source": "synthetic",
        "seq": seq,
        "seed": seqd.seed,
        "synthetic": True,
        "frames": cfg.frames,
        "truth": TRUTH_NOTE,
        "T_cam0_velo_true": seqd.T_cam0_velo_true.tolist(),
        "stereo_yaw_deg": yaw,   # the rectification error this sequence was drawn with
        "layout": seqd.scene.layout,
        "moving_cars": [{"size_lwh": list(c.size), "poses_world": mm(T_W_G[None], c.poses).tolist()}
                        for c in seqd.scene.moving],
        "params": {"synth": to_dict(params)["synth"], "render": {"platform": params.render.platform}},
    }
    write_json(out_dir / kitti.META_FILE, meta)
    return dict(meta, timings=dict(timer.total), gl_renderer=gl)
