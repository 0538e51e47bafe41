"""Per-triangle geometry and the per-pixel features looked up from visible-triangle ids.

Both renderers (:mod:`.pyrender_backend`, :mod:`.raycast_backend`) only answer "which triangle
does the ray through each pixel centre hit first" (an ``(H, W)`` id image, -1 for none); every
feature is computed here from those ids, the camera and the mesh, in float64 and rounded once to
float32, so the two backends agree exactly wherever their ids agree.

Definitions (camera axes and pixel centres: :mod:`.camera`), for the visible triangle ``(a, b, c)`` (world frame, metres):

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

from meshedup.core.errors import InputError
from meshedup.render.camera import Camera

MAX_TRIANGLES = (1 << 24) - 1
"""Triangle ids are packed into 24-bit colours by the OpenGL backend."""

SURFACE_CHANNELS: tuple[str, ...] = (
    "mesh_rgb.R", "mesh_rgb.G", "mesh_rgb.B", "invdepth", "area",
    "normal.X", "normal.Y", "normal.Z", "edge_ratio", "view_angle",
)
"""Channels :func:`surface_features` computes (the camera-mesh features other than ``rgb``)."""


class MeshError(InputError):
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
        adjacency: (F, 3) the triangle across each edge (a-b, b-c, c-a), -1 on the border.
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
    adjacency: np.ndarray

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])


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
                        offset=np.einsum("ij,ij->i", normal, a), adjacency=_adjacency(f, len(v)))


def _adjacency(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(F, 3) index of the triangle sharing each edge (first other one if non-manifold), -1 if none."""
    F = len(faces)
    e = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)   # (3F, 2)
    key = np.minimum(e[:, 0], e[:, 1]) * n_vertices + np.maximum(e[:, 0], e[:, 1])
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero(ks[1:] == ks[:-1])          # consecutive half-edges on one edge
    adj = np.full(3 * F, -1, dtype=np.int64)
    i, j = order[same], order[same + 1]
    adj[i], adj[j] = j // 3, i // 3
    return adj.reshape(F, 3)


def load_mesh(path: Path | str) -> TriangleMesh:
    """Read a PLY (vertex colours optional) into a validated :class:`TriangleMesh`.

    Read with trimesh, unprocessed (``process=False``: no vertex merging or face removal), so
    triangle ids are the file's face indices; trimesh imports in a fraction of open3d's time.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    try:
        mesh = trimesh.load(str(path), process=False, maintain_order=True, force="mesh")
    except Exception as exc:  # trimesh raises assorted types on malformed files
        raise MeshError(f"{path}: unreadable mesh ({type(exc).__name__}: {exc})") from exc
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise MeshError(f"{path}: empty mesh ({len(vertices)} vertices, 0 triangles)")
    colors = None
    visual = getattr(mesh, "visual", None)
    if visual is not None and getattr(visual, "kind", None) == "vertex":
        colors = np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
    return mesh_from_arrays(vertices, faces, colors, name=str(path))


def sha256(path: Path | str) -> str:
    """Hex SHA-256 of a file (the source meshes' identity in store attributes)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def refine_ids(mesh: TriangleMesh, ids: np.ndarray, camera: Camera,
               rays: Optional[np.ndarray] = None,
               depth_range: tuple[float, float] = (0.0, np.inf)) -> np.ndarray:
    """Make every pixel's id the triangle its ray passes through, by an exact float64 test.

    A rasteriser decides coverage on a sub-pixel grid (vertices snapped to 1/256 pixel on
    llvmpipe) and a float32 ray caster has its own rounding, so a pixel centre within ~1e-3
    pixel of an edge can get the neighbouring triangle. Each covered pixel whose ray misses its
    triangle (scalar triple products of the ray with the triangle's edges, camera frame,
    float64), and each empty pixel beside a covered one, gets instead the nearest triangle the
    ray does pass through among its 8 neighbours' triangles and the 3 triangles across its own
    triangle's edges (unchanged if none). Both backends' ids are refined alike, so they agree
    up to coplanar overlaps (z-fighting) and triangles no nearby pixel saw.

    Args:
        mesh: the rendered mesh.
        ids: (H, W) integer triangle ids, -1 for none.
        camera: the view.
        rays: optional (H, W, 3) pixel rays (camera frame, z = 1).
        depth_range: (znear, zfar) metres: candidates outside are clipped as the renderer clips.

    Returns:
        (H, W) int32 refined ids.
    """
    H, W = camera.height, camera.width
    if rays is None:
        from meshedup.render.camera import pixel_rays

        rays = pixel_rays(camera.K, W, H)
    flat = np.asarray(ids, dtype=np.int64).ravel()
    out = flat.astype(np.int32)
    covered = np.flatnonzero(flat >= 0)
    if covered.size == 0:
        return out.reshape(H, W)
    mark = np.zeros(mesh.n_triangles, dtype=bool)
    mark[flat[covered]] = True
    vis = np.flatnonzero(mark)
    row = np.full(mesh.n_triangles, -1, dtype=np.int64)
    row[vis] = np.arange(len(vis))
    R, c = camera.R, camera.centre
    f = mesh.faces[vis]
    a, b, cc = ((mesh.vertices[f[:, k]] - c) @ R for k in range(3))
    edges = np.stack([np.cross(a, b), np.cross(b, cc), np.cross(cc, a)], axis=1)   # (m, 3, 3)
    ray_flat = rays.reshape(-1, 3)

    def inside_own(rows: np.ndarray, px: np.ndarray) -> np.ndarray:
        """Does the ray of pixel ``px`` pass through visible triangle ``vis[rows]``?"""
        sgn = np.einsum("kej,kj->ke", edges[rows], ray_flat[px])
        return (sgn >= 0).all(axis=1) | (sgn <= 0).all(axis=1)

    def hit_any(tris: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ray of ``px`` passes through triangle ``tris``, its camera z) for any triangles."""
        r = ray_flat[px]
        ft = mesh.faces[tris]
        pa, pb, pc = ((mesh.vertices[ft[:, k]] - c) @ R for k in range(3))
        sgn = np.stack([np.einsum("kj,kj->k", np.cross(pa, pb), r),
                        np.einsum("kj,kj->k", np.cross(pb, pc), r),
                        np.einsum("kj,kj->k", np.cross(pc, pa), r)], axis=1)
        inside = (sgn >= 0).all(axis=1) | (sgn <= 0).all(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            z = (mesh.offset[tris] - mesh.normal[tris] @ c) / \
                np.einsum("kj,kj->k", mesh.normal[tris] @ R, r)
        return inside & np.isfinite(z) & (z > 0) & (z >= znear) & (z <= zfar), z

    znear, zfar = depth_range
    inside = inside_own(row[flat[covered]], covered)
    img = flat.reshape(H, W)
    pad = np.pad(img, 1, constant_values=-1)
    near_covered = np.zeros((H, W), dtype=bool)
    for dy, dx in _NEIGHBOURS:
        near_covered |= pad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] >= 0
    todo = np.concatenate([covered[~inside], np.flatnonzero((img < 0) & near_covered)])
    if todo.size == 0:
        return out.reshape(H, W)
    ty, tx = np.divmod(todo, W)
    own = flat[todo]
    cands = [pad[1 + ty + dy, 1 + tx + dx] for dy, dx in _NEIGHBOURS]
    adj = mesh.adjacency[np.maximum(own, 0)]
    cands += [np.where(own >= 0, adj[:, k], -1) for k in range(3)]
    best, best_z = own.copy(), np.full(todo.size, np.inf)
    for cand in cands:
        sel = np.flatnonzero((cand >= 0) & (cand != own))
        if sel.size == 0:
            continue
        ok, z = hit_any(cand[sel], todo[sel])
        better = ok & (z < best_z[sel])
        best[sel[better]], best_z[sel[better]] = cand[sel[better]], z[better]
    out[todo] = best
    return out.reshape(H, W)


def surface_features(mesh: TriangleMesh, ids: np.ndarray, camera: Camera, A: float,
                     rays: Optional[np.ndarray] = None, full: bool = True,
                     refine: bool = True, depth_range: tuple[float, float] = (0.0, np.inf)
                     ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per-pixel features of the visible triangles (definitions in the module docstring).

    Per-frame work is done once per *visible triangle* (camera-frame normal, view angle, plane,
    barycentric basis; float64), then gathered to the pixels in one table look-up.

    Args:
        mesh: the rendered mesh.
        ids: (H, W) integer visible-triangle index per pixel, -1 for none.
        camera: the view (its K, size and pose).
        A: inverse-depth scale (inverse depth = A / z, z in metres).
        rays: optional (H, W, 3) :func:`~meshedup.render.camera.pixel_rays` of ``camera`` (cache).
        full: all of :data:`SURFACE_CHANNELS`; False gives only ``invdepth`` (the laser mesh).
        refine: first snap ids to the exact ray-triangle test (:func:`refine_ids`).
        depth_range: (znear, zfar) of the renderer, metres (for the refinement).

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
    if refine:
        ids = refine_ids(mesh, ids, camera, rays, depth_range)
    R, c = camera.R, camera.centre
    flat_ids = ids.ravel()
    pix = np.flatnonzero(flat_ids >= 0)
    tri = flat_ids[pix]
    # visible triangles and each pixel's row among them (no sort: a mark-and-lookup table)
    mark = np.zeros(mesh.n_triangles, dtype=bool)
    mark[tri] = True
    vis = np.flatnonzero(mark)
    row = np.empty(mesh.n_triangles, dtype=np.int64)
    row[vis] = np.arange(len(vis))
    inv = row[tri]

    # per visible triangle, camera frame: normal n_c, 1 / (n . (a - c)) (plane through a)
    n_c = mesh.normal[vis] @ R                                   # R^T n
    with np.errstate(divide="ignore"):
        q = 1.0 / (mesh.offset[vis] - mesh.normal[vis] @ c)
    plane = np.concatenate([n_c, q[:, None]], axis=1)[inv]      # (k, 4)
    ray = rays.reshape(-1, 3)[pix]                               # camera frame, z = 1
    invz = np.einsum("ij,ij->i", plane[:, :3], ray) * plane[:, 3]  # 1 / z
    ok = np.isfinite(invz) & (invz > 0)
    if not ok.all():
        pix, inv, ray, invz = pix[ok], inv[ok], ray[ok], invz[ok]

    names = SURFACE_CHANNELS if full else ("invdepth",)
    out = np.zeros((len(names) + 1, H * W), dtype=np.float32)   # + valid
    cols: list[np.ndarray] = [A * invz]
    if full:
        to_cam = c - mesh.centroid[vis]
        n_w = mesh.normal[vis]
        view = np.arctan2(np.linalg.norm(np.cross(n_w, to_cam), axis=1),
                          np.einsum("ij,ij->i", n_w, to_cam))
        per_tri = np.stack([mesh.area[vis], n_c[:, 0], n_c[:, 1], n_c[:, 2],
                            mesh.edge_ratio[vis], view], axis=1).astype(np.float32)[inv]
        rgb = (_barycentric_colour(mesh, vis, inv, R, c, ray)
               if mesh.colors is not None else np.zeros((len(pix), 3), np.float32))
        cols = [rgb[:, 0], rgb[:, 1], rgb[:, 2], A * invz, *per_tri.T]
    out[:-1, pix] = np.stack(cols)
    out[-1, pix] = 1.0
    out_ids = np.full(H * W, -1, dtype=np.int32)
    out_ids[pix] = flat_ids[pix]
    channels = {n: out[k].reshape(H, W) for k, n in enumerate(names)}
    channels["valid"] = out[-1].reshape(H, W)
    return channels, out_ids.reshape(H, W)


def _barycentric_colour(mesh: TriangleMesh, vis: np.ndarray, inv: np.ndarray, R: np.ndarray,
                        c: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """(k, 3) vertex colours of triangles ``vis[inv]`` interpolated where the camera-frame
    ``rays`` (k, 3) hit them: the barycentric weights of the hit point are proportional to the
    scalar triple products ``(b x c) . r``, ``(c x a) . r``, ``(a x b) . r`` (vertices relative
    to the camera centre), so no hit point or plane basis is needed (perspective-correct)."""
    assert mesh.colors is not None
    f = mesh.faces[vis]
    a, b, cc = ((mesh.vertices[f[:, k]] - c) @ R for k in range(3))
    edges = np.stack([np.cross(b, cc), np.cross(cc, a), np.cross(a, b)], axis=1)   # (m, 3, 3)
    s = np.einsum("kej,kj->ke", edges[inv], rays)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = s / s.sum(axis=1, keepdims=True)
    w = np.clip(np.nan_to_num(w, nan=1.0 / 3.0), 0.0, 1.0).astype(np.float32)
    w /= np.maximum(w.sum(axis=1, keepdims=True), np.float32(1e-12))
    cols = mesh.colors[f].astype(np.float32)                        # (m, 3 vertices, 3 channels)
    return np.einsum("kv,kvc->kc", w, cols[inv])
