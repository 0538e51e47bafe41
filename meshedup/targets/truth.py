"""The true scene seen by the virtual cameras: inverse depth of ``truth.ply`` and moving cars.

The synthesize stage writes the true *static* scene (``data/raw/<seq>/truth.ply``, world frame =
cam0 of the first pose) and, in ``meta.json``, each moving car's size and per-frame car -> world
pose (``moving_cars``: ``{"size_lwh": [L, W, H], "poses_world": (N, 4, 4)}``). The cars are not
in ``truth.ply``. :func:`render_truth` ray-casts both at the virtual cam2 views of the render
stage (same poses, same intrinsics per ``render.scales``, same pixel-centre rays, same
``[znear, zfar]`` clipping as :mod:`meshedup.render.raycast_backend`) and writes, per scale
group ``s<scale>``:

- ``invdepth`` (frame, y, x) float32: ``A / d`` of the true static surface, ``d`` its camera z in
  metres; 0 where the truth has no surface with ``znear <= d <= zfar``.
- ``dynamic`` (frame, y, x) uint8: 1 where a moving car (its bounding box, see
  :func:`car_box`) is hit in front of the true static surface, or where the truth has no
  surface there. The truth lacks these pixels (the images, the lidar and so the meshes saw the
  car), so truth scoring must leave them out.

Real KITTI data has no ``truth.ply``: the store is then an empty root group with attributes
``available: false`` and a ``reason`` (not an error). Writing is atomic (nothing at the output
path on error).
"""

from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from meshedup.core import store
from meshedup.core.config import Params
from meshedup.core.errors import InputError
from meshedup.io.kitti import KittiFormatError, check_rigid, open_raw
from meshedup.render.camera import pixel_rays, scale_intrinsics
from meshedup.synth.scene import GAP

log = logging.getLogger("meshedup")

TRUTH_FILE = "truth.ply"
"""The synthesize stage's true static scene, in the raw sequence folder."""

TRUTH_ARRAYS = ("invdepth", "dynamic")
"""Arrays of each scale group of a truth store."""

BOX_MARGIN = 2 * GAP
"""Metres added on every side of a moving car's ``size_lwh`` box: the wheels stand ``GAP`` out of
the body's sides (``meshedup.synth.scene``), so twice that covers all of the car."""


# ----------------------------------------------------------------------------- inputs
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_truth_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and faces (F, 3) int64 of ``truth.ply``, as stored (no merging).

    Raises:
        StoreError naming the file: unreadable, empty (no triangles), non-finite vertices or
        face indices out of range.
    """
    import trimesh

    path = Path(path)
    try:
        mesh = trimesh.load(str(path), process=False, maintain_order=True, force="mesh")
    except Exception as exc:  # trimesh raises assorted types on malformed files
        raise store.StoreError(f"{path}: unreadable truth mesh ({type(exc).__name__}: {exc})") from exc
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise store.StoreError(f"{path}: empty truth mesh ({len(vertices)} vertices, 0 triangles)")
    if not np.isfinite(vertices).all():
        raise store.StoreError(f"{path}: truth mesh has NaN or infinite vertices")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise store.StoreError(f"{path}: truth mesh face indices out of range 0..{len(vertices) - 1}")
    return vertices, faces


def moving_cars(meta: dict, n_frames: int, meta_path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(size_lwh (3,), poses_world (n_frames, 4, 4))`` of each moving car in ``meta``.

    Raises:
        KittiFormatError naming ``meta_path``: not a list, a size that is not 3 positive
        numbers, a pose count other than ``n_frames``, a pose that is not rigid.
    """
    cars = meta.get("moving_cars", [])
    if not isinstance(cars, list):
        raise KittiFormatError(f"{meta_path}: 'moving_cars' must be a list, got {type(cars).__name__}")
    out = []
    for k, car in enumerate(cars):
        what = f"{meta_path}: moving_cars[{k}]"
        try:
            size = np.asarray(car["size_lwh"], dtype=np.float64)
            poses = np.asarray(car["poses_world"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise KittiFormatError(f"{what}: needs 'size_lwh' and 'poses_world' arrays ({exc})") from exc
        if size.shape != (3,) or not (np.isfinite(size).all() and (size > 0).all()):
            raise KittiFormatError(f"{what}: size_lwh must be 3 positive numbers, got {size.tolist()}")
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise KittiFormatError(f"{what}: poses_world must be (frames, 4, 4), got shape {poses.shape}")
        if len(poses) != n_frames:
            raise KittiFormatError(f"{what}: {len(poses)} poses_world but the sequence has {n_frames} frames")
        check_rigid(poses, what)
        out.append((size, poses))
    return out


def car_box(size_lwh: np.ndarray, T_world_car: np.ndarray,
            margin: float = BOX_MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """The box of a car in the world: (8, 3) vertices, (12, 3) faces (outward-facing).

    Car frame (``meshedup.synth.scene.car_parts``): x forward (length L), y left (width W),
    z up (height H), origin on the road below the car's centre; the box is
    ``[-L/2, L/2] x [-W/2, W/2] x [0, H]`` grown by ``margin`` on every side.
    """
    L, W, H = (float(s) for s in size_lwh)
    lo = np.array([-L / 2 - margin, -W / 2 - margin, -margin])
    hi = np.array([L / 2 + margin, W / 2 + margin, H + margin])
    corners = np.array([[hi[0] if i & 1 else lo[0], hi[1] if i & 2 else lo[1], hi[2] if i & 4 else lo[2]]
                        for i in range(8)])
    faces = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6],    # z- , z+
                      [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7],    # y- , y+
                      [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]],   # x- , x+
                     dtype=np.int64)
    T = np.asarray(T_world_car, dtype=np.float64)
    return corners @ T[:3, :3].T + T[:3, 3], faces


# ----------------------------------------------------------------------------- ray casting
class _Caster:
    """Camera-z depth of the first hit per pixel ray (raycast-backend convention)."""

    def __init__(self, origin: np.ndarray, znear: float, zfar: float) -> None:
        import open3d as o3d

        self.o3d, self.origin = o3d, np.asarray(origin, dtype=np.float64)
        self.znear, self.zfar = float(znear), float(zfar)
        self.renderer = f"open3d {o3d.__version__} RaycastingScene (CPU)"

    def scene(self, parts: list[tuple[np.ndarray, np.ndarray]]) -> Any:
        s = self.o3d.t.geometry.RaycastingScene()
        for v, f in parts:
            s.add_triangles(self.o3d.core.Tensor((v - self.origin).astype(np.float32)),
                            self.o3d.core.Tensor(f.astype(np.uint32)))
        return s

    def depth(self, scene: Any, rays_cam: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
        """(H, W) float64 camera z of the first hit in ``[znear, zfar]``, NaN where none.

        ``rays_cam``: (H, W, 3) pixel rays with camera z = 1, so the ray parameter of a ray
        started on the near plane is ``z - znear``.
        """
        H, W, _ = rays_cam.shape
        dirs = rays_cam.reshape(-1, 3) @ np.asarray(T_world_cam)[:3, :3].T
        origins = (np.asarray(T_world_cam)[:3, 3] - self.origin) + self.znear * dirs
        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        t = scene.cast_rays(self.o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
        z = self.znear + t
        return np.where(np.isfinite(z) & (z <= self.zfar), z, np.nan).reshape(H, W)


def truth_frame(caster: _Caster, truth_scene: Any, car_scene: Any | None, rays_cam: np.ndarray,
                T_world_cam: np.ndarray, A: float) -> tuple[np.ndarray, np.ndarray]:
    """``invdepth`` (H, W) float32 (A/m, 0 = no truth surface) and ``dynamic`` (H, W) uint8."""
    d = caster.depth(truth_scene, rays_cam, T_world_cam)
    has = np.isfinite(d)
    invdepth = np.zeros(d.shape, dtype=np.float32)
    invdepth[has] = (A / d[has]).astype(np.float32)
    if car_scene is None:
        return invdepth, np.zeros(d.shape, dtype=np.uint8)
    dc = caster.depth(car_scene, rays_cam, T_world_cam)
    car = np.isfinite(dc)
    dynamic = car & (~has | (dc < np.where(has, d, np.inf)))
    return invdepth, dynamic.astype(np.uint8)


# ----------------------------------------------------------------------------- the store
def render_truth(raw_dir: Path, out_store: Path, params: Params) -> dict[str, Any]:
    """Write the truth store ``out_store`` for raw sequence ``raw_dir`` (atomically).

    Args:
        raw_dir: output of the synthesize stage (``data/raw/<seq>``).
        out_store: zarr store to publish (``data/truth/<seq>.zarr``).
        params: ``data.A``, ``render.scales``, ``render.znear``, ``render.zfar`` are used.

    Returns:
        Summary: ``available``, and when available ``frames``, ``moving_cars``, ``seconds`` and
        per scale group ``surface`` (mean share of pixels with a truth surface) and ``dynamic``
        (mean share of dynamic pixels); when not, ``reason``.

    Raises:
        StoreError naming ``truth.ply`` (unreadable or empty); KittiFormatError naming the raw
        file at fault (meta.json's moving cars, poses, calibration, images).
    """
    raw_dir, out_store = Path(raw_dir), Path(out_store)
    r = params.render
    A, znear, zfar = float(params.data.A), float(r.znear), float(r.zfar)
    scales = [float(s) for s in r.scales]
    if not scales:
        raise InputError("render.scales is empty")
    if not 0 < znear < zfar:
        raise InputError(f"render.znear/zfar must satisfy 0 < znear < zfar, got {znear}, {zfar}")
    truth_ply = raw_dir / TRUTH_FILE
    seq = open_raw(raw_dir)
    if not truth_ply.exists():
        reason = (f"{truth_ply} does not exist: the raw sequence (source "
                  f"'{seq.meta.get('source', 'unknown')}') has no true scene; truth scoring is not "
                  "possible (real KITTI data has none)")
        with store.atomic_dir(out_store) as tmp:
            store.create_group(tmp, {"available": False, "reason": reason, "stage": "truth",
                                     "source": str(raw_dir)})
        log.info("%s", reason)
        return {"available": False, "reason": reason}

    t0 = time.perf_counter()
    seq.validate(cameras=(2,), velodyne=False)
    poses = seq.poses_cam(2)
    K, (width, height) = seq.calib.K(2), seq.image_size
    n = len(poses)
    vertices, faces = read_truth_mesh(truth_ply)
    cars = moving_cars(seq.meta, n, raw_dir / "meta.json")
    origin = np.round(0.5 * (vertices.min(axis=0) + vertices.max(axis=0)), 3)
    caster = _Caster(origin, znear, zfar)
    truth_scene = caster.scene([(vertices, faces)])
    common = {
        "A": A, "znear": znear, "zfar": zfar, "poses": poses,
        "camera_convention": "OpenCV (x right, y down, z forward); pixel centres at integers",
        "pose_convention": "cam2 -> world 4x4, world = cam0 of the first frame",
    }
    root_attrs = {
        **common, "available": True, "stage": "truth", "source": str(raw_dir),
        "truth_ply": str(truth_ply), "truth_sha256": _sha256(truth_ply),
        "arrays": list(TRUTH_ARRAYS), "scales": scales, "frames": n, "moving_cars": len(cars),
        "car_box": f"size_lwh box in the car frame (x forward, y left, z up, origin on the road "
                   f"below the centre), grown by {BOX_MARGIN} m on every side",
        "renderer": caster.renderer,
    }
    summary: dict[str, Any] = {"available": True, "frames": n, "moving_cars": len(cars), "scales": {}}
    with store.atomic_dir(out_store) as tmp:
        store.create_group(tmp, root_attrs)
        views = []
        for scale in scales:
            Ks, w, h = scale_intrinsics(K, width, height, scale)
            name = store.scale_group(scale)
            g = store.create_group(tmp, {**common, "K": Ks, "scale": scale, "width": w, "height": h,
                                         "units": {"invdepth": "A/m", "dynamic": "1"}}, group=name)
            wi = store.FrameWriter(g, "invdepth", n, (h, w), params.render.shard_frames, {
                "units": "A/m", "A": A,
                "description": f"A / d of the true static scene ({TRUTH_FILE}), d = camera z in "
                               f"metres; 0 = no truth surface within [{znear}, {zfar}] m"})
            wd = store.FrameWriter(g, "dynamic", n, (h, w), params.render.shard_frames, {
                "units": "1",
                "description": "1 where a moving car (meta.json moving_cars, bounding box) is "
                               "hit in front of the true static surface or where that has none: "
                               "the truth lacks these pixels; leave them out of truth scoring"},
                dtype="uint8")
            views.append((name, g, pixel_rays(Ks, w, h), wi, wd, [], []))
        for i in range(n):
            car_scene = caster.scene([car_box(size, P[i]) for size, P in cars]) if cars else None
            for _, _, rays, wi, wd, surf, dyn in views:
                inv, dynamic = truth_frame(caster, truth_scene, car_scene, rays, poses[i], A)
                wi.append(inv)
                wd.append(dynamic)
                surf.append(float((inv > 0).mean()))
                dyn.append(float(dynamic.mean()))
        for name, g, _, wi, wd, surf, dyn in views:
            wi.close()
            wd.close()
            g.attrs.update({"surface_fraction": surf, "dynamic_fraction": dyn})
            summary["scales"][name] = {"surface": float(np.mean(surf)), "dynamic": float(np.mean(dyn))}
    summary["seconds"] = time.perf_counter() - t0
    return summary
