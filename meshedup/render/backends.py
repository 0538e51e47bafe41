"""Renderer backends: which triangle each pixel ray hits first, and nothing else.

A backend holds one or more named meshes (``"camera"``, ``"laser"``) for a whole sequence and
answers :meth:`Backend.ids` per view: an ``(H, W)`` int32 image of visible-triangle indices (-1
for no surface within ``[znear, zfar]``). Features are computed from those ids by
:func:`meshedup.render.triangles.surface_features`, so backends differ only here.

- ``pyrender`` (:mod:`.pyrender_backend`): OpenGL via pyrender offscreen (EGL or OSMesa).
- ``raycast`` (:mod:`.raycast_backend`): open3d ``RaycastingScene`` on the CPU (no OpenGL).
"""

from __future__ import annotations

from typing import Mapping, Protocol

import numpy as np

from meshedup.render.camera import Camera
from meshedup.render.triangles import TriangleMesh

BACKENDS = ("pyrender", "raycast")


class BackendUnavailable(RuntimeError):
    """The requested backend cannot run here; the message names it and the alternative."""


class Backend(Protocol):
    name: str
    renderer: str
    """What does the work (GL vendor / renderer string, or the ray caster)."""

    def ids(self, key: str, camera: Camera) -> np.ndarray:
        """(H, W) int32 visible-triangle index of mesh ``key`` per pixel, -1 for none."""

    def close(self) -> None: ...


def scene_origin(meshes: Mapping[str, TriangleMesh]) -> np.ndarray:
    """(3,) float64 local origin (centre of the meshes' bounding box): float32 GPU/ray
    coordinates are taken relative to it so large world coordinates keep their precision."""
    lo = np.min([m.vertices.min(axis=0) for m in meshes.values()], axis=0)
    hi = np.max([m.vertices.max(axis=0) for m in meshes.values()], axis=0)
    return np.round(0.5 * (lo + hi), 3)


def open_backend(name: str, meshes: Mapping[str, TriangleMesh], znear: float, zfar: float,
                 platform: str = "egl") -> Backend:
    """Create backend ``name`` for ``meshes``.

    Raises:
        BackendUnavailable: unknown name, or the backend cannot start here (e.g. no OpenGL).
    """
    if not 0 < znear < zfar:
        raise ValueError(f"render.znear/zfar must satisfy 0 < znear < zfar, got {znear}, {zfar}")
    if not meshes:
        raise ValueError("no meshes to render")
    if name == "pyrender":
        from meshedup.render.pyrender_backend import PyrenderBackend

        return PyrenderBackend(meshes, znear, zfar, platform)
    if name == "raycast":
        from meshedup.render.raycast_backend import RaycastBackend

        return RaycastBackend(meshes, znear, zfar)
    raise BackendUnavailable(f"render.backend '{name}' is unknown; choose one of {BACKENDS}")
