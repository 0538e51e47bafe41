"""What every triangle-id backend shares: the interface, its error and the local origin.

A leaf module (it imports no backend), so :mod:`.pyrender_backend` and :mod:`.raycast_backend`
import from here and :mod:`.backends` (the registry and factory) imports them lazily, without a
cycle.
"""

from __future__ import annotations

from typing import Iterable, Mapping, Protocol

import numpy as np

from meshedup.core.errors import EnvironmentUnavailable
from meshedup.render.camera import Camera
from meshedup.render.triangles import TriangleMesh


class BackendUnavailable(EnvironmentUnavailable):
    """The requested backend cannot run here; the message names it and the alternative."""


class Backend(Protocol):
    name: str
    renderer: str
    """What does the work (GL vendor / renderer string, or the ray caster)."""

    def ids(self, key: str, camera: Camera) -> np.ndarray:
        """(H, W) int32 visible-triangle index of mesh ``key`` per pixel, -1 for none."""

    def close(self) -> None: ...


def near_planes(keys: Iterable[str], znear: float | Mapping[str, float], zfar: float) -> dict[str, float]:
    """Each mesh's near clipping plane, metres: ``znear`` for every mesh, or one per mesh key
    (a mapping must name every key). ValueError unless ``0 < znear < zfar`` for each."""
    keys = list(keys)
    if isinstance(znear, Mapping):
        missing = sorted(set(keys) - set(znear))
        if missing:
            raise ValueError(f"no near plane for mesh(es) {missing}")
        near = {k: float(znear[k]) for k in keys}
    else:
        near = {k: float(znear) for k in keys}
    for k, z in near.items():
        if not 0 < z < zfar:
            raise ValueError(f"render.znear/zfar must satisfy 0 < znear < zfar, got {z}, {zfar} "
                             f"(mesh '{k}')")
    return near


def scene_origin(meshes: Mapping[str, TriangleMesh]) -> np.ndarray:
    """(3,) float64 local origin (centre of the meshes' bounding box): float32 GPU/ray
    coordinates are taken relative to it so large world coordinates keep their precision."""
    lo = np.min([m.vertices.min(axis=0) for m in meshes.values()], axis=0)
    hi = np.max([m.vertices.max(axis=0) for m in meshes.values()], axis=0)
    return np.round(0.5 * (lo + hi), 3)
