"""Quality of the reconstructions against the true scene mesh (synthetic sequences only).

- Mesh accuracy: unsigned distance (metres) from every mesh vertex to the true surface; median
  and 90th percentile.
- Mesh completeness: the true surface the cameras saw (true depth ray cast from every cam2 pose at
  every ``fusion.quality_pixel_stride``-th pixel, kept within the camera volume's depth range
  ``[stereo.min_depth, fusion.depth_max]``, thinned to one point per ``quality_sample_voxel``);
  the fraction of those points within ``completeness_tol`` of the mesh; and the same over the
  subset inside the lidar's field of view (elevation band and range of the velodyne at some
  frame, occlusion ignored), since a lidar with a +2 degree upper elevation cannot see facades
  that the cameras see above it (``completeness_laser_fov``).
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

from meshedup.core.errors import InputError


class QualityError(InputError):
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


def true_depths(truth_scene: Any, cams: CameraGeometry, stride: int) -> list[np.ndarray]:
    """True depth (h', w') float32 at every cam2 pose, every ``stride``-th pixel (0 = no hit)."""
    return [true_depth(truth_scene, cams.K, T, cams.width, cams.height, stride) for T in cams.poses]


def visible_truth(depths: list[np.ndarray], cams: CameraGeometry, min_depth: float,
                  max_depth: float, stride: int, sample_voxel: float) -> np.ndarray:
    """True surface points (M, 3) the cameras see within [min_depth, max_depth] (from
    :func:`true_depths`), thinned to one per ``sample_voxel`` (metres)."""
    o3d = _o3d()
    pts = []
    for T, d in zip(cams.poses, depths):
        d = np.where((d >= min_depth) & (d <= max_depth), d, 0.0)
        pts.append(backproject(d, cams.K, T, stride))
    allp = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(allp) == 0:
        return allp
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(allp))
    return np.asarray(pc.voxel_down_sample(sample_voxel).points)


def in_sensor_fov(points: np.ndarray, T_world_sensor: np.ndarray, fov_down_deg: float,
                  fov_up_deg: float, min_range: float, max_range: float) -> np.ndarray:
    """(M,) bool: points (M, 3) inside the elevation band [fov_down, fov_up] (degrees, about the
    sensor's x-y plane) and range [min_range, max_range] (metres) of the sensor at any of its
    poses (N, 4, 4) sensor -> world. Occlusion is ignored."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    seen = np.zeros(len(pts), bool)
    lo, hi = np.tan(np.radians(fov_down_deg)), np.tan(np.radians(fov_up_deg))
    for T in np.asarray(T_world_sensor).reshape(-1, 4, 4):
        p = (pts - T[:3, 3]) @ T[:3, :3]
        horiz = np.hypot(p[:, 0], p[:, 1])
        r = np.hypot(horiz, p[:, 2])
        slope = p[:, 2] / np.maximum(horiz, 1e-9)
        seen |= (slope >= lo) & (slope <= hi) & (r >= min_range) & (r <= max_range)
    return seen


def mesh_quality(mesh: Any, truth_scene: Any, visible: np.ndarray, tol: float,
                 laser_seen: np.ndarray | None = None) -> dict[str, Any]:
    """Accuracy (vertex -> truth distance, metres) and completeness (fraction of ``visible``
    (M, 3) within ``tol`` of the mesh) of an open3d TriangleMesh; with ``laser_seen`` (M,) bool,
    also the completeness over the visible points inside the lidar's field of view."""
    acc = distances(truth_scene, np.asarray(mesh.vertices))
    comp = distances(scene_of(mesh), visible)
    out = {
        "accuracy_median": float(np.median(acc)), "accuracy_p90": float(np.percentile(acc, 90)),
        "accuracy_mean": float(acc.mean()),
        "completeness": float(np.mean(comp <= tol)) if len(comp) else 0.0,
        "completeness_points": int(len(comp)), "completeness_tol": tol,
    }
    if laser_seen is not None:
        sub = comp[laser_seen]
        out["completeness_laser_fov"] = float(np.mean(sub <= tol)) if len(sub) else 0.0
        out["completeness_laser_fov_points"] = int(len(sub))
    return out


def stereo_quality(depths: Iterable[np.ndarray], truth: list[np.ndarray], min_depth: float,
                   max_depth: float, stride: int, ratio_threshold: float) -> dict[str, Any]:
    """Stereo depth maps (each (H, W), metres, 0 invalid) vs true depth (from
    :func:`true_depths` with the same ``stride``), pooled over all frames and pixels."""
    n_true = n_valid = n_bad = n_stereo = 0
    errs = []
    for d, t in zip(depths, truth):
        s = d[::stride, ::stride]
        if s.shape != t.shape:
            raise QualityError(f"stereo depth frame shape {d.shape} does not match the truth "
                               f"{t.shape} at stride {stride}")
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
