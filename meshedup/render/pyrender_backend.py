"""OpenGL triangle-id backend on pyrender offscreen (EGL, falling back to OSMesa).

Each mesh is uploaded once as one indexed primitive and drawn with ``RenderFlags.FLAT`` through
this package's own ``shaders/flat.{vert,frag}``. The triangle id travels as a ``flat`` vertex
colour from each triangle's *provoking vertex* (OpenGL's default, the last one): the upload
(:func:`provoking_layout`) gives every triangle a last vertex of its own, appending bit-exact
copies of shared ones, and that vertex's colour is the face index + 1 packed into 24-bit RGB
(0 = background). The image is the one ``gl_PrimitiveID`` gives for one indexed draw, but
llvmpipe draws it in about a fifth less time (40 against 51 ms per id pass on the default
meshes): a fragment shader that reads ``gl_PrimitiveID`` makes Mesa assemble every primitive
again to attach the id. The copies have the same positions, so coverage and depth are
unchanged. The pass is double-sided, and ``GL_MULTISAMPLE`` is disabled for every draw
(:func:`_id_renderer_class`): pyrender always draws into a 4x multisample framebuffer, whose
resolve would otherwise blend ids at triangle edges; with multisampling off every sample of a
pixel gets the pixel-centre fragment, so the resolve is exact (the same holds on OSMesa, where
``RenderFlags.SEG`` does not work). The ids are then refined by an exact float64 ray-triangle
test (:func:`meshedup.render.triangles.refine_ids`) against OpenGL's sub-pixel snapping.

Pixel centres: pyrender's projection puts pixel ``u`` at ``[u, u + 1]``, so the principal point
passed to it is ``cx + 0.5`` (``meshedup.render.camera`` convention: centres at integers).
"""

from __future__ import annotations

import logging
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from meshedup.render import gl
from meshedup.render.base import BackendUnavailable, near_planes, scene_origin
from meshedup.render.camera import Camera
from meshedup.render.triangles import MeshError, TriangleMesh

log = logging.getLogger("meshedup")

SHADER_DIR = Path(__file__).with_name("shaders")
"""Holds ``flat.vert`` / ``flat.frag``: the triangle-id programs used for FLAT renders."""


MAX_GL_VERTICES = 1 << 24
"""pyrender keeps index arrays as float32 before uploading them: exact below 2**24 vertices."""


def provoking_layout(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Give every face a last (provoking) vertex no other face has as its last.

    The first face ending at a vertex keeps it; each later one gets a new copy of that vertex,
    appended after the originals. Positions are copied, not recomputed, and the faces keep their
    order and winding, so the rasterised coverage and depth are those of the original mesh.

    Args:
        faces: (F, 3) vertex indices.
        n_vertices: V, the number of vertices ``faces`` index.

    Returns:
        ``(faces (F, 3) int64, source (V', ) int64)``: the faces over the new vertex list, and
        the original vertex each new vertex copies (``source[:V]`` is ``arange(V)``).
    """
    faces = np.asarray(faces, dtype=np.int64)
    last = faces[:, 2]
    order = np.argsort(last, kind="stable")
    taken = np.zeros(len(order), dtype=bool)
    taken[1:] = last[order][1:] == last[order][:-1]       # not the first face ending there
    later = np.sort(order[taken])                          # copies in face order
    out = faces.copy()
    out[later, 2] = n_vertices + np.arange(len(later))
    return out, np.concatenate([np.arange(n_vertices), last[later]])


def id_colours(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(V, 4) float32 vertex colours that carry face index + 1 as 24-bit RGB bytes / 255 at
    each face's last vertex (:func:`provoking_layout` makes those unique); alpha 1."""
    ids = np.arange(1, len(faces) + 1, dtype=np.int64)
    c = np.zeros((n_vertices, 4), dtype=np.float32)
    c[:, 3] = 1.0
    c[faces[:, 2], :3] = np.stack([(ids >> 16) & 255, (ids >> 8) & 255, ids & 255], axis=1)
    c[:, :3] /= np.float32(255.0)
    return c


def decode_ids(rgba: np.ndarray) -> np.ndarray:
    """(H, W, 3+) uint8 colour image -> (H, W) int32 triangle ids, -1 for background."""
    c = rgba.astype(np.int32)
    return ((c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]) - 1


class PyrenderBackend:
    """One pyrender scene and offscreen renderer for a sequence, reused for every frame."""

    name = "pyrender"

    def __init__(self, meshes: Mapping[str, TriangleMesh], znear: float | Mapping[str, float],
                 zfar: float, platform: str = "egl") -> None:
        try:
            pyrender = gl.import_pyrender(platform)
        except (gl.RendererUnavailable, ImportError, OSError) as exc:
            raise BackendUnavailable(
                f"render.backend 'pyrender' is unavailable (platform '{platform}'): {exc}; "
                "use render.backend=raycast for the CPU ray caster") from exc
        self._pyrender = pyrender
        self.platform = gl.select_platform(platform)
        self.znear, self.zfar = near_planes(meshes, znear, zfar), float(zfar)
        self.origin = scene_origin(meshes)
        self.meshes = dict(meshes)
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0, 0.0, 0.0])
        material = pyrender.MetallicRoughnessMaterial(
            baseColorFactor=[1.0, 1.0, 1.0, 1.0], doubleSided=True, alphaMode="OPAQUE")
        self._nodes: dict[str, Any] = {}
        self._material = material
        for key, mesh in self.meshes.items():
            faces, source = provoking_layout(mesh.faces, len(mesh.vertices))
            if len(source) > MAX_GL_VERTICES:
                raise MeshError(f"{mesh.name}: the id pass needs {len(source)} vertices for "
                                f"{mesh.n_triangles} triangles, beyond pyrender's {MAX_GL_VERTICES} "
                                "(its indices are float32); use render.backend=raycast")
            self._add_node(key, mesh, faces, source, id_colours(faces, len(source)))
        self._cam_node = None
        self._renderer: Any = None
        self.renderer = ""

    # ------------------------------------------------------------------ internals
    def _add_node(self, name: str, mesh: TriangleMesh, faces: np.ndarray, source: np.ndarray,
                  colours: np.ndarray | None = None) -> None:
        """Upload ``mesh`` as one indexed primitive over the vertices ``source`` (local float32
        coordinates) and add it to the scene under ``name``."""
        pyrender = self._pyrender
        prim = pyrender.Primitive(
            positions=(mesh.vertices[source] - self.origin).astype(np.float32),
            indices=np.asarray(faces).astype(np.uint32), color_0=colours, material=self._material,
            mode=pyrender.constants.GLTF.TRIANGLES)
        self._nodes[name] = self.scene.add(pyrender.Mesh([prim]), name=name)

    def _ensure_renderer(self, width: int, height: int) -> Any:
        if self._renderer is None:
            try:
                self._renderer = self._pyrender.OffscreenRenderer(width, height)
            except Exception as exc:  # EGL/OSMesa failures surface as assorted types
                raise BackendUnavailable(
                    f"render.backend 'pyrender': cannot create an offscreen context on "
                    f"'{self.platform}' ({type(exc).__name__}: {exc}); use render.backend=raycast"
                ) from exc
            self._renderer._platform.make_current()
            self.renderer = gl.gl_renderer_string()
            log.info("pyrender on %s: %s", self.platform, self.renderer)
        r = self._renderer
        if (r.viewport_width, r.viewport_height) != (width, height):
            r.viewport_width, r.viewport_height = width, height
        id_cls = _id_renderer_class()
        if type(r._renderer) is not id_cls:   # pyrender may recreate it on resize
            r._renderer.__class__ = id_cls
        return r

    def _set_camera(self, camera: Camera, znear: float) -> None:
        K = camera.K
        if K[0, 1] != 0:
            raise ValueError(f"pyrender backend needs zero skew, got K[0, 1] = {K[0, 1]}")
        cam = self._pyrender.IntrinsicsCamera(
            fx=K[0, 0], fy=K[1, 1], cx=K[0, 2] + 0.5, cy=K[1, 2] + 0.5,
            znear=znear, zfar=self.zfar)
        T = camera.T_world_cam.copy()
        T[:3, 3] -= self.origin
        pose = T @ gl.CV_TO_GL
        # Always through set_pose, which keeps the matrix as given: a node built with
        # ``pose=`` rebuilds its matrix from a quaternion (last bits off), so the first frame a
        # renderer drew, and so which frames a render pool's workers took first, moved pixels
        # on triangle edges.
        if self._cam_node is None:
            self._cam_node = self.scene.add(cam)
        self._cam_node.camera = cam
        self.scene.set_pose(self._cam_node, pose)

    def _show_only(self, key: str) -> None:
        if key not in self._nodes:
            raise KeyError(f"no mesh '{key}' in this backend (has {sorted(self._nodes)})")
        for k, node in self._nodes.items():
            node.mesh.is_visible = k == key

    # ------------------------------------------------------------------ API
    def render(self, key: str, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """Triangle ids (H, W) int32 and the depth buffer (H, W) float32 metres (0 = none)."""
        r = self._ensure_renderer(camera.width, camera.height)
        self._set_camera(camera, self.znear[key])
        self._show_only(key)
        flags = self._pyrender.RenderFlags
        color, depth = r.render(self.scene, flags=flags.FLAT | flags.RGBA)
        ids = decode_ids(color)
        if ids.max() >= self.meshes[key].n_triangles:
            raise RuntimeError(f"pyrender returned triangle id {ids.max()} beyond mesh '{key}' "
                               "(blended colours: multisampling was not disabled?)")
        return ids, depth

    def ids(self, key: str, camera: Camera) -> np.ndarray:
        return self.render(key, camera)[0]

    def depth(self, key: str, camera: Camera) -> np.ndarray:
        """Bare depth-only render (H, W) float32 metres, 0 = none: the benchmark baseline, so it
        draws the mesh as loaded (its own vertices, no id colours; uploaded on first use)."""
        bare = f"{key} (as loaded)"
        if bare not in self._nodes:
            mesh = self.meshes[key]
            self._add_node(bare, mesh, mesh.faces, np.arange(len(mesh.vertices)))
        r = self._ensure_renderer(camera.width, camera.height)
        self._set_camera(camera, self.znear[key])
        self._show_only(bare)
        return r.render(self.scene, flags=self._pyrender.RenderFlags.DEPTH_ONLY)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.delete()
            self._renderer = None


@lru_cache(maxsize=1)
def _id_renderer_class() -> type:
    """pyrender's Renderer with multisampling disabled for every draw and the triangle-id
    shaders for FLAT renders (defined once pyrender has been imported on the chosen platform)."""
    pyrender = gl.import_pyrender()
    from OpenGL import GL

    from pyrender.shader_program import ShaderProgramCache

    class IdRenderer(pyrender.Renderer):  # type: ignore[misc, valid-type]
        def _bind_and_draw_primitive(self, primitive: Any, pose: Any, program: Any, flags: Any) -> None:
            GL.glDisable(GL.GL_MULTISAMPLE)
            super()._bind_and_draw_primitive(primitive, pose, program, flags)

        def _get_primitive_program(self, primitive: Any, flags: Any, program_flags: Any) -> Any:
            if not flags & pyrender.RenderFlags.FLAT:
                return super()._get_primitive_program(primitive, flags, program_flags)
            if getattr(self, "_id_programs", None) is None:
                self._id_programs = ShaderProgramCache(shader_dir=str(SHADER_DIR))
            default, self._program_cache = self._program_cache, self._id_programs
            try:
                return super()._get_primitive_program(primitive, flags, program_flags)
            finally:
                self._program_cache = default

        def delete(self) -> None:
            if getattr(self, "_id_programs", None) is not None:
                self._id_programs.clear()
                self._id_programs = None
            super().delete()

    return IdRenderer
