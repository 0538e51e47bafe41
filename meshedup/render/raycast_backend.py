"""CPU triangle-id backend on open3d ``RaycastingScene`` (no OpenGL needed).

One ray per pixel centre (``meshedup.render.camera`` convention), starting on the near plane
(so geometry closer than ``znear`` is clipped as OpenGL clips it) and kept only if the hit's
camera z is at most ``zfar``. open3d returns the exact first-hit primitive id; the features are
then computed exactly as for the OpenGL backend (:mod:`.triangles`).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from meshedup.render.base import BackendUnavailable, near_planes, scene_origin
from meshedup.render.camera import Camera, pixel_rays
from meshedup.render.triangles import TriangleMesh


class RaycastBackend:
    """One open3d ray-casting scene per mesh, reused for every frame."""

    name = "raycast"

    def __init__(self, meshes: Mapping[str, TriangleMesh], znear: float | Mapping[str, float],
                 zfar: float, threads: int = 0) -> None:
        try:
            import open3d as o3d
        except ImportError as exc:  # pragma: no cover - open3d is a dependency
            raise BackendUnavailable(f"render.backend 'raycast' needs open3d: {exc}") from exc
        self._o3d = o3d
        self.znear, self.zfar, self.threads = near_planes(meshes, znear, zfar), float(zfar), int(threads)
        self.origin = scene_origin(meshes)
        self.renderer = f"open3d {o3d.__version__} RaycastingScene (CPU)"
        self._scenes = {}
        for key, mesh in meshes.items():
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(
                o3d.core.Tensor((mesh.vertices - self.origin).astype(np.float32)),
                o3d.core.Tensor(mesh.faces.astype(np.uint32)))
            self._scenes[key] = scene
        self._rays_key: tuple | None = None
        self._rays: np.ndarray | None = None

    def _camera_rays(self, camera: Camera) -> np.ndarray:
        key = (camera.width, camera.height, camera.K.tobytes())
        if key != self._rays_key:
            self._rays, self._rays_key = pixel_rays(camera.K, camera.width, camera.height), key
        assert self._rays is not None
        return self._rays

    def ids(self, key: str, camera: Camera) -> np.ndarray:
        if key not in self._scenes:
            raise KeyError(f"no mesh '{key}' in this backend (has {sorted(self._scenes)})")
        H, W = camera.height, camera.width
        dirs = self._camera_rays(camera).reshape(-1, 3) @ camera.R.T   # camera z component = 1
        znear = self.znear[key]
        origins = (camera.centre - self.origin) + znear * dirs
        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        hit = self._scenes[key].cast_rays(self._o3d.core.Tensor(rays), nthreads=self.threads)
        t = hit["t_hit"].numpy()
        prim = hit["primitive_ids"].numpy()
        ok = np.isfinite(t) & (znear + t <= self.zfar) & \
            (prim != self._o3d.t.geometry.RaycastingScene.INVALID_ID)
        return np.where(ok, prim.astype(np.int64), -1).astype(np.int32).reshape(H, W)

    def close(self) -> None:
        self._scenes.clear()
