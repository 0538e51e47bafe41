"""Per-triangle geometry and the per-pixel features looked up from visible-triangle ids.

Both renderers (:mod:`.pyrender_backend`, :mod:`.raycast_backend`) only answer "which triangle
does the ray through each pixel centre hit first" (an ``(H, W)`` id image, -1 for none); every
feature is computed here from those ids, the camera and the mesh, in float64 and rounded once to
float32, so the two backends agree exactly wherever their ids agree.

Definitions (``design.md`` §4), for the visible triangle ``(a, b, c)`` (world frame, metres):

- ``normal``: unit ``(b - a) x (c - a)`` (the mesh's own winding, not flipped towards the
  camera), expressed in the camera frame (x right, y down, z forward).
- ``area``: ``|(b - a) x (c - a)| / 2``, m².
- ``edge_ratio``: longest / shortest edge length (>= 1).
- ``view_angle``: ``atan2(|n x t|, n . t)`` rad, ``t`` = camera centre - triangle centroid; in
  [0, pi] (> pi/2 when the back of the triangle faces the camera).
- ``invdepth``: ``A / z`` where ``z`` is the camera z of the exact intersection of the pixel
  ray with the triangle's plane (not the quantised depth buffer).
- ``mesh_rgb``: the vertex colours interpolated barycentrically at that intersection (0..1).

Pixels without a surface (id -1, or a degenerate/grazing hit with no finite positive depth)
are 0 in every channel, ``valid`` = 0 and id -1.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from meshedup.render.camera import Camera

MAX_TRIANGLES = (1 << 24) - 1
"""Triangle ids are packed into 24-bit colours by the OpenGL backend."""

SURFACE_CHANNELS: tuple[str, ...] = (
    "mesh_rgb.R", "mesh_rgb.G", "mesh_rgb.B", "invdepth", "area",
    "normal.X", "normal.Y", "normal.Z", "edge_ratio", "view_angle",
)
"""Channels :func:`surface_features` computes (the camera-mesh features other than ``rgb``)."""


class MeshError(ValueError):
    """A mesh that cannot be rendered (missing, empty, non-finite); the message names it."""


@dataclass(frozen=True)
class TriangleMesh:
    """A triangle mesh with its per-triangle quantities precomputed (float64, world frame).

    Attributes:
        name: where it came from (a file path), used in error messages.
        vertices: (V, 3) float64 positions, metres.
        faces: (F, 3) int64 vertex indices.
        colors: (V, 3) float64 vertex colours in 0..1, or None.
        normal: (F, 3) unit face normals (0 for degenerate triangles).
        area: (F,) triangle areas, m².
        edge_ratio: (F,) longest / shortest edge (0 for degenerate triangles).
        centroid: (F, 3) triangle centroids.
        offset: (F,) plane offsets ``normal . a``.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    colors: Optional[np.ndarray]
    normal: np.ndarray
    area: np.ndarray
    edge_ratio: np.ndarray
    centroid: np.ndarray
    offset: np.ndarray

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])

    def triangle_soup(self) -> np.ndarray:
        """(F, 3, 3) float64 vertex positions of every triangle."""
        return self.vertices[self.faces]


def mesh_from_arrays(vertices: np.ndarray, faces: np.ndarray, colors: Optional[np.ndarray] = None,
                     name: str = "mesh") -> TriangleMesh:
    """Validate arrays and precompute per-triangle geometry.

    Args:
        vertices: (V, 3) positions, metres.
        faces: (F, 3) vertex indices.
        colors: optional (V, 3) colours in 0..1.
        name: used in error messages (e.g. the file path).

    Raises:
        MeshError: empty mesh, wrong shapes, non-finite vertices, indices out of range, too many
            triangles; the message names ``name``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"{name}: vertices must be (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise MeshError(f"{name}: faces must be (F, 3) integers, got {f.shape} {f.dtype}")
    if len(f) == 0 or len(v) == 0:
        raise MeshError(f"{name}: empty mesh ({len(v)} vertices, {len(f)} triangles)")
    if len(f) > MAX_TRIANGLES:
        raise MeshError(f"{name}: {len(f)} triangles exceed the id limit of {MAX_TRIANGLES}")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MeshError(f"{name}: {int(bad.sum())} vertices are NaN or infinite "
                        f"(first: vertex {int(np.flatnonzero(bad)[0])})")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(f"{name}: face indices out of range [0, {len(v)})")
    c = None
    if colors is not None:
        c = np.asarray(colors, dtype=np.float64)
        if c.shape != v.shape:
            raise MeshError(f"{name}: colours must be (V, 3) like the vertices, got {c.shape}")
        if not np.isfinite(c).all():
            raise MeshError(f"{name}: vertex colours are NaN or infinite")
    tri = v[f]
    a, b, cc = tri[:, 0], tri[:, 1], tri[:, 2]
    cross = np.cross(b - a, cc - a)
    norm = np.linalg.norm(cross, axis=1)
    edges = np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(cc - b, axis=1),
                      np.linalg.norm(a - cc, axis=1)], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        normal = np.where(norm[:, None] > 0, cross / norm[:, None], 0.0)
        shortest = edges.min(axis=1)
        ratio = np.where(shortest > 0, edges.max(axis=1) / shortest, 0.0)
    return TriangleMesh(name=name, vertices=v, faces=f, colors=c, normal=normal, area=0.5 * norm,
                        edge_ratio=ratio, centroid=tri.mean(axis=1),
                        offset=np.einsum("ij,ij->i", normal, a))


def load_mesh(path: Path | str) -> TriangleMesh:
    """Read a PLY (or any open3d mesh format) into a validated :class:`TriangleMesh`."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    mesh = o3d.io.read_triangle_mesh(str(path))
    vertices = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.triangles)
    colors = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else None
    if len(faces) == 0:
        raise MeshError(f"{path}: empty or unreadable mesh ({len(vertices)} vertices, 0 triangles)")
    return mesh_from_arrays(vertices, faces, colors, name=str(path))


def sha256(path: Path | str) -> str:
    """Hex SHA-256 of a file (the source meshes' identity in store attributes)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def surface_features(mesh: TriangleMesh, ids: np.ndarray, camera: Camera, A: float,
                     rays: Optional[np.ndarray] = None,
                     full: bool = True) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per-pixel features of the visible triangles (definitions in the module docstring).

    Args:
        mesh: the rendered mesh.
        ids: (H, W) integer visible-triangle index per pixel, -1 for none.
        camera: the view (its K, size and pose).
        A: inverse-depth scale (inverse depth = A / z, z in metres).
        rays: optional (H, W, 3) :func:`~meshedup.render.camera.pixel_rays` of ``camera`` (cache).
        full: all of :data:`SURFACE_CHANNELS`; False gives only ``invdepth`` (the laser mesh).

    Returns:
        ``(channels, ids)``: ``channels`` maps each channel name (and ``valid``) to an (H, W)
        float32 image; ``ids`` is (H, W) int32 with -1 where no finite surface was found.
    """
    H, W = camera.height, camera.width
    ids = np.asarray(ids)
    if ids.shape != (H, W):
        raise ValueError(f"ids must be ({H}, {W}) for this camera, got {ids.shape}")
    if rays is None:
        from meshedup.render.camera import pixel_rays

        rays = pixel_rays(camera.K, W, H)
    elif rays.shape != (H, W, 3):
        raise ValueError(f"rays must be ({H}, {W}, 3), got {rays.shape}")
    if ids.size and ids.max() >= mesh.n_triangles:
        raise ValueError(f"{mesh.name}: triangle id {int(ids.max())} >= {mesh.n_triangles} triangles")
    R, c = camera.R, camera.centre
    pix = np.flatnonzero(ids.ravel() >= 0)
    tri = ids.ravel()[pix].astype(np.int64)
    ray_w = rays.reshape(-1, 3)[pix] @ R.T          # world direction, camera z component = 1
    n_w = mesh.normal[tri]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (mesh.offset[tri] - n_w @ c) / np.einsum("ij,ij->i", n_w, ray_w)
    ok = np.isfinite(z) & (z > 0)
    pix, tri, ray_w, n_w, z = pix[ok], tri[ok], ray_w[ok], n_w[ok], z[ok]

    out_ids = np.full(H * W, -1, dtype=np.int32)
    out_ids[pix] = tri
    names = SURFACE_CHANNELS if full else ("invdepth",)
    flat = {n: np.zeros(H * W, dtype=np.float32) for n in names}
    flat["invdepth"][pix] = A / z
    flat["valid"] = np.zeros(H * W, dtype=np.float32)
    flat["valid"][pix] = 1.0
    if full:
        flat["area"][pix] = mesh.area[tri]
        flat["edge_ratio"][pix] = mesh.edge_ratio[tri]
        n_c = n_w @ R                                 # R^T n: camera frame
        for k, axis in enumerate("XYZ"):
            flat[f"normal.{axis}"][pix] = n_c[:, k]
        to_cam = c - mesh.centroid[tri]
        flat["view_angle"][pix] = np.arctan2(np.linalg.norm(np.cross(n_w, to_cam), axis=1),
                                             np.einsum("ij,ij->i", n_w, to_cam))
        if mesh.colors is not None:
            rgb = _barycentric_colour(mesh, tri, c + z[:, None] * ray_w)
            for k, ch in enumerate("RGB"):
                flat[f"mesh_rgb.{ch}"][pix] = rgb[:, k]
    return {n: a.reshape(H, W) for n, a in flat.items()}, out_ids.reshape(H, W)


def _barycentric_colour(mesh: TriangleMesh, tri: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k, 3) vertex colours of triangles ``tri`` interpolated at world ``points`` (k, 3)."""
    assert mesh.colors is not None
    f = mesh.faces[tri]
    a, b, c = mesh.vertices[f[:, 0]], mesh.vertices[f[:, 1]], mesh.vertices[f[:, 2]]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    with np.errstate(divide="ignore", invalid="ignore"):
        wb = (d11 * d20 - d01 * d21) / den
        wc = (d00 * d21 - d01 * d20) / den
    w = np.clip(np.nan_to_num(np.stack([1.0 - wb - wc, wb, wc], axis=1), nan=1 / 3), 0.0, 1.0)
    w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    cols = mesh.colors[f]                            # (k, 3 vertices, 3 channels)
    return np.einsum("kv,kvc->kc", w, cols)
