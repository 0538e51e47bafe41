"""Free-space carving of a fused mesh: remove the surface that the sensor later saw through.

A projective TSDF updates a voxel only near what a view measures (open3d's ScalableTSDFVolume
allocates and integrates the blocks within the truncation of each depth sample), so a surface
fused once and then vacated (a car that drove on: its *trail*) is never carved by the views that
look through it to a farther surface. This module applies that evidence after marching cubes:
in each view that was integrated, a vertex is

- *seen* when the view measured a depth within the truncation of it (``|d - z| <= trunc``, along
  the ray, open3d's signed distance), and
- *seen through* when the view measured a depth beyond it by more than the truncation
  (``d - z > trunc``): free space the TSDF could not record.

A vertex seen through in at least ``fusion.carve_views`` views and in more than
``fusion.carve_ratio`` times the views that see it is removed, with its triangles. Views where
it lies behind the measured surface (occluded), outside the image or where there is no depth do
not vote. The same rule serves the camera mesh (the stereo depth maps, cam2 poses) and the laser
mesh (each scan's virtual depth images, meshedup.recon.fusion.laser_views); each mesh's own
truncation is its margin.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np


@dataclass(frozen=True)
class View:
    """One integrated depth image: (H, W) metres along the optical axis (0 = none), its 3x3
    intrinsics and its world -> camera 4x4 extrinsic (open3d's convention)."""

    depth: np.ndarray
    K: np.ndarray
    extrinsic: np.ndarray


@dataclass
class Votes:
    """Per vertex: views that measured it (``seen``) and views that measured beyond it
    (``through``)."""

    seen: np.ndarray
    through: np.ndarray

    def carved(self, min_views: int, ratio: float) -> np.ndarray:
        """(N,) bool: vertices seen through in >= ``min_views`` views and > ``ratio`` x seen."""
        return (self.through >= min_views) & (self.through > ratio * self.seen)


def free_space_votes(vertices: np.ndarray, views: Iterable[View], trunc: float) -> Votes:
    """Count, for each vertex (N, 3 world metres), the views that see it and see through it.

    A vertex projects to pixel ``round(f x / z + c)`` as open3d's integration projects a voxel;
    the signed distance ``(d - z) * |p| / z`` is along the ray, as open3d's. ``trunc`` > 0.
    """
    if trunc <= 0:
        raise ValueError(f"trunc must be > 0, got {trunc}")
    V = np.asarray(vertices, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f"vertices must be (N, 3), got {V.shape}")
    seen = np.zeros(len(V), np.int32)
    through = np.zeros(len(V), np.int32)
    for view in views:
        depth = np.asarray(view.depth)
        h, w = depth.shape
        E = np.asarray(view.extrinsic, dtype=np.float64)
        p = V @ E[:3, :3].T + E[:3, 3]
        idx = np.flatnonzero(p[:, 2] > 1e-6)
        q = p[idx]
        z = q[:, 2]
        u = np.floor(view.K[0, 0] * q[:, 0] / z + view.K[0, 2] + 0.5).astype(np.int64)
        v = np.floor(view.K[1, 1] * q[:, 1] / z + view.K[1, 2] + 0.5).astype(np.int64)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        idx, q, z, u, v = idx[inside], q[inside], z[inside], u[inside], v[inside]
        d = depth[v, u].astype(np.float64)
        has = d > 0
        sdf = (d - z) * np.linalg.norm(q, axis=1) / z
        seen[idx[has & (np.abs(sdf) <= trunc)]] += 1
        through[idx[has & (sdf > trunc)]] += 1
    return Votes(seen=seen, through=through)


def carve(mesh: Any, views: Iterable[View], trunc: float, min_views: int,
          ratio: float) -> tuple[Any, int]:
    """Remove from the open3d ``mesh`` (in place) the vertices the views saw through (see the
    module docstring) and the triangles that use them; returns ``(mesh, vertices removed)``.
    ``min_views`` >= 1, ``ratio`` >= 0."""
    if min_views < 1 or ratio < 0:
        raise ValueError(f"min_views must be >= 1 and ratio >= 0, got {min_views}, {ratio}")
    votes = free_space_votes(np.asarray(mesh.vertices), views, trunc)
    gone = votes.carved(min_views, ratio)
    n = int(np.count_nonzero(gone))
    if n:
        mesh.remove_vertices_by_mask(gone)
        mesh.compute_vertex_normals()
    return mesh, n
