"""Triangle-mesh primitives with flat per-face normals and metric texture coordinates.

A :class:`Part` is one piece of geometry in one material. Texture coordinates are in metres
(a tiling material divides them by its tile size), taken as dot products of the corner
positions with the face's in-plane axes, so coplanar faces of neighbouring boxes share one
continuous texture. Faces are counter-clockwise seen from the side their normal points to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshedup.core.exact import mm, norm

UP = np.array([0.0, 0.0, 1.0])


@dataclass
class Part:
    """Geometry in one material: vertices (N, 3) m, faces (M, 3), normals (N, 3), uv (N, 2) m."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    material: str
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """sRGB multiplier (0..1) of the material's texture colour."""

    def __post_init__(self) -> None:
        n = len(self.vertices)
        if self.vertices.shape != (n, 3) or self.normals.shape != (n, 3) or self.uv.shape != (n, 2):
            raise ValueError(f"Part {self.material}: inconsistent shapes {self.vertices.shape}, "
                             f"{self.normals.shape}, {self.uv.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"Part {self.material}: faces must be (M, 3), got {self.faces.shape}")

    def transformed(self, T: np.ndarray) -> "Part":
        """Copy moved by the rigid 4x4 ``T`` (uv unchanged)."""
        R, t = T[:3, :3], T[:3, 3]
        return Part(mm(self.vertices, R.T) + t, self.faces, mm(self.normals, R.T), self.uv,
                    self.material, self.tint)


def concat(parts: list[Part]) -> Part:
    """Concatenate parts of one material and tint into one part."""
    if not parts:
        raise ValueError("concat: no parts")
    offs = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return Part(np.concatenate([p.vertices for p in parts]),
                np.concatenate([p.faces + o for p, o in zip(parts, offs)]),
                np.concatenate([p.normals for p in parts]),
                np.concatenate([p.uv for p in parts]), parts[0].material, parts[0].tint)


def quad(p0: np.ndarray, eu: np.ndarray, ev: np.ndarray, su: float, sv: float, material: str,
         tint: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> Part:
    """Rectangle with corner ``p0``, unit edge directions ``eu``, ``ev`` and sides su, sv (m).

    The normal is ``eu x ev``.
    """
    p0, eu, ev = (np.asarray(a, dtype=np.float64) for a in (p0, eu, ev))
    v = np.array([p0, p0 + su * eu, p0 + su * eu + sv * ev, p0 + sv * ev])
    n = np.cross(eu, ev)
    n = n / norm(n)
    uv = np.stack([mm(v, eu), mm(v, ev)], axis=1)
    return Part(v, np.array([[0, 1, 2], [0, 2, 3]]), np.tile(n, (4, 1)), uv, material, tint)


def box(origin: np.ndarray, R: np.ndarray, size: tuple[float, float, float], material: str,
        tint: tuple[float, float, float] = (1.0, 1.0, 1.0), bottom: bool = False,
        front: bool = True) -> Part:
    """Box [0, sx] x [0, sy] x [0, sz] in the frame (``origin``, columns of ``R``), outward normals.

    ``front`` is the -y face, ``bottom`` the -z face (skipped by default: never seen).
    """
    o = np.asarray(origin, dtype=np.float64)
    ex, ey, ez = R[:, 0], R[:, 1], R[:, 2]
    sx, sy, sz = size
    faces = [
        quad(o + sy * ey + sx * ex, -ex, ez, sx, sz, material, tint),   # +y (back)
        quad(o + sy * ey, -ey, ez, sy, sz, material, tint),             # -x
        quad(o + sx * ex, ey, ez, sy, sz, material, tint),              # +x
        quad(o + sz * ez, ex, ey, sx, sy, material, tint),              # +z (top)
    ]
    if front:
        faces.append(quad(o, ex, ez, sx, sz, material, tint))           # -y (front)
    if bottom:
        faces.append(quad(o, ey, ex, sy, sx, material, tint))           # -z
    return concat(faces)


def frame_from_x(ex: np.ndarray) -> np.ndarray:
    """Right-handed rotation whose x axis is the horizontal unit vector ``ex`` and z is up."""
    ex = np.asarray(ex, dtype=np.float64)
    ex = ex / norm(ex)
    ey = np.cross(UP, ex)
    return np.stack([ex, ey, UP], axis=1)


def cylinder(base: np.ndarray, axis: np.ndarray, radius: float, height: float, segments: int,
             material: str, tint: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> Part:
    """Capped cylinder from ``base`` along unit ``axis`` (smooth side normals, flat top cap)."""
    base = np.asarray(base, dtype=np.float64)
    a = np.asarray(axis, dtype=np.float64)
    a = a / norm(a)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, ref)
    u /= norm(u)
    w = np.cross(a, u)
    ang = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    radial = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w           # (S+1, 3)
    bottom = base + radius * radial
    top = bottom + height * a
    v_side = np.concatenate([bottom, top])
    n_side = np.concatenate([radial, radial])
    uv_side = np.concatenate([np.stack([ang * radius, np.zeros_like(ang)], 1),
                              np.stack([ang * radius, np.full_like(ang, height)], 1)])
    k = np.arange(segments)
    s1 = segments + 1
    f_side = np.concatenate([np.stack([k, k + 1, k + 1 + s1], 1), np.stack([k, k + 1 + s1, k + s1], 1)])
    centre = base + height * a
    v_cap = np.concatenate([centre[None], top[:-1]])
    n_cap = np.tile(a, (segments + 1, 1))
    uv_cap = np.concatenate([np.zeros((1, 2)), radius * np.stack([np.cos(ang[:-1]), np.sin(ang[:-1])], 1)])
    kk = np.arange(segments)
    f_cap = np.stack([np.zeros(segments, int), 1 + kk, 1 + (kk + 1) % segments], 1) + len(v_side)
    return Part(np.concatenate([v_side, v_cap]), np.concatenate([f_side, f_cap]),
                np.concatenate([n_side, n_cap]), np.concatenate([uv_side, uv_cap]), material, tint)


def blob(rng: np.random.Generator, centre: np.ndarray, radii: tuple[float, float, float],
         roughness: float, subdivisions: int, material: str,
         tint: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> Part:
    """Lumpy ellipsoid (tree crown, bush): icosphere with radial noise ``roughness`` x radius."""
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    unit = np.asarray(ico.vertices, dtype=np.float64)
    r = 1.0 + roughness * rng.uniform(-1.0, 1.0, len(unit))
    v = unit * r[:, None] * np.asarray(radii)[None, :]
    mesh = trimesh.Trimesh(v, ico.faces, process=False)
    normals = np.asarray(mesh.vertex_normals, dtype=np.float64)
    uv = np.stack([v[:, 0] + v[:, 1], v[:, 2]], axis=1)
    return Part(v + np.asarray(centre, dtype=np.float64), np.asarray(ico.faces), normals, uv, material, tint)
