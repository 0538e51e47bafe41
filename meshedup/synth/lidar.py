"""Spinning lidar (HDL-64E or OS1-128-like, set by params), ray-cast against the true scene
with open3d RaycastingScene.

Velodyne frame (KITTI): x forward, y left, z up. ``rings`` beams evenly spaced in elevation
from ``fov_down`` to ``fov_up``, ``azimuth_steps`` samples over 360 degrees, returns between
``min_range`` and ``max_range``, Gaussian range noise, random dropouts. Reflectance (0..1) is
the hit surface's grey albedo times |cos(incidence)|.

The mount: the velodyne origin sits at ``synth.lidar.offset`` in cam0 coordinates and its axes
are the body axes (x forward, y left, z up), so the true T_cam0_velo = [R_CAM_VELO | offset].
The Tr written to calib.txt is that transform rotated by ``synth.calib_error_deg`` about a
seeded random axis (a realistic small calibration error).
"""

from __future__ import annotations

import numpy as np

from meshedup.core.config import SynthConfig
from meshedup.core.errors import InputError
from meshedup.core.exact import mm
from meshedup.synth.primitives import Part
from meshedup.synth.scene import Scene
from meshedup.synth.trajectory import R_BODY_CAM, rotation

R_CAM_VELO = R_BODY_CAM.T
"""Velodyne axes (x forward, y left, z up) -> camera axes (x right, y down, z forward)."""


def true_T_cam0_velo(cfg: SynthConfig) -> np.ndarray:
    """4x4 true velodyne -> cam0 transform of the synthetic mount."""
    off = np.asarray(cfg.lidar.offset, dtype=np.float64)
    if off.shape != (3,):
        raise InputError(f"synth.lidar.offset must have 3 numbers, got {cfg.lidar.offset}")
    T = np.eye(4)
    T[:3, :3] = R_CAM_VELO
    T[:3, 3] = off
    return T


def written_T_cam0_velo(cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """The Tr of calib.txt: the true transform with a rotation error of calib_error_deg."""
    T = true_T_cam0_velo(cfg)
    axis = rng.standard_normal(3)
    E = np.eye(4)
    E[:3, :3] = rotation(axis, cfg.calib_error_deg)
    return mm(E, T)


def beam_directions(cfg: SynthConfig) -> np.ndarray:
    """(rings * azimuth_steps, 3) unit ray directions in the velodyne frame, ring-major."""
    lc = cfg.lidar
    if lc.rings < 1 or lc.azimuth_steps < 1:
        raise InputError("synth.lidar.rings and azimuth_steps must be >= 1")
    el = np.deg2rad(np.linspace(lc.fov_up, lc.fov_down, lc.rings))
    az = 2.0 * np.pi * np.arange(lc.azimuth_steps) / lc.azimuth_steps
    e, a = np.meshgrid(el, az, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


def _albedo(scene: Scene, parts: list[Part]) -> np.ndarray:
    """(M,) grey albedo 0..1 per triangle of the concatenated parts."""
    return np.concatenate([np.full(len(p.faces), float(np.mean(scene.mean_colour(p.material) * np.asarray(p.tint))))
                           for p in parts])


def _triangles(parts: list[Part], T: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, off = [], [], 0
    for p in parts:
        v = p.vertices if T is None else mm(p.vertices, T[:3, :3].T) + T[:3, 3]
        verts.append(v)
        faces.append(p.faces + off)
        off += len(v)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)


class Lidar:
    """Ray-casts scans; the static scene's BVH is built once, moving cars per frame."""

    def __init__(self, scene: Scene, cfg: SynthConfig) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.cfg = cfg
        self.scene = scene
        self.dirs = beam_directions(cfg)
        v, f = _triangles(scene.static)
        self.static = o3d.t.geometry.RaycastingScene()
        self.static.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
        self.static_albedo = _albedo(scene, scene.static)
        self.car_albedo = [_albedo(scene, car.parts) for car in scene.moving]

    def _cast(self, rs: "object", origin: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        rays = np.hstack([np.broadcast_to(origin, dirs.shape), dirs]).astype(np.float32)
        out = rs.cast_rays(self._o3d.core.Tensor(rays))
        return {k: out[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_normals")}

    def scan(self, T_G_velo: np.ndarray, frame: int, rng: np.random.Generator) -> np.ndarray:
        """One scan at pose ``T_G_velo`` (4x4) and frame index ``frame`` (moving cars' time).

        Returns:
            (N, 4) float32 rows (x, y, z, reflectance) in the velodyne frame.
        """
        lc = self.cfg.lidar
        R, origin = T_G_velo[:3, :3], T_G_velo[:3, 3]
        dirs_g = mm(self.dirs, R.T)
        hit = self._cast(self.static, origin, dirs_g)
        t = hit["t_hit"].astype(np.float64)
        albedo = np.where(np.isfinite(t), self.static_albedo[np.minimum(hit["primitive_ids"],
                                                                       len(self.static_albedo) - 1)], 0.0)
        normals = hit["primitive_normals"].astype(np.float64)
        for car, car_alb in zip(self.scene.moving, self.car_albedo):
            v, f = _triangles(car.parts, car.poses[frame])
            rs = self._o3d.t.geometry.RaycastingScene()
            rs.add_triangles(self._o3d.core.Tensor(v), self._o3d.core.Tensor(f))
            ch = self._cast(rs, origin, dirs_g)
            closer = ch["t_hit"] < t
            t = np.where(closer, ch["t_hit"], t)
            albedo = np.where(closer, car_alb[np.minimum(ch["primitive_ids"], len(car_alb) - 1)], albedo)
            normals = np.where(closer[:, None], ch["primitive_normals"], normals)
        ok = np.isfinite(t) & (t >= lc.min_range) & (t <= lc.max_range)
        ok &= rng.random(len(t)) >= lc.dropout
        rng_noise = rng.standard_normal(len(t)) * lc.range_noise
        r = t[ok] + rng_noise[ok]
        xyz = self.dirs[ok] * r[:, None]
        cos = np.abs(np.sum(normals[ok] * dirs_g[ok], axis=1))
        refl = np.clip(albedo[ok] * cos, 0.0, 1.0)
        return np.hstack([xyz, refl[:, None]]).astype(np.float32)
