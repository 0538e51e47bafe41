"""Quality of the reconstructions against the true scene mesh (synthetic sequences only).

- Mesh accuracy: unsigned distance (metres) from every mesh vertex to the true surface; median
  and 90th percentile.
- Mesh completeness: the true surface the cameras saw (true depth ray cast from every cam2 pose at
  every ``fusion.quality_pixel_stride``-th pixel, kept within the camera volume's depth range
  ``[stereo.min_depth, fusion.depth_max]``, thinned to one point per ``quality_sample_voxel``);
  the fraction of those points within ``completeness_tol`` of the mesh.
- Stereo depth: against true depth ray cast at the same pixels: valid fraction (stereo-valid among
  pixels whose true depth is in the stereo range), median absolute error (metres), the fraction
  of valid pixels with ``max(d / d_true, d_true / d) > ratio_threshold``, and the spurious
  fraction (stereo depth where the truth has no surface in range, e.g. sky).

Ray casting uses open3d's ``RaycastingScene``. All positions are in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np


class QualityError(ValueError):
    """A truth mesh that cannot be used (missing, empty)."""


def _o3d() -> Any:
    import open3d as o3d

    return o3d


def load_truth(path: Path) -> Any:
    """The true mesh (legacy open3d TriangleMesh); QualityError naming the file if unusable."""
    path = Path(path)
    if not path.is_file():
        raise QualityError(f"{path}: truth mesh not found")
    mesh = _o3d().io.read_triangle_mesh(str(path))
    if len(mesh.triangles) == 0:
        raise QualityError(f"{path}: truth mesh has no triangles")
    return mesh


def scene_of(mesh: Any) -> Any:
    """A RaycastingScene holding one legacy TriangleMesh."""
    o3d = _o3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def distances(scene: Any, points: np.ndarray) -> np.ndarray:
    """Unsigned distance (N,) in metres from points (N, 3) to the scene's surface."""
    pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros(0, np.float32)
    return scene.compute_distance(_o3d().core.Tensor(pts)).numpy()


def pixel_grid(width: int, height: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel centres (u, v), each (h', w'), at every ``stride``-th pixel starting at 0."""
    u, v = np.meshgrid(np.arange(0, width, stride), np.arange(0, height, stride))
    return u, v


def true_depth(scene: Any, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int,
               stride: int) -> np.ndarray:
    """True depth (h', w') float32 along the optical axis at every ``stride``-th pixel, 0 = no hit.

    Ray directions are ``R K^-1 [u, v, 1]`` (unit z in the camera), so the hit distance in ray
    units is the depth itself.
    """
    o3d = _o3d()
    u, v = pixel_grid(width, height, stride)
    pix = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3).astype(np.float64)
    dirs = pix @ np.linalg.inv(K).T @ T_world_cam[:3, :3].T
    orig = np.broadcast_to(T_world_cam[:3, 3], dirs.shape)
    rays = np.concatenate([orig, dirs], 1).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    t = np.where(np.isfinite(t), t, 0.0)
    return t.reshape(u.shape).astype(np.float32)


def backproject(depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, stride: int) -> np.ndarray:
    """World points (M, 3) of the nonzero pixels of a strided depth map (h', w')."""
    h, w = depth.shape
    u, v = pixel_grid(w * stride, h * stride, stride)
    u, v = u[:h, :w], v[:h, :w]
    m = depth > 0
    pix = np.stack([u[m], v[m], np.ones(m.sum())], -1) * depth[m][:, None]
    cam = pix @ np.linalg.inv(K).T
    return cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


@dataclass
class CameraGeometry:
    """cam2 intrinsics (3x3), image size and poses (N, 4, 4) cam2 -> world."""

    K: np.ndarray
    width: int
    height: int
    poses: np.ndarray


def visible_truth(truth_scene: Any, cams: CameraGeometry, min_depth: float, max_depth: float,
                  stride: int, sample_voxel: float) -> np.ndarray:
    """True surface points (M, 3) the cameras see within [min_depth, max_depth], thinned to one
    per ``sample_voxel`` (metres)."""
    o3d = _o3d()
    pts = []
    for T in cams.poses:
        d = true_depth(truth_scene, cams.K, T, cams.width, cams.height, stride)
        d[(d < min_depth) | (d > max_depth)] = 0.0
        pts.append(backproject(d, cams.K, T, stride))
    allp = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(allp) == 0:
        return allp
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(allp))
    return np.asarray(pc.voxel_down_sample(sample_voxel).points)


def mesh_quality(mesh: Any, truth_scene: Any, visible: np.ndarray, tol: float) -> dict[str, float]:
    """Accuracy (vertex -> truth distance, metres) and completeness (fraction of ``visible``
    within ``tol`` of the mesh) of an open3d TriangleMesh."""
    acc = distances(truth_scene, np.asarray(mesh.vertices))
    comp = distances(scene_of(mesh), visible)
    return {
        "accuracy_median": float(np.median(acc)), "accuracy_p90": float(np.percentile(acc, 90)),
        "accuracy_mean": float(acc.mean()),
        "completeness": float(np.mean(comp <= tol)) if len(comp) else 0.0,
        "completeness_points": int(len(comp)), "completeness_tol": tol,
    }


def stereo_quality(depths: Iterable[np.ndarray], truth_scene: Any, cams: CameraGeometry,
                   min_depth: float, max_depth: float, stride: int,
                   ratio_threshold: float) -> dict[str, float]:
    """Stereo depth maps (each (H, W), metres, 0 invalid) vs true depth at the cam2 poses,
    pooled over all frames and over every ``stride``-th pixel."""
    n_true = n_valid = n_bad = n_stereo = 0
    errs = []
    for T, d in zip(cams.poses, depths):
        if d.shape != (cams.height, cams.width):
            raise QualityError(f"stereo depth frame shape {d.shape} != {(cams.height, cams.width)}")
        t = true_depth(truth_scene, cams.K, T, cams.width, cams.height, stride)
        s = d[::stride, ::stride][: t.shape[0], : t.shape[1]]
        has = (t >= min_depth) & (t <= max_depth)
        ok = has & (s > 0)
        n_true += int(has.sum())
        n_stereo += int((s > 0).sum())
        n_valid += int(ok.sum())
        ratio = np.maximum(s[ok] / t[ok], t[ok] / s[ok])
        n_bad += int((ratio > ratio_threshold).sum())
        errs.append(np.abs(s[ok] - t[ok]))
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {
        "valid_fraction": n_valid / n_true if n_true else 0.0,
        "median_abs_error": float(np.median(e)) if len(e) else None,
        "ratio_outlier_fraction": n_bad / n_valid if n_valid else 0.0,
        "spurious_fraction": (n_stereo - n_valid) / n_stereo if n_stereo else 0.0,
        "ratio_threshold": ratio_threshold, "pixels_with_truth": n_true,
    }
