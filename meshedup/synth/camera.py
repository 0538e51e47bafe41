"""Camera sensors of the synthetic car: calibration, pyrender rendering, sensor noise.

Calibration follows KITTI: rectified cameras share K; a point X in cam0 coordinates projects
into camera i as K (X + t_i) with t_i = K^-1 P_i[:, 3] = (tx_i, 0, 0). cam0/cam1 are the grey
pair (cam1 ``grey_baseline`` to the right of cam0), cam2/cam3 the colour pair (cam2's centre at
x = -cam2_offset, cam3 ``baseline`` to the right of cam2).

Rendering uses pyrender (one OffscreenRenderer per sequence, reused across frames) with the
sky as background colour, anti-aliased by pyrender's multisampled framebuffer. Lighting is a
Lambertian sun plus ambient light baked into per-vertex colour multipliers and rendered with
pyrender's FLAT shader (texture x vertex colour): five times faster than its PBR shader on
llvmpipe, and matte surfaces need nothing more. OpenGL samples pixel centres at half-integers, KITTI/OpenCV at
integers, so the GL principal point is shifted by +0.5 px to keep P exact.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from meshedup.core.config import SynthConfig
from meshedup.io.kitti import Calib
from meshedup.render.gl import CV_TO_GL, import_pyrender
from meshedup.core.exact import mm, norm
from meshedup.synth.primitives import Part
from meshedup.synth.scene import Lighting, Scene


def intrinsics(cfg: SynthConfig) -> np.ndarray:
    """3x3 K of every rectified camera (pixels)."""
    return np.array([[cfg.focal, 0.0, cfg.cx], [0.0, cfg.focal, cfg.cy], [0.0, 0.0, 1.0]])


def camera_offsets(cfg: SynthConfig) -> dict[int, float]:
    """x component of t_i = K^-1 P_i[:, 3] for cameras 0..3, metres."""
    return {0: 0.0, 1: -cfg.grey_baseline, 2: cfg.cam2_offset, 3: cfg.cam2_offset - cfg.baseline}


def projections(cfg: SynthConfig) -> dict[int, np.ndarray]:
    """P0..P3 (3x4): K [I | t_i]."""
    K = intrinsics(cfg)
    out = {}
    for cam, tx in camera_offsets(cfg).items():
        Rt = np.hstack([np.eye(3), np.array([[tx], [0.0], [0.0]])])
        out[cam] = mm(K, Rt)
    return out


def shade(normals: np.ndarray, lighting: Lighting) -> np.ndarray:
    """(N,) sRGB brightness factor of surfaces with unit ``normals`` (N, 3) under ``lighting``.

    Linear irradiance ambient + sun_intensity * max(0, n . -sun_direction), gamma-encoded
    (1/2.2) so that it multiplies sRGB texture colours.
    """
    d = lighting.sun_direction / norm(lighting.sun_direction)
    lin = lighting.ambient + lighting.sun_intensity * np.maximum(0.0, -mm(normals, d))
    return lin ** (1.0 / 2.2)


def _primitive(pyrender: Any, part: "_Merged", scene: Scene, cache: dict,
               R_light: np.ndarray | None = None) -> Any:
    """One pyrender primitive for a (material-merged) part; tint x lighting as COLOR_0.

    ``R_light`` rotates the part's normals into G for lighting (a moving car's first pose; its
    baked lighting does not follow its small heading changes).
    """
    tile = np.asarray(scene.tiles[part.material], dtype=np.float64)
    if part.material not in cache:
        h, w = scene.textures[part.material].shape[:2]
        if (3 * w) % 4:
            # pyrender leaves GL_UNPACK_ALIGNMENT at 4: other widths read past each row.
            raise ValueError(f"texture '{part.material}': width {w} px is not a multiple of 4")
        tex = pyrender.Texture(source=scene.textures[part.material], source_channels="RGB")
        cache[part.material] = pyrender.MetallicRoughnessMaterial(
            baseColorTexture=tex, metallicFactor=0.0, roughnessFactor=1.0)
    normals = part.normals if R_light is None else mm(part.normals, R_light.T)
    mult = part.colours * shade(normals, scene.lighting)[:, None]
    color = np.hstack([mult, np.ones((len(mult), 1))]).astype(np.float32)
    return pyrender.Primitive(positions=part.vertices.astype(np.float32),
                              normals=part.normals.astype(np.float32),
                              texcoord_0=(part.uv / tile).astype(np.float32),
                              color_0=color, indices=part.faces.astype(np.uint32),
                              material=cache[part.material])


class _Merged:
    """Parts of one material merged into one primitive (per-vertex tints)."""

    def __init__(self, parts: list[Part]) -> None:
        offs = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        self.material = parts[0].material
        self.vertices = np.concatenate([p.vertices for p in parts])
        self.faces = np.concatenate([p.faces + o for p, o in zip(parts, offs)])
        self.normals = np.concatenate([p.normals for p in parts])
        self.uv = np.concatenate([p.uv for p in parts])
        self.colours = np.concatenate([np.tile(p.tint, (len(p.vertices), 1)) for p in parts])


def _merge(parts: list[Part]) -> list[_Merged]:
    by_mat: dict[str, list[Part]] = {}
    for p in parts:
        by_mat.setdefault(p.material, []).append(p)
    return [_Merged(v) for _, v in sorted(by_mat.items())]


class CameraRig:
    """Renders the scene from any camera pose with one reused OffscreenRenderer.

    Args:
        scene: the true scene in the ground frame G.
        cfg: synth params (image size, intrinsics, clipping planes).
        platform: ``render.platform`` (``egl`` or ``osmesa``).
    """

    def __init__(self, scene: Scene, cfg: SynthConfig, platform: str) -> None:
        pyrender = import_pyrender(platform)
        self._pyrender = pyrender
        self.cfg = cfg
        lit = scene.lighting
        self.scene = pyrender.Scene(bg_color=np.append(lit.sky_rgb, 1.0))
        cache: dict = {}
        self.scene.add(pyrender.Mesh([_primitive(pyrender, m, scene, cache) for m in _merge(scene.static)]))
        self.cars = []
        for car in scene.moving:
            mesh = pyrender.Mesh([_primitive(pyrender, m, scene, cache, car.poses[0][:3, :3])
                                  for m in _merge(car.parts)])
            self.cars.append((self.scene.add(mesh, pose=car.poses[0]), car))
        # +0.5 px: GL samples pixel centres at half-integers.
        cam = pyrender.IntrinsicsCamera(cfg.focal, cfg.focal, cfg.cx + 0.5, cfg.cy + 0.5,
                                        znear=cfg.znear, zfar=cfg.zfar)
        self.cam_node = self.scene.add(cam, pose=np.eye(4))
        self.renderer = pyrender.OffscreenRenderer(cfg.image_width, cfg.image_height)

    def set_frame(self, i: int) -> None:
        """Move the moving cars to frame ``i``."""
        for node, car in self.cars:
            self.scene.set_pose(node, car.poses[i])

    def render(self, T_G_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Render from camera pose ``T_G_cam`` (4x4, KITTI camera axes).

        Returns:
            rgb (H, W, 3) uint8 (noise-free) and depth (H, W) float32 metres along the optical
            axis (0 where no surface).
        """
        self.scene.set_pose(self.cam_node, mm(T_G_cam, CV_TO_GL))
        rgb, depth = self.renderer.render(self.scene, flags=self._pyrender.RenderFlags.FLAT)
        h, w = self.cfg.image_height, self.cfg.image_width
        if rgb.shape != (h, w, 3):
            raise RuntimeError(f"renderer returned {rgb.shape}, expected {(h, w, 3)}")
        return rgb, depth

    def gl_renderer(self) -> str:
        """GL vendor / renderer string of the context (llvmpipe or a GPU)."""
        from meshedup.render.gl import gl_renderer_string

        self.renderer._platform.make_current()
        return gl_renderer_string()

    def close(self) -> None:
        self.renderer.delete()


def add_noise(image: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Additive Gaussian sensor noise (std ``sigma`` grey levels), rounded, clipped to uint8."""
    if sigma <= 0:
        return image.copy()
    noisy = image.astype(np.float32) + rng.standard_normal(image.shape, dtype=np.float32) * np.float32(sigma)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def to_grey(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) uint8 luma (ITU-R BT.601, as OpenCV)."""
    import cv2

    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"to_grey expects (H, W, 3), got {rgb.shape}")
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def make_calib(cfg: SynthConfig, T_cam0_velo: np.ndarray) -> Calib:
    """KITTI calibration of the rig with the given (written) velodyne -> cam0 transform."""
    return Calib(P=projections(cfg), T_cam0_velo=T_cam0_velo)
