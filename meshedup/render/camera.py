"""Virtual pinhole cameras for the feature renderers: intrinsics at a scale, pixel rays, poses.

Conventions (written down once, here):

- Camera frame: OpenCV/KITTI — x right, y down, z forward (the optical axis); depth d is the
  camera z coordinate in metres.
- Pixel centres are at integer coordinates: pixel ``(u, v)`` (column, row) covers
  ``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]`` and its ray is ``K^-1 [u, v, 1]`` (as KITTI's P2).
- Scaling an image of ``W x H`` by ``s`` gives ``w = round(W * s)``, ``h = round(H * s)``
  (Python ``round``: half to even, so 1241 x 376 -> 310 x 94 at 0.25 and 620 x 188 at 0.5). The
  exact per-axis factors ``sx = w / W``, ``sy = h / H`` are what an area resampling of the image
  uses, so the intrinsics follow them: ``fx' = fx sx``, ``fy' = fy sy``,
  ``cx' = (cx + 0.5) sx - 0.5``, ``cy' = (cy + 0.5) sy - 0.5`` (the image's outer edges map onto
  each other; centres stay at integers).
- Poses are camera -> world 4x4 (``T_world_cam``), as ``KittiSequence.poses_cam(2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshedup.core.errors import InputError


@dataclass(frozen=True)
class Camera:
    """One virtual view.

    Attributes:
        K: (3, 3) float64 intrinsics (pixel centres at integers).
        width: image width, pixels.
        height: image height, pixels.
        T_world_cam: (4, 4) float64 camera -> world pose (OpenCV camera axes).
    """

    K: np.ndarray
    width: int
    height: int
    T_world_cam: np.ndarray

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        T = np.asarray(self.T_world_cam, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"camera K must be (3, 3), got {K.shape}")
        if T.shape != (4, 4):
            raise ValueError(f"camera pose must be (4, 4), got {T.shape}")
        if not (np.isfinite(K).all() and np.isfinite(T).all()):
            raise ValueError("camera K or pose has non-finite values")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"camera size must be positive, got {self.width} x {self.height}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "T_world_cam", T)

    @property
    def R(self) -> np.ndarray:
        """(3, 3) rotation camera -> world."""
        return self.T_world_cam[:3, :3]

    @property
    def centre(self) -> np.ndarray:
        """(3,) camera centre in the world frame, metres."""
        return self.T_world_cam[:3, 3]

    def with_pose(self, T_world_cam: np.ndarray) -> "Camera":
        return Camera(self.K, self.width, self.height, T_world_cam)


def scaled_size(width: int, height: int, scale: float) -> tuple[int, int]:
    """(w, h) of an image of ``width x height`` pixels at ``scale`` (round half to even)."""
    if not scale > 0:
        raise InputError(f"render scale must be > 0, got {scale}")
    w, h = int(round(width * scale)), int(round(height * scale))
    if w < 1 or h < 1:
        raise InputError(f"scale {scale} of {width} x {height} gives an empty image ({w} x {h})")
    return w, h


def scale_intrinsics(K: np.ndarray, width: int, height: int, scale: float) -> tuple[np.ndarray, int, int]:
    """Intrinsics and size at ``scale`` (module docstring: pixel-centre convention).

    Args:
        K: (3, 3) intrinsics of the full-size image.
        width, height: full image size, pixels.
        scale: image scale (0.25 = a quarter of the width and height).

    Returns:
        ``(K_scaled (3, 3) float64, w, h)``.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be (3, 3), got {K.shape}")
    w, h = scaled_size(width, height, scale)
    sx, sy = w / width, h / height
    Ks = K.copy()
    Ks[0, 0], Ks[0, 1], Ks[0, 2] = K[0, 0] * sx, K[0, 1] * sx, (K[0, 2] + 0.5) * sx - 0.5
    Ks[1, 1], Ks[1, 2] = K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5
    return Ks, w, h


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Ray directions through every pixel centre, camera frame, scaled to z = 1.

    Returns:
        (H, W, 3) float64: ``K^-1 [u, v, 1]`` for column u and row v.
    """
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    rays = pix @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T
    return rays / rays[..., 2:3]
