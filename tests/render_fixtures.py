"""Small synthetic scenes for the render tests and benchmark (not used by the pipeline).

- :func:`grid_plane`: a plane z = const (world) split into a grid of triangles.
- :func:`fused_like_mesh`: a real TSDF mesh (open3d ``ScalableTSDFVolume`` + marching cubes) of a
  box, a sphere and a ground plane, integrated from ray-cast depth maps with noise — the kind
  of mesh the fuse stage produces (small triangles, ragged edges, holes).
- :func:`write_sequence`: a KITTI-layout raw folder (``meta.json``, calib, times, poses,
  image_2) for given cam2 poses, so the render stage can run on it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from meshedup.render.camera import pixel_rays


def grid_plane(z: float, half: float = 5.0, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices and (F, 3) faces of the square ``|x|, |y| <= half`` at height ``z``."""
    xs = np.linspace(-half, half, n + 1)
    X, Y = np.meshgrid(xs, xs)
    v = np.stack([X.ravel(), Y.ravel(), np.full(X.size, float(z))], axis=1)
    faces = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            b, c, d = a + 1, a + n + 1, a + n + 2
            faces += [[a, b, c], [b, d, c]]
    return v, np.array(faces, dtype=np.int64)


def fused_like_mesh(seed: int = 0, voxel: float = 0.08, noise: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TSDF mesh of a small scene in front of the origin (camera looking along +z).

    Returns:
        ``(vertices (V, 3), faces (F, 3), colours (V, 3) in 0..1)``.
    """
    import open3d as o3d

    rng = np.random.default_rng(seed)
    scene = o3d.t.geometry.RaycastingScene()
    box = o3d.geometry.TriangleMesh.create_box(1.5, 1.5, 1.5).translate((-1.8, -0.5, 5.0))
    sphere = o3d.geometry.TriangleMesh.create_sphere(0.9, 40).translate((0.9, 0.2, 6.0))
    ground = o3d.geometry.TriangleMesh.create_box(8.0, 0.05, 12.0).translate((-4.0, 1.0, 1.0))
    for m in (box, sphere, ground):
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    W, H = 96, 72
    K = np.array([[70.0, 0, 47.5], [0, 70.0, 35.5], [0, 0, 1]])
    rays_c = pixel_rays(K, W, H).reshape(-1, 3)
    vol = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=voxel, sdf_trunc=4 * voxel,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8)
    intr = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    for x in np.linspace(-0.6, 0.6, 5):
        T = np.eye(4)
        T[0, 3] = x
        rays = np.concatenate([np.tile(T[:3, 3], (len(rays_c), 1)), rays_c], 1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(H, W)
        depth = np.where(np.isfinite(t), t + rng.normal(0, noise, t.shape), 0).astype(np.float32)
        colour = (rng.uniform(0.2, 0.9, (H, W, 3)) * 255).astype(np.uint8)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(colour), o3d.geometry.Image(depth), depth_scale=1.0,
            depth_trunc=20.0, convert_rgb_to_intensity=False)
        vol.integrate(rgbd, intr, np.linalg.inv(T))
    mesh = vol.extract_triangle_mesh()
    return (np.asarray(mesh.vertices), np.asarray(mesh.triangles),
            np.asarray(mesh.vertex_colors))


def write_mesh(path: Path | str, vertices: np.ndarray, faces: np.ndarray,
               colors: Optional[np.ndarray] = None) -> Path:
    """Write a PLY with open3d (vertex colours if given)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(vertices, dtype=np.float64)),
                                  o3d.utility.Vector3iVector(np.asarray(faces, dtype=np.int32)))
    if colors is not None:
        m.vertex_colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_triangle_mesh(str(path), m, write_ascii=False):
        raise OSError(f"{path}: could not write mesh")
    return path


def write_sequence(raw_dir: Path | str, poses_cam2: np.ndarray, K: np.ndarray, width: int,
                   height: int, seq: str = "00", seed: int = 0,
                   cam2_offset: float = 0.06) -> Path:
    """A KITTI-layout raw folder whose cam2 poses are ``poses_cam2`` (N, 4, 4).

    Images are random colours (seeded); cam0 sits ``cam2_offset`` metres left of cam2.
    """
    from meshedup.io.kitti import Calib, write_calib, write_image, write_poses, write_times

    raw_dir = Path(raw_dir)
    seq_dir = raw_dir / "dataset" / "sequences" / seq
    (seq_dir / "image_2").mkdir(parents=True, exist_ok=True)
    (raw_dir / "dataset" / "poses").mkdir(parents=True, exist_ok=True)
    P = {}
    for cam, x in ((0, 0.0), (1, -0.54), (2, cam2_offset), (3, cam2_offset - 0.54)):
        Pm = np.zeros((3, 4))
        Pm[:, :3] = K
        Pm[:, 3] = K @ np.array([x, 0.0, 0.0])
        P[cam] = Pm
    write_calib(seq_dir / "calib.txt", Calib(P=P, T_cam0_velo=np.eye(4)))
    poses_cam2 = np.asarray(poses_cam2, dtype=np.float64)
    T_cam2_cam0 = np.eye(4)
    T_cam2_cam0[0, 3] = cam2_offset
    write_poses(raw_dir / "dataset" / "poses" / f"{seq}.txt", poses_cam2 @ T_cam2_cam0)
    write_times(seq_dir / "times.txt", np.arange(len(poses_cam2)) * 0.1)
    rng = np.random.default_rng(seed)
    for i in range(len(poses_cam2)):
        write_image(seq_dir / "image_2" / f"{i:06d}.png",
                    rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
    (raw_dir / "meta.json").write_text(json.dumps({"source": "synthetic", "seq": seq,
                                                   "synthetic": True, "seed": seed}))
    return raw_dir
