"""TSDF fusion of the stereo depth maps (camera mesh) and the velodyne scans (laser mesh).

Both use open3d's legacy ``ScalableTSDFVolume`` (voxel ``fusion.voxel_length``, truncation
``fusion.camera_sdf_trunc`` for the camera, ``fusion.sdf_trunc`` for the laser) and marching
cubes. Transforms (world = cam0 of the first pose):

- camera: frame i's depth (metres along cam2's optical axis) and image_2 colour are integrated at
  ``T_world_cam2 = seq.poses_cam(2)[i]``; open3d wants world -> camera, so the extrinsic is
  ``inv(T_world_cam2)``.
- laser: scan i is in the velodyne frame; ``T_world_velo = T_world_cam0[i] @ Tr``. A pinhole
  volume cannot take a point cloud, so each scan is projected from the sensor origin into
  ``fusion.laser_views`` virtual pinhole depth images (see :func:`laser_views`), each integrated
  with extrinsic ``inv(T_world_velo @ T_velo_view)``. Their pixel size is chosen coarser than the
  lidar's angular step so nearly every pixel holds a return, and the volume is built with depth
  sampling stride ``fusion.laser_stride`` (1) so that sparse depth still allocates every block it
  touches (open3d's default stride of 4 skips most returns of a sparse image).

Defaults (params.yaml ``fusion``): 6 views of 60 degrees cover the full azimuth, from -24.9 to
+22.5 degrees elevation (KITTI's HDL-64E and the synthetic 128-ring sensor alike); pixels of
0.18 x 0.35 degrees at the view centre match the azimuth step (360/2048) and the synthetic
sensor's ring spacing (45/127; HDL-64E 26.9/63 = 0.43), so a pixel holds about one return
(coarser pixels fill more pixels but bias grazing surfaces such as the road, since one
return's depth then stands for a long footprint).
Each return goes to exactly one view (by azimuth sector); the nearest return wins a pixel.

Known TSDF behaviour worth knowing when reading the meshes: with truncation ``sdf_trunc`` the
projective TSDF bulges convex edges outwards by up to about the truncation (voxels just beyond
an edge lie behind the other face for cameras that see that face), and marching cubes chamfers
edges by up to a voxel; faces themselves are exact to a fraction of a voxel (tests/test_fusion).
Behind a surface a voxel is updated only within the truncation along the ray, so a surface seen
at a grazing angle θ (the road) gets a band ``trunc * sin θ`` thick: below a voxel, no zero
crossing, a hole. Hence the camera's own ``camera_sdf_trunc`` (README, "Camera-mesh completeness").
For the same reason a surface fused once and then vacated (a car that drove on) is not carved by
the views that later look through it; ``fusion.carve_views`` > 0 removes it after marching cubes
(meshedup.recon.carving, against the same depth images).

Every function that can be handed bad data raises :class:`FusionError` naming the input.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Optional

import numpy as np

from meshedup.core.config import FusionConfig, Params, to_dict
from meshedup.core.errors import InputError
from meshedup.io.kitti import KittiSequence
from meshedup.core.progress import progress
from meshedup.core.store import StoreError, open_group, read_frames


class FusionError(InputError):
    """Input that cannot be fused into a mesh (no valid depth, no triangles, wrong shapes)."""


def _o3d() -> Any:
    import open3d as o3d

    return o3d


# ----------------------------------------------------------------------------- transforms
def extrinsic(T_world_cam: np.ndarray) -> np.ndarray:
    """open3d extrinsic (world -> camera, 4x4) of a camera -> world pose (4x4)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"pose must be 4x4, got {T.shape}")
    return np.linalg.inv(T)


def intrinsic(K: np.ndarray, width: int, height: int) -> Any:
    """open3d PinholeCameraIntrinsic of a 3x3 ``K`` for (width, height) images."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got {K.shape}")
    return _o3d().camera.PinholeCameraIntrinsic(int(width), int(height), K[0, 0], K[1, 1],
                                                K[0, 2], K[1, 2])


@dataclass(frozen=True)
class LaserView:
    """A virtual pinhole camera at the velodyne origin: ``K`` 3x3, size, view -> velodyne 4x4."""

    K: np.ndarray
    width: int
    height: int
    T_velo_view: np.ndarray


def laser_views(cfg: FusionConfig) -> list[LaserView]:
    """The virtual views that tile the lidar's azimuth (all from the sensor origin).

    View k looks horizontally at yaw ``(k - (n-1)/2) * fov`` about the velodyne z axis (x forward,
    y left, z up), camera x right, y down. Focal lengths come from the pixel size at the view
    centre (``fx = 1 / tan(laser_pixel_deg_x)``); the height covers the lidar's elevation range
    [``laser_fov_down_deg``, ``laser_fov_up_deg``] out to the view edges.
    """
    n, fov = cfg.laser_views, np.radians(cfg.laser_view_fov_deg)
    if n < 1 or not 0 < cfg.laser_view_fov_deg < 180:
        raise FusionError(f"fusion.laser_views must be >= 1 and laser_view_fov_deg in (0, 180), "
                          f"got {n}, {cfg.laser_view_fov_deg}")
    if cfg.laser_pixel_deg_x <= 0 or cfg.laser_pixel_deg_y <= 0:
        raise FusionError("fusion.laser_pixel_deg_x/_y must be > 0")
    if not cfg.laser_fov_down_deg < cfg.laser_fov_up_deg:
        raise FusionError("fusion.laser_fov_down_deg must be below laser_fov_up_deg")
    fx = 1.0 / np.tan(np.radians(cfg.laser_pixel_deg_x))
    fy = 1.0 / np.tan(np.radians(cfg.laser_pixel_deg_y))
    half = np.tan(fov / 2)
    width = int(np.ceil(2 * fx * half))
    edge = np.cos(fov / 2)  # rings bend away from the horizon towards the view edge
    top = fy * np.tan(np.radians(cfg.laser_fov_up_deg)) / edge
    bottom = fy * np.tan(np.radians(cfg.laser_fov_down_deg)) / edge
    cy = float(np.ceil(max(top, 0.0)) + 1)
    height = int(cy + np.ceil(max(-bottom, 0.0)) + 1)
    K = np.array([[fx, 0, width / 2.0], [0, fy, cy], [0, 0, 1.0]])
    views = []
    for k in range(n):
        yaw = (k - (n - 1) / 2.0) * fov
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        # Columns: view axes (x right, y down, z forward) in velodyne coordinates.
        T[:3, 0] = [s, -c, 0.0]
        T[:3, 1] = [0.0, 0.0, -1.0]
        T[:3, 2] = [c, s, 0.0]
        views.append(LaserView(K=K, width=width, height=height, T_velo_view=T))
    return views


def _zbuffer(u: np.ndarray, v: np.ndarray, z: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) float32: the smallest ``z`` per pixel (u, v integer columns/rows), 0 = none."""
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    depth = np.full(height * width, np.inf, np.float32)
    np.minimum.at(depth, v[inside] * width + u[inside], z[inside])
    depth[np.isinf(depth)] = 0.0
    return depth.reshape(height, width)


def _view_points(view: LaserView, pts: np.ndarray) -> np.ndarray:
    """(H, W) depth image of velodyne points (N, 3) float32 already chosen for ``view``."""
    R = view.T_velo_view[:3, :3].astype(np.float32)
    t = view.T_velo_view[:3, 3].astype(np.float32)
    p = (pts - t) @ R  # velodyne -> view: R^T (p - t)
    front = p[:, 2] > 1e-6
    p = np.compress(front, p, axis=0)  # row selection; np.compress is ~5x faster than p[front]
    z = p[:, 2]
    K = view.K
    u = np.floor(np.float32(K[0, 0]) * p[:, 0] / z + np.float32(K[0, 2])).astype(np.int64)
    v = np.floor(np.float32(K[1, 1]) * p[:, 1] / z + np.float32(K[1, 2])).astype(np.int64)
    return _zbuffer(u, v, z, view.width, view.height)


def _in_range(points: np.ndarray, min_depth: float, max_depth: float) -> np.ndarray:
    """(M, 3) float32 of the points (N, 3+) with range in [min_depth, max_depth] (NaN dropped)."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"laser points must be (N, 3+), got {pts.shape}")
    pts = pts.astype(np.float32, copy=False)
    xyz = pts[:, :3]
    r2 = np.einsum("ij,ij->i", xyz, xyz)
    # select rows first, then copy the three coordinates of the kept ones (np.compress is
    # several times faster than boolean row indexing)
    kept = np.compress((r2 >= min_depth ** 2) & (r2 <= max_depth ** 2), pts, axis=0)
    return np.ascontiguousarray(kept[:, :3])


def project_points(points: np.ndarray, view: LaserView, min_depth: float,
                   max_depth: float) -> np.ndarray:
    """Z-buffer (nearest return per pixel) of velodyne points (N, 3) into ``view``: (H, W) float32
    depth in metres along the view's axis, 0 = no return. Points closer than ``min_depth`` or
    farther than ``max_depth`` (range, metres) are dropped."""
    return _view_points(view, _in_range(points, min_depth, max_depth))


def scan_depth_images(points: np.ndarray, views: list[LaserView], cfg: FusionConfig) -> list[np.ndarray]:
    """One scan (N, 3+) velodyne points -> a depth image per view (list of (H, W) float32, metres).

    Each return goes to the view whose azimuth sector (yaw +- fov/2) holds it, so no return is
    integrated twice.
    """
    pts = _in_range(points, cfg.laser_min_depth, cfg.laser_depth_max)
    n, fov = len(views), np.radians(cfg.laser_view_fov_deg)
    az = np.arctan2(pts[:, 1], pts[:, 0])
    k = np.floor(az / fov + n / 2.0).astype(np.int64)
    if n * fov >= 2 * np.pi - 1e-9:
        k %= n
    # numpy's stable sort of int16 keys is a radix sort; sector indices fit unless the views are
    # very narrow (|k| ~ pi / fov)
    fits = k.size == 0 or np.abs(k).max() < 2 ** 15
    order = np.argsort(k.astype(np.int16) if fits else k, kind="stable")
    bounds = np.searchsorted(k[order], np.arange(n + 1))
    return [_view_points(view, np.take(pts, order[bounds[j]:bounds[j + 1]], axis=0))
            for j, view in enumerate(views)]


# ----------------------------------------------------------------------------- volumes
def new_volume(cfg: FusionConfig, color: bool, stride: int, sdf_trunc: float | None = None) -> Any:
    """An empty ScalableTSDFVolume (RGB8 colour or none) with depth sampling ``stride`` and
    truncation ``sdf_trunc`` (None: ``fusion.sdf_trunc``, the laser's)."""
    o3d = _o3d()
    trunc = cfg.sdf_trunc if sdf_trunc is None else sdf_trunc
    if cfg.voxel_length <= 0 or trunc <= 0 or stride < 1:
        raise FusionError("fusion.voxel_length, sdf_trunc, camera_sdf_trunc must be > 0 and "
                          "strides >= 1")
    ct = o3d.pipelines.integration.TSDFVolumeColorType
    return o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=cfg.voxel_length, sdf_trunc=trunc,
        color_type=ct.RGB8 if color else ct.NoColor,
        volume_unit_resolution=cfg.volume_unit_resolution, depth_sampling_stride=stride)


def rgbd(depth: np.ndarray, color: np.ndarray | None, depth_max: float) -> Any:
    """open3d RGBDImage of depth (H, W) metres (0 = invalid) and colour (H, W, 3) uint8 or None."""
    o3d = _o3d()
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    if color is None:
        color = np.zeros((*depth.shape, 3), np.uint8)
    color = np.asarray(color)
    if color.ndim == 2:
        color = np.repeat(color[..., None], 3, axis=2)
    if color.shape[:2] != depth.shape:
        raise FusionError(f"colour {color.shape} and depth {depth.shape} sizes differ")
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(color[..., :3], dtype=np.uint8)),
        o3d.geometry.Image(depth), depth_scale=1.0, depth_trunc=float(depth_max),
        convert_rgb_to_intensity=False)


@dataclass
class Integration:
    """One ``volume.integrate`` call's arguments (kept so a bare loop can replay them)."""

    rgbd: Any
    intrinsic: Any
    extrinsic: np.ndarray
    valid: int
    """Depth pixels inside (0, depth_max]."""


@dataclass
class VolumeStats:
    """What went into a volume and how long it took (seconds)."""

    frames: int = 0
    frames_integrated: int = 0
    images: int = 0
    valid_pixels: int = 0
    seconds_prepare: float = 0.0
    seconds_integrate: float = 0.0
    seconds_extract: float = 0.0
    seconds_carve: float = 0.0
    carved: int = 0
    """Vertices removed by free-space carving (meshedup.recon.carving)."""
    skipped: list[int] = field(default_factory=list)

    def report(self) -> dict[str, Any]:
        """What went in: a pure function of the inputs (report.json, a cached output)."""
        return {"frames": self.frames, "frames_integrated": self.frames_integrated,
                "frames_skipped": self.skipped, "depth_images": self.images,
                "valid_pixels": self.valid_pixels, "vertices_carved": self.carved}

    def timing(self) -> dict[str, float]:
        """How long it took (the stage's separate, uncached timing file)."""
        n = max(self.frames_integrated, 1)
        return {"seconds_per_frame": (self.seconds_prepare + self.seconds_integrate) / n,
                "seconds_integrate_per_frame": self.seconds_integrate / n,
                "seconds_extract": self.seconds_extract, "seconds_carve": self.seconds_carve}


# ----------------------------------------------------------------------------- inputs per frame
def open_depth(stereo_path: Path, n_frames: int, size: tuple[int, int]) -> Any:
    """The stereo store's ``depth`` array, checked to be (n_frames, H, W) for size (W, H)."""
    g = open_group(stereo_path)
    if "depth" not in g.array_keys():
        raise StoreError(f"{stereo_path}: no array 'depth' (has {sorted(g.array_keys())})")
    arr = g["depth"]
    w, h = size
    if tuple(arr.shape) != (n_frames, h, w):
        raise StoreError(f"{stereo_path}/depth: shape {tuple(arr.shape)} does not match the raw "
                         f"sequence ({n_frames} frames of {w}x{h})")
    return arr


def camera_inputs(seq: KittiSequence, depth: Any, depth_path: Path | str,
                  cfg: FusionConfig) -> Iterator[tuple[int, Integration]]:
    """Per frame: the stereo depth (metres, (H, W)) + image_2 colour at the cam2 pose."""
    poses = seq.poses_cam(2)
    w, h = seq.image_size
    intr = intrinsic(seq.calib.K(2), w, h)
    for i in range(len(seq)):
        d = read_frames(depth, i, depth_path)
        if not np.all(np.isfinite(d)):
            raise FusionError(f"{depth_path}/depth: frame {i} has NaN or infinite depth")
        valid = int(np.count_nonzero((d > 0) & (d <= cfg.depth_max)))
        yield i, Integration(rgbd(d, seq.image(2, i), cfg.depth_max), intr, extrinsic(poses[i]), valid)


def laser_inputs(seq: KittiSequence, cfg: FusionConfig) -> Iterator[tuple[int, list[Integration]]]:
    """Per frame: the scan's virtual depth images (see :func:`laser_views`) at the velodyne pose."""
    views = laser_views(cfg)
    intr = [intrinsic(v.K, v.width, v.height) for v in views]
    poses = seq.poses_velo()
    for i in range(len(seq)):
        pts = seq.velodyne(i)
        if not np.all(np.isfinite(pts[:, :3])):
            raise FusionError(f"{seq.velodyne_path(i)}: NaN or infinite points")
        out = []
        for view, K, d in zip(views, intr, scan_depth_images(pts, views, cfg)):
            valid = int(np.count_nonzero(d))
            if valid:
                out.append(Integration(rgbd(d, None, cfg.laser_depth_max), K,
                                       extrinsic(poses[i] @ view.T_velo_view), valid))
        yield i, out


def prefetch(items: Iterable[Any], depth: int) -> Iterator[Any]:
    """Yield ``items`` in order while a background thread prepares up to ``depth`` ahead (PNG and
    zarr decoding and numpy release the GIL, so preparing frame i+1 overlaps integrating frame i).
    An exception in the producer is re-raised here; ``depth`` 0 iterates in this thread."""
    if depth <= 0:
        yield from items
        return
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(entry: tuple[Any, Optional[BaseException]]) -> bool:
        """Queue ``entry`` unless the consumer has left (then False)."""
        while not stop.is_set():
            try:
                q.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for x in items:
                if not put((x, None)):
                    return
            put((done, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            put((done, exc))

    worker = threading.Thread(target=produce, name="fusion-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            x, exc = q.get()
            if exc is not None:
                raise exc
            if x is done:
                return
            yield x
    finally:
        stop.set()
        worker.join(timeout=5)


def integrate_all(volume: Any, frames: Iterable[tuple[int, Integration | list[Integration]]],
                  stats: VolumeStats, desc: str, ahead: int = 0) -> VolumeStats:
    """Integrate every frame's image(s) into ``volume`` in order (frames prepared ``ahead`` in a
    background thread, see :func:`prefetch`); frames with no valid depth are skipped."""
    it = iter(prefetch(frames, ahead))
    bar = progress(desc=desc, total=stats.frames)
    while True:
        t0 = time.perf_counter()
        try:
            i, item = next(it)
        except StopIteration:
            break
        t1 = time.perf_counter()
        items = item if isinstance(item, list) else [item]
        items = [x for x in items if x.valid > 0]
        for x in items:
            volume.integrate(x.rgbd, x.intrinsic, x.extrinsic)
        t2 = time.perf_counter()
        stats.seconds_prepare += t1 - t0
        stats.seconds_integrate += t2 - t1
        if items:
            stats.frames_integrated += 1
            stats.images += len(items)
            stats.valid_pixels += sum(x.valid for x in items)
        else:
            stats.skipped.append(i)
        bar.update(1)
    bar.close()
    return stats


def extract_mesh(volume: Any, what: str, stats: VolumeStats) -> Any:
    """Marching cubes; FusionError if nothing was integrated or the mesh has no triangles."""
    if stats.frames_integrated == 0:
        raise FusionError(f"{what}: no frame has valid depth within the integration range "
                          f"(all {stats.frames} frames empty, all-invalid or out of range)")
    t0 = time.perf_counter()
    mesh = volume.extract_triangle_mesh()
    stats.seconds_extract = time.perf_counter() - t0
    if len(mesh.triangles) == 0:
        raise FusionError(f"{what}: the TSDF volume yields no triangles "
                          f"({stats.frames_integrated} frames integrated)")
    mesh.compute_vertex_normals()
    return mesh


def fuse_camera(seq: KittiSequence, stereo_path: Path, cfg: FusionConfig) -> tuple[Any, VolumeStats]:
    """The camera mesh (vertex colours) from the stereo store at ``stereo_path``."""
    depth = open_depth(stereo_path, len(seq), seq.image_size)
    volume = new_volume(cfg, color=True, stride=cfg.camera_stride, sdf_trunc=cfg.camera_sdf_trunc)
    stats = integrate_all(volume, camera_inputs(seq, depth, stereo_path, cfg),
                          VolumeStats(frames=len(seq)), f"fuse camera {seq.seq}", cfg.prefetch)
    what = f"camera volume from {stereo_path}"
    mesh = extract_mesh(volume, what, stats)
    return carve_mesh(mesh, lambda: (x for _, x in camera_inputs(seq, depth, stereo_path, cfg)),
                      cfg.camera_sdf_trunc, cfg, stats, what), stats


def fuse_laser(seq: KittiSequence, cfg: FusionConfig) -> tuple[Any, VolumeStats]:
    """The laser mesh from the velodyne scans."""
    volume = new_volume(cfg, color=False, stride=cfg.laser_stride)
    stats = integrate_all(volume, laser_inputs(seq, cfg), VolumeStats(frames=len(seq)),
                          f"fuse laser {seq.seq}", cfg.prefetch)
    what = f"laser volume from {seq.seq_dir / 'velodyne'}"
    mesh = extract_mesh(volume, what, stats)
    return carve_mesh(mesh, lambda: (x for _, xs in laser_inputs(seq, cfg) for x in xs),
                      cfg.sdf_trunc, cfg, stats, what), stats


def carve_mesh(mesh: Any, integrations: Callable[[], Iterable[Integration]], trunc: float,
               cfg: FusionConfig, stats: VolumeStats, what: str) -> Any:
    """Free-space carving (meshedup.recon.carving) of ``mesh`` against the depth images it was
    fused from (``integrations()`` replays them), when ``fusion.carve_views`` > 0; FusionError if
    no triangle is left."""
    if cfg.carve_views <= 0:
        return mesh
    from meshedup.recon.carving import View, carve

    t0 = time.perf_counter()
    views = (View(np.asarray(x.rgbd.depth), np.asarray(x.intrinsic.intrinsic_matrix), x.extrinsic)
             for x in integrations() if x.valid > 0)
    mesh, stats.carved = carve(mesh, views, trunc, cfg.carve_views, cfg.carve_ratio)
    stats.seconds_carve = time.perf_counter() - t0
    if len(mesh.triangles) == 0:
        raise FusionError(f"{what}: free-space carving removed every triangle "
                          f"(fusion.carve_views={cfg.carve_views}, carve_ratio={cfg.carve_ratio})")
    return mesh


def mesh_summary(mesh: Any) -> dict[str, Any]:
    """Vertices, triangles and axis-aligned bounds (metres, world frame) of an open3d mesh."""
    v = np.asarray(mesh.vertices)
    return {"vertices": int(len(v)), "triangles": int(len(mesh.triangles)),
            "bounds": [v.min(axis=0).tolist(), v.max(axis=0).tolist()],
            "has_colors": bool(mesh.has_vertex_colors())}


def write_mesh(path: Path, mesh: Any) -> None:
    """Binary PLY (vertex colours when present, normals)."""
    ok = _o3d().io.write_triangle_mesh(str(path), mesh, write_ascii=False, compressed=False,
                                       write_vertex_normals=True, write_vertex_colors=True,
                                       print_progress=False)
    if not ok:
        raise FusionError(f"{path}: open3d could not write the mesh")


# ----------------------------------------------------------------------------- the stage
def run(raw_dir: Path, stereo_path: Path, out: Path, params: Params) -> tuple[dict[str, Any], dict[str, Any]]:
    """Fuse both volumes of ``raw_dir`` and write camera.ply, laser.ply, the previews and
    report.json into ``out`` (a temporary directory; the caller publishes it atomically).

    On synthetic data (``raw_dir/truth.ply``) the report has a ``quality`` section (see
    meshedup.recon.quality): accuracy/completeness of both meshes and the stereo depth's errors.
    Returns ``(report, timing)``: the report is a pure function of inputs and params (the same
    bytes on every run); wall-clock times are returned apart, for an uncached file.
    """
    from meshedup.io.kitti import open_raw
    from meshedup.recon.preview import preview_pose, write_preview
    from meshedup.core.store import write_json

    cfg = params.fusion
    raw_dir, stereo_path, out = Path(raw_dir), Path(stereo_path), Path(out)
    seq = open_raw(raw_dir).validate(cameras=(2,), velodyne=True)
    camera, cam_stats = fuse_camera(seq, stereo_path, cfg)
    laser, las_stats = fuse_laser(seq, cfg)
    write_mesh(out / "camera.ply", camera)
    write_mesh(out / "laser.ply", laser)
    pose = preview_pose(seq.poses_cam(2), cfg)
    write_preview(out / "camera.png", camera, pose, cfg, params.render.platform)
    write_preview(out / "laser.png", laser, pose, cfg, params.render.platform)
    tq = time.perf_counter()
    quality = truth_quality(raw_dir, seq, stereo_path, camera, laser, params)
    quality_seconds = time.perf_counter() - tq
    report: dict[str, Any] = {
        "sequence": seq.seq, "source": seq.meta, "params": to_dict(params)["fusion"],
        "camera": {**mesh_summary(camera), **cam_stats.report()},
        "laser": {**mesh_summary(laser), **las_stats.report()},
        "laser_view": _view_summary(laser_views(cfg), cfg),
        "quality": quality,
    }
    write_json(out / "report.json", report)
    timing = {"camera": cam_stats.timing(), "laser": las_stats.timing(), "quality_seconds": quality_seconds}
    return report, timing


def _view_summary(views: list[LaserView], cfg: FusionConfig) -> dict[str, Any]:
    v = views[0]
    return {"count": len(views), "fov_deg": cfg.laser_view_fov_deg, "width": v.width,
            "height": v.height, "K": v.K}


def truth_quality(raw_dir: Path, seq: KittiSequence, stereo_path: Path, camera: Any, laser: Any,
                  params: Params) -> dict[str, Any]:
    """The ``quality`` section of report.json, or a note when there is no truth (real KITTI)."""
    from meshedup.recon import quality as q

    truth_path = Path(raw_dir) / "truth.ply"
    if not truth_path.is_file():
        return {"skipped": "no truth.ply in the raw folder (real data has no true mesh)"}
    cfg = params.fusion
    truth = q.scene_of(q.load_truth(truth_path))
    w, h = seq.image_size
    cams = q.CameraGeometry(K=seq.calib.K(2), width=w, height=h, poses=seq.poses_cam(2))
    stride = cfg.quality_pixel_stride
    true = q.true_depths(truth, cams, stride)
    visible = q.visible_truth(true, cams, params.stereo.min_depth, cfg.depth_max, stride,
                              cfg.quality_sample_voxel)
    depth = open_depth(stereo_path, len(seq), seq.image_size)
    stereo = q.stereo_quality((read_frames(depth, i, stereo_path) for i in range(len(seq))),
                              true, params.stereo.min_depth, params.stereo.max_depth, stride,
                              cfg.ratio_threshold)
    seen = q.in_sensor_fov(visible, seq.poses_velo(), cfg.laser_fov_down_deg, cfg.laser_fov_up_deg,
                           cfg.laser_min_depth, cfg.laser_depth_max)
    return {
        "truth": str(truth_path),
        "visible_range": [params.stereo.min_depth, cfg.depth_max],
        "camera": q.mesh_quality(camera, truth, visible, cfg.completeness_tol, seen),
        "laser": q.mesh_quality(laser, truth, visible, cfg.completeness_tol, seen),
        "stereo": stereo,
    }
