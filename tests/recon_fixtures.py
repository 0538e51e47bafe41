"""Tiny analytic scenes for the stereo and fusion tests (ray cast with open3d, no renderer).

- :func:`shifted_pair`: a random texture and the same texture shifted by a known disparity (a
  textured fronto-parallel plane at depth f*b/disparity).
- :func:`write_scene_raw`: a whole ``data/raw/<seq>``-style folder (meta.json, KITTI layout,
  truth.ply) of a scene made of big textured planes, seen by a quarter-size KITTI stereo rig and
  a 64-ring lidar mounted with KITTI 00's ``Tr``. Images and scans are ray cast from the true
  mesh, so every sensor agrees with the truth exactly (up to pixel sampling).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from meshedup.io import kitti

FOCAL, CX, CY = 179.714, 151.798, 46.304  # KITTI 00 at quarter size
WIDTH, HEIGHT = 310, 94
BASELINE, CAM2_OFFSET = 0.54, 0.06
TR = np.array([  # KITTI 00 velodyne -> cam0
    [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02],
    [-7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02],
    [9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01],
    [0.0, 0.0, 0.0, 1.0]])


def shifted_pair(disparity: float, size: tuple[int, int] = (WIDTH, HEIGHT), seed: int = 0,
                 blur: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) uint8 (H, W, 3): right(x) = left texture at x + disparity (bilinear)."""
    import cv2

    w, h = size
    rng = np.random.default_rng(seed)
    pad = int(np.ceil(disparity)) + 2
    tex = rng.random((h, w + pad)).astype(np.float32) * 255
    tex = cv2.GaussianBlur(tex, (0, 0), blur)
    xs = np.arange(w, dtype=np.float32)[None, :].repeat(h, 0)
    ys = np.arange(h, dtype=np.float32)[:, None].repeat(w, 1)
    left = cv2.remap(tex, xs, ys, cv2.INTER_LINEAR)
    right = cv2.remap(tex, xs + np.float32(disparity), ys, cv2.INTER_LINEAR)
    to8 = lambda a: np.repeat(np.clip(a, 0, 255).astype(np.uint8)[..., None], 3, axis=2)  # noqa: E731
    return to8(left), to8(right)


def calib(focal: float = FOCAL, cx: float = CX, cy: float = CY) -> kitti.Calib:
    """Rectified rig: cam0 at the origin, cam2 CAM2_OFFSET left of it, cam3 BASELINE right of cam2."""
    K = np.array([[focal, 0, cx], [0, focal, cy], [0, 0, 1.0]])
    def P(tx: float) -> np.ndarray:
        return np.concatenate([K, K @ np.array([[tx], [0.0], [0.0]])], 1)
    return kitti.Calib(P={0: P(0.0), 1: P(-BASELINE), 2: P(CAM2_OFFSET), 3: P(CAM2_OFFSET - BASELINE)},
                       T_cam0_velo=TR.copy())


def quad(corners: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles (both windings, so rays hit from either side) of a planar quad."""
    v = np.asarray(corners, dtype=np.float64)
    return v, np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]])


def street(ground_y: float = 1.65, half_width: float = 6.0, far_z: float = 30.0,
           near_z: float = -20.0) -> tuple[np.ndarray, np.ndarray]:
    """World-frame (cam0 of frame 0: x right, y down, z forward) street: ground, two walls, an
    end wall. Returns vertices (V, 3), triangles (T, 3)."""
    top = ground_y - 8.0
    quads = [
        [[-half_width, ground_y, near_z], [half_width, ground_y, near_z],
         [half_width, ground_y, far_z], [-half_width, ground_y, far_z]],
        [[-half_width, top, near_z], [-half_width, ground_y, near_z],
         [-half_width, ground_y, far_z], [-half_width, top, far_z]],
        [[half_width, top, near_z], [half_width, ground_y, near_z],
         [half_width, ground_y, far_z], [half_width, top, far_z]],
        [[-half_width, top, far_z], [half_width, top, far_z],
         [half_width, ground_y, far_z], [-half_width, ground_y, far_z]],
    ]
    return merge([quad(q) for q in quads])


def box(center: Sequence[float], size: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """A closed axis-aligned box, outward triangles: vertices (8, 3), triangles (12, 3)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(np.asarray(center) - np.asarray(size) / 2)
    return np.asarray(m.vertices), np.asarray(m.triangles)


def merge(parts: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    vs, ts, off = [], [], 0
    for v, t in parts:
        vs.append(v)
        ts.append(t + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(ts)


def _scene(vertices: np.ndarray, triangles: np.ndarray):  # noqa: ANN202
    import open3d as o3d

    s = o3d.t.geometry.RaycastingScene()
    s.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                    o3d.core.Tensor(triangles.astype(np.uint32)))
    return s


def cast(scene, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """Hit distance (N,) in units of ``dirs``' length, inf on a miss."""
    import open3d as o3d

    rays = np.concatenate([np.broadcast_to(origins, dirs.shape), dirs], 1).astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)


def texture(p: np.ndarray, seed: int = 0) -> np.ndarray:
    """Grey value (N,) in [0, 255] of a 3D procedural texture (sum of sinusoids, wavelengths
    0.15-1.5 m) at world points (N, 3)."""
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(24, 3))
    k /= np.linalg.norm(k, axis=1, keepdims=True)
    k *= (2 * np.pi / rng.uniform(0.15, 1.5, size=24))[:, None]
    phase = rng.uniform(0, 2 * np.pi, 24)
    val = np.sin(p @ k.T + phase).sum(1) / np.sqrt(24 / 2)
    return np.clip(128 + 50 * val, 0, 255)


def camera_image(scene, K: np.ndarray, T_world_cam: np.ndarray, size: tuple[int, int],  # noqa: ANN001
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(image (H, W, 3) uint8, depth (H, W) float32 metres along the optical axis, 0 = miss)."""
    w, h = size
    u, v = np.meshgrid(np.arange(w) + 0.0, np.arange(h) + 0.0)
    pix = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3)
    dirs = pix @ np.linalg.inv(K).T @ T_world_cam[:3, :3].T
    t = cast(scene, T_world_cam[:3, 3], dirs)
    hit = np.isfinite(t)
    grey = np.zeros(len(t))
    grey[hit] = texture(T_world_cam[:3, 3] + dirs[hit] * t[hit, None], seed)
    img = np.repeat(grey.reshape(h, w, 1), 3, axis=2).astype(np.uint8)
    return img, np.where(hit, t, 0.0).reshape(h, w).astype(np.float32)


def lidar_scan(scene, T_world_velo: np.ndarray, rings: int = 64, steps: int = 2048,  # noqa: ANN001
               up: float = 2.0, down: float = -24.9, max_range: float = 120.0) -> np.ndarray:
    """(N, 4) float32 velodyne-frame points (x, y, z, reflectance) of a perfect lidar."""
    el = np.radians(np.linspace(down, up, rings))
    az = np.arange(steps) * 2 * np.pi / steps
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    t = cast(scene, T_world_velo[:3, 3], d @ T_world_velo[:3, :3].T)
    ok = np.isfinite(t) & (t <= max_range)
    p = d[ok] * t[ok, None]
    return np.concatenate([p, np.ones((len(p), 1))], 1).astype(np.float32)


def trajectory(n: int, step: float = 1.0, yaw_deg: float = 1.0) -> np.ndarray:
    """(n, 4, 4) cam0 -> world poses: forward along z by ``step`` per frame, yawing slowly."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        a = np.radians(yaw_deg * i)
        poses[i, :3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        poses[i, :3, 3] = [0.3 * np.sin(a), 0.0, step * i]
    return poses


def write_scene_raw(raw_dir: Path, mesh: tuple[np.ndarray, np.ndarray] | None = None,
                    n: int = 4, seq: str = "00", size: tuple[int, int] = (WIDTH, HEIGHT),
                    truth: bool = True, lidar_steps: int = 2048) -> kitti.KittiSequence:
    """Write a raw-stage folder of ``mesh`` (default :func:`street`) and open it."""
    import open3d as o3d

    verts, tris = mesh if mesh is not None else street()
    scene = _scene(verts, tris)
    cal = calib()
    poses = trajectory(n)
    root = raw_dir / "dataset"
    sd = root / "sequences" / seq
    for cam in (2, 3):
        (sd / kitti.CAMERAS[cam]).mkdir(parents=True, exist_ok=True)
    (sd / "velodyne").mkdir(parents=True)
    (root / "poses").mkdir(parents=True)
    kitti.write_calib(sd / "calib.txt", cal)
    kitti.write_times(sd / "times.txt", np.arange(n) * 0.1)
    kitti.write_poses(root / "poses" / f"{seq}.txt", poses)
    for i in range(n):
        for cam in (2, 3):
            T = poses[i] @ np.linalg.inv(cal.T_cam_cam0(cam))
            img, _ = camera_image(scene, cal.K(cam), T, size)
            kitti.write_image(sd / kitti.CAMERAS[cam] / kitti.frame_name(i, "png"), img)
        kitti.write_velodyne(sd / "velodyne" / kitti.frame_name(i, "bin"),
                             lidar_scan(scene, poses[i] @ cal.T_cam0_velo, steps=lidar_steps))
    if truth:
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts),
                                      o3d.utility.Vector3iVector(tris))
        o3d.io.write_triangle_mesh(str(raw_dir / "truth.ply"), m)
    (raw_dir / kitti.META_FILE).write_text(json.dumps(
        {"source": "synthetic", "seq": seq, "synthetic": True, "seed": 0, "params": {"test": True}}))
    return kitti.open_raw(raw_dir)


def true_depths(seq: kitti.KittiSequence, mesh: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(N, H, W) float32 exact cam2 depth of ``mesh`` at every frame."""
    scene = _scene(*mesh)
    w, h = seq.image_size
    return np.stack([camera_image(scene, seq.calib.K(2), T, (w, h))[1] for T in seq.poses_cam(2)])
