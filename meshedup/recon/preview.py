"""One rendered PNG view of a fused mesh, so a person can see its errors (pyrender, headless).

The viewpoint is the cam2 pose at ``fusion.preview_frame`` of the sequence, moved
``preview_back`` metres backwards and ``preview_up`` metres up and pitched down by
``preview_pitch_deg``: an over-the-shoulder look along the street. Meshes with vertex colours
are drawn with them; others in grey; both lit by a light at the viewpoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from meshedup.core.config import FusionConfig
from meshedup.render.gl import CV_TO_GL, import_pyrender

GREY = 0.7
"""Albedo of meshes without vertex colours."""


def preview_pose(poses_cam2: np.ndarray, cfg: FusionConfig) -> np.ndarray:
    """Preview camera -> world (4x4, OpenCV axes) from cam2 poses (N, 4, 4)."""
    if poses_cam2.ndim != 3 or poses_cam2.shape[1:] != (4, 4) or len(poses_cam2) == 0:
        raise ValueError(f"poses must be (N, 4, 4), got {poses_cam2.shape}")
    i = int(round(cfg.preview_frame * (len(poses_cam2) - 1)))
    T = poses_cam2[min(max(i, 0), len(poses_cam2) - 1)].copy()
    a = np.radians(cfg.preview_pitch_deg)
    pitch = np.eye(4)  # rotate about camera x: forward tilts down (towards +y)
    pitch[1:3, 1:3] = [[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]
    shift = np.eye(4)
    shift[:3, 3] = [0.0, -cfg.preview_up, -cfg.preview_back]
    return T @ shift @ pitch


def render_mesh(mesh: Any, pose_cv: np.ndarray, cfg: FusionConfig, platform: str) -> np.ndarray:
    """RGB image (H, W, 3) uint8 of an open3d TriangleMesh seen from ``pose_cv`` (cam -> world),
    rendered on the PyOpenGL ``platform`` (``render.platform``: the one GL setting)."""
    import trimesh

    pr = import_pyrender(platform)
    v = np.asarray(mesh.vertices)
    f = np.asarray(mesh.triangles)
    if mesh.has_vertex_colors():
        col = np.asarray(mesh.vertex_colors)
    else:
        col = np.full_like(v, GREY)
    rgba = np.concatenate([np.clip(col * 255, 0, 255), np.full((len(v), 1), 255)], 1).astype(np.uint8)
    tm = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=rgba, process=False)
    scene = pr.Scene(ambient_light=[0.45, 0.45, 0.45], bg_color=[0.55, 0.7, 0.9, 1.0])
    scene.add(pr.Mesh.from_trimesh(tm, smooth=False))
    w, h, fl = cfg.preview_width, cfg.preview_height, cfg.preview_focal
    cam = pr.IntrinsicsCamera(fl, fl, w / 2.0, h / 2.0, znear=0.1, zfar=cfg.preview_zfar)
    pose_gl = pose_cv @ CV_TO_GL
    scene.add(cam, pose=pose_gl)
    scene.add(pr.DirectionalLight(color=np.ones(3), intensity=2.5), pose=pose_gl)
    r = pr.OffscreenRenderer(w, h)
    try:
        color, _ = r.render(scene)
    finally:
        r.delete()
    return np.ascontiguousarray(color[..., :3])


def write_preview(path: Path, mesh: Any, pose_cv: np.ndarray, cfg: FusionConfig, platform: str) -> None:
    """Render on ``platform`` (``render.platform``) and save a PNG."""
    from meshedup.io.kitti import write_image

    write_image(Path(path), render_mesh(mesh, pose_cv, cfg, platform))
