"""Renderer backends: which triangle each pixel ray hits first, and nothing else.

A backend holds one or more named meshes (``"camera"``, ``"laser"``) for a whole sequence and
answers :meth:`Backend.ids` per view: an ``(H, W)`` int32 image of visible-triangle indices (-1
for no surface within ``[znear, zfar]``; the near plane may differ per mesh). Features are computed from those ids by
:func:`meshedup.render.triangles.surface_features`, so backends differ only here.

- ``pyrender`` (:mod:`.pyrender_backend`): OpenGL via pyrender offscreen (EGL or OSMesa).
- ``raycast`` (:mod:`.raycast_backend`): open3d ``RaycastingScene`` on the CPU (no OpenGL).

This module is only the registry and factory: the backends are imported when opened, and what
they share (the :class:`Backend` interface, :class:`BackendUnavailable`, :func:`scene_origin`)
lives in :mod:`.base`, re-exported here; no backend imports this module.
"""

from __future__ import annotations

from typing import Mapping

from meshedup.render.base import Backend, BackendUnavailable, near_planes, scene_origin
from meshedup.render.triangles import TriangleMesh

__all__ = ["BACKENDS", "Backend", "BackendUnavailable", "near_planes", "open_backend", "scene_origin"]

BACKENDS = ("pyrender", "raycast")


def open_backend(name: str, meshes: Mapping[str, TriangleMesh],
                 znear: float | Mapping[str, float], zfar: float, platform: str = "egl") -> Backend:
    """Create backend ``name`` for ``meshes``; ``znear`` one near plane or one per mesh key.

    Raises:
        BackendUnavailable: unknown name, or the backend cannot start here (e.g. no OpenGL).
    """
    near_planes(meshes, znear, zfar)   # checked before a backend starts
    if not meshes:
        raise ValueError("no meshes to render")
    if name == "pyrender":
        from meshedup.render.pyrender_backend import PyrenderBackend

        return PyrenderBackend(meshes, znear, zfar, platform)
    if name == "raycast":
        from meshedup.render.raycast_backend import RaycastBackend

        return RaycastBackend(meshes, znear, zfar)
    raise BackendUnavailable(f"render.backend '{name}' is unknown; choose one of {BACKENDS}")
