"""Render a whole sequence: virtual cam2 views through the camera and laser meshes, all scales.

:func:`render_sequence` reads the meshes and the sequence, and for every scale streams frames
into group ``s<scale>`` of a zarr store (``features`` (frame, channel, y, x) float32 with
channels :data:`~meshedup.core.channels.CHANNELS`, ``ids`` (frame, id_channel, y, x) int32
with channels :data:`~meshedup.core.channels.ID_CHANNELS`) and, optionally, one EXR per frame
(``<exr_dir>/s<scale>/NNNNNN.exr``). Writing into temporaries and publishing them is the caller's
job (``pipeline/render.py`` uses :func:`meshedup.core.store.atomic_dir`).

Per frame (:func:`render_frame`): triangle ids of both meshes from the backend, features from
the ids (:mod:`.triangles`), and ``rgb`` = image_2 resampled to the scale (area interpolation of
``value / 255``), the real image at every pixel (mesh channels are 0 where a mesh has none).
With ``render.workers > 1`` frames are rendered by a process pool (each worker with its own
backend) and written in order by this process, so the output does not depend on the count.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Optional, Sequence

import numpy as np

from meshedup.core import workers
from meshedup.core.config import Params, to_dict
from meshedup.core.errors import InputError
from meshedup.render.backends import Backend, open_backend
from meshedup.render.camera import Camera, pixel_rays, scale_intrinsics
from meshedup.core.channels import CHANNELS, ID_CHANNELS, unit_of
from meshedup.render.triangles import TriangleMesh, load_mesh, sha256, surface_features

log = logging.getLogger("meshedup")

MESH_KEYS = ("camera", "laser")
"""Names of the two meshes, in the order of :data:`ID_CHANNELS`."""

DIMS_IDS = ("frame", "id_channel", "y", "x")
"""Dimension names of the ``ids`` array (its channel axis differs in length from ``features``,
so it needs its own dimension name for ``xarray.open_zarr``)."""


def resample_rgb(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H0, W0, 3) uint8 image -> (3, height, width) float32 in 0..1 (area interpolation)."""
    import cv2

    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"colour image must be (H, W, 3), got {img.shape}")
    f = img.astype(np.float32) / np.float32(255.0)
    if (img.shape[1], img.shape[0]) != (width, height):
        f = cv2.resize(f, (width, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(f.transpose(2, 0, 1))


def render_frame(backend: Backend, meshes: Mapping[str, TriangleMesh], camera: Camera,
                 image: np.ndarray, A: float, rays: Optional[np.ndarray] = None,
                 depth_ranges: Optional[Mapping[str, tuple[float, float]]] = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """All channels of one view.

    Args:
        backend: holds ``meshes`` under the keys ``camera`` and ``laser``.
        meshes: the two :class:`TriangleMesh` es.
        camera: the view at its scale.
        image: (H0, W0, 3) uint8 real image_2 of this frame (any size; resampled to the view).
        A: inverse-depth scale.
        rays: optional cached :func:`pixel_rays` of ``camera``.
        depth_ranges: each mesh's (znear, zfar) in the backend, metres (None: unclipped).

    Returns:
        ``(features (C, H, W) float32 in CHANNELS order, ids (2, H, W) int32)``.
    """
    if rays is None:
        rays = pixel_rays(camera.K, camera.width, camera.height)
    ranges = dict(depth_ranges or {})
    cam_f, cam_ids = surface_features(meshes["camera"], backend.ids("camera", camera), camera, A,
                                      rays, full=True, depth_range=ranges.get("camera", (0.0, np.inf)))
    las_f, las_ids = surface_features(meshes["laser"], backend.ids("laser", camera), camera, A,
                                      rays, full=False, depth_range=ranges.get("laser", (0.0, np.inf)))
    rgb = resample_rgb(image, camera.width, camera.height)  # the real image: defined everywhere
    chans = dict(cam_f)
    chans.update({"rgb.R": rgb[0], "rgb.G": rgb[1], "rgb.B": rgb[2],
                  "laser_invdepth": las_f["invdepth"], "laser_valid": las_f["valid"]})
    feats = np.stack([chans[c] for c in CHANNELS]).astype(np.float32, copy=False)
    return feats, np.stack([cam_ids, las_ids])


# ----------------------------------------------------------------------------- sequence
@dataclass
class SequenceInputs:
    """What a render needs from the raw and fused stages (paths, so workers can reload them)."""

    raw_dir: Path
    camera_ply: Path
    laser_ply: Path
    poses: np.ndarray
    """(N, 4, 4) cam2 -> world."""
    K: np.ndarray
    """(3, 3) intrinsics of cam2 at full size."""
    baseline: float
    """cam2-cam3 stereo baseline, metres (the camera mesh's stereo)."""
    width: int
    height: int
    source: dict = field(default_factory=dict)
    """Provenance of the raw sequence (its meta.json)."""


def open_inputs(raw_dir: Path, fused_dir: Path) -> SequenceInputs:
    """Check and read the raw sequence (cam2 poses, K, image size) and locate the meshes.

    Raises:
        KittiFormatError / FileNotFoundError naming the file: missing meshes, pose count that
        does not match the images, unreadable calibration.
    """
    from meshedup.io.kitti import open_raw

    seq = open_raw(Path(raw_dir)).validate(cameras=(2,), velodyne=False)
    camera_ply, laser_ply = Path(fused_dir) / "camera.ply", Path(fused_dir) / "laser.ply"
    for p in (camera_ply, laser_ply):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: mesh not found (run the fuse stage first)")
    width, height = seq.image_size
    return SequenceInputs(raw_dir=Path(raw_dir), camera_ply=camera_ply, laser_ply=laser_ply,
                          poses=seq.poses_cam(2), K=seq.calib.K(2), baseline=seq.calib.baseline,
                          width=width, height=height,
                          source=dict(seq.meta))


def camera_znear(params: Params, focal: float, baseline: float) -> float:
    """The camera mesh's near clipping plane, metres (``render.camera_near``).

    ``none``: ``render.znear``. ``stereo_range``: the stereo's nearest measurable depth,
    ``focal * baseline / stereo.num_disparities`` (or ``stereo.min_depth`` if farther), less one
    ``fusion.voxel_length`` (a fused surface lies within a voxel of its samples), and never
    nearer than ``render.znear``. Nearer camera-mesh surfaces were not measured from this view.
    """
    r = params.render
    if r.camera_near == "none":
        return float(r.znear)
    if not (focal > 0 and baseline > 0):
        raise InputError(f"render.camera_near=stereo_range needs focal ({focal} px) and stereo "
                         f"baseline ({baseline} m) > 0")
    nearest = max(focal * baseline / params.stereo.num_disparities, float(params.stereo.min_depth))
    return max(float(r.znear), nearest - float(params.fusion.voxel_length))


def mesh_near_planes(inputs: SequenceInputs, params: Params) -> dict[str, float]:
    """Each mesh's near clipping plane for ``inputs``, metres: the camera mesh's
    :func:`camera_znear`, the laser mesh's ``render.znear``."""
    return {"camera": camera_znear(params, float(inputs.K[0, 0]), inputs.baseline),
            "laser": float(params.render.znear)}


class _FrameSource:
    """Renders (scale, frame) items of one sequence; one per process (worker or main)."""

    def __init__(self, inputs: SequenceInputs, params: Params,
                 exr_dir: Optional[Path]) -> None:
        from meshedup.io.kitti import open_raw

        r = params.render
        self.inputs, self.A, self.exr_dir = inputs, float(params.data.A), exr_dir
        near = mesh_near_planes(inputs, params)
        self.depth_ranges = {k: (z, float(r.zfar)) for k, z in near.items()}
        self.meshes = {"camera": load_mesh(inputs.camera_ply), "laser": load_mesh(inputs.laser_ply)}
        self.backend = open_backend(r.backend, self.meshes, near, r.zfar, r.platform)
        self.seq = open_raw(inputs.raw_dir)
        self._views: dict[float, tuple[np.ndarray, int, int, np.ndarray]] = {}
        self._image: tuple[int, np.ndarray] | None = None

    def image(self, i: int) -> np.ndarray:
        """image_2 of frame ``i`` (the last one is cached: all scales of a frame come together)."""
        if self._image is None or self._image[0] != i:
            image = self.seq.image(2, i)
            if (image.shape[1], image.shape[0]) != (self.inputs.width, self.inputs.height):
                raise InputError(f"{self.seq.image_path(2, i)}: size {image.shape[1]}x{image.shape[0]} "
                                 f"!= {self.inputs.width}x{self.inputs.height}")
            self._image = (i, image)
        return self._image[1]

    def view(self, scale: float) -> tuple[np.ndarray, int, int, np.ndarray]:
        if scale not in self._views:
            K, w, h = scale_intrinsics(self.inputs.K, self.inputs.width, self.inputs.height, scale)
            self._views[scale] = (K, w, h, pixel_rays(K, w, h))
        return self._views[scale]

    def __call__(self, item: tuple[float, int]) -> tuple[np.ndarray, np.ndarray, str]:
        scale, i = item
        K, w, h, rays = self.view(scale)
        camera = Camera(K, w, h, self.inputs.poses[i])
        feats, ids = render_frame(self.backend, self.meshes, camera, self.image(i), self.A, rays,
                                  self.depth_ranges)
        if self.exr_dir is not None:
            from meshedup.io.exr import frame_path, write_frame

            write_frame(frame_path(self.exr_dir, scale, i), feats, CHANNELS, K=K,
                        pose=self.inputs.poses[i], A=self.A, scale=scale, frame=i)
        return feats, ids, self.backend.renderer


def _pooled_source(inputs: SequenceInputs, params: Params, exr_dir: Optional[Path]) -> _FrameSource:
    """A pool worker's renderer (see :mod:`meshedup.core.workers`), its BLAS single-threaded for good
    (the reason is in :func:`_rendered`) and, unless ``LP_NUM_THREADS`` is set, Mesa's llvmpipe
    rasterising in the worker's own thread: the pool already keeps every core busy, and
    llvmpipe's own threads (one per core in every worker) would only add hand-offs. The ids do
    not depend on llvmpipe's thread count."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
    os.environ.setdefault("LP_NUM_THREADS", "0")   # read when the GL context is created
    return _FrameSource(inputs, params, exr_dir)


def _rendered(inputs: SequenceInputs, params: Params, exr_dir: Optional[Path],
              items: Sequence[tuple[float, int]]) -> Iterator[tuple[np.ndarray, np.ndarray, str]]:
    """Frames in ``items`` order, in this process or from a pool of ``render.workers``."""
    from threadpoolctl import threadpool_limits

    n_workers = max(1, int(params.render.workers))
    if n_workers == 1:
        # The hot matrix products are (N, 3) @ (3, 3): a multi-threaded BLAS only adds thread
        # hand-off (tens of ms per product on a busy 2-core machine).
        with threadpool_limits(limits=1, user_api="blas"):
            source = _FrameSource(inputs, params, exr_dir)
            try:
                for item in items:
                    yield source(item)
            finally:
                source.backend.close()
        return
    # spawned workers: fresh GL state each
    yield from workers.ordered_map(_pooled_source, (inputs, params, exr_dir), items, n_workers)


def render_sequence(inputs: SequenceInputs, params: Params, store: Path,
                    exr_dir: Optional[Path] = None,
                    on_frame: Optional[Callable[[float, int], None]] = None) -> dict[str, Any]:
    """Render every frame at every ``render.scales`` into ``store`` (and EXRs into ``exr_dir``).

    Args:
        inputs: from :func:`open_inputs`.
        params: the whole params (``render`` and ``data.A`` are used; all are recorded).
        store: path of the zarr store to create (normally a temporary to be published).
        exr_dir: folder for ``s<scale>/NNNNNN.exr`` files, or None to skip EXR.
        on_frame: called after each frame is written (progress, tests).

    Returns:
        Summary: frames, scales, seconds and frames/s per scale, backend, GL renderer.
    """
    from meshedup.core.progress import progress
    from meshedup.core.store import FrameWriter, create_group, scale_group

    r = params.render
    n = len(inputs.poses)
    if n == 0:
        raise InputError(f"{inputs.raw_dir}: no frames to render")
    if not r.scales:
        raise InputError("render.scales is empty")
    hashes = {"camera": sha256(inputs.camera_ply), "laser": sha256(inputs.laser_ply)}
    near = mesh_near_planes(inputs, params)
    common = {
        "A": float(params.data.A), "poses": np.asarray(inputs.poses), "backend": r.backend,
        "mesh_sha256": hashes, "meshes": {"camera": str(inputs.camera_ply), "laser": str(inputs.laser_ply)},
        "params": to_dict(params), "source": inputs.source, "channels": list(CHANNELS),
        "units": {c: unit_of(c) for c in CHANNELS}, "id_channels": list(ID_CHANNELS),
        "camera_convention": "OpenCV (x right, y down, z forward); pixel centres at integers",
        "pose_convention": "cam2 -> world 4x4, world = cam0 of the first frame",
        "near_planes": near,
    }
    root = create_group(store, common)
    if exr_dir is not None:
        Path(exr_dir).mkdir(parents=True, exist_ok=True)
    scales = [float(s) for s in r.scales]
    writers: dict[float, tuple[Any, Any]] = {}
    for scale in scales:
        K, w, h = scale_intrinsics(inputs.K, inputs.width, inputs.height, scale)
        g = create_group(store, {**common, "K": K, "scale": scale, "width": w, "height": h},
                         group=scale_group(scale))
        writers[scale] = (
            FrameWriter(g, "features", n, (len(CHANNELS), h, w), r.shard_frames,
                        {"channels": list(CHANNELS), "units": [unit_of(c) for c in CHANNELS]}),
            FrameWriter(g, "ids", n, (len(ID_CHANNELS), h, w), r.shard_frames,
                        {"channels": list(ID_CHANNELS), "units": "triangle index, -1 = none"},
                        dtype="int32", dims=DIMS_IDS, fill_value=-1),
        )
    # frame-major: each image is decoded once for all scales
    items = [(scale, i) for i in range(n) for scale in scales]
    seconds = {scale_group(s): 0.0 for s in scales}
    renderer = ""
    frames = _rendered(inputs, params, exr_dir, items)
    t_last = t_start = time.perf_counter()
    with _BackgroundWriter(writers) as out:
        try:
            for (scale, i), (feats, ids, renderer) in zip(items, progress(frames, desc="render", total=len(items))):
                out.put(scale, feats, ids)
                now = time.perf_counter()
                seconds[scale_group(scale)] += now - t_last
                t_last = now
                if on_frame is not None:
                    on_frame(scale, i)
        finally:
            close = getattr(frames, "close", None)
            if close is not None:
                close()
    total = time.perf_counter() - t_start
    for name, dt in seconds.items():
        log.info("%s: %d frames in %.1f s (%.1f frames/s, first frame's setup included)",
                 name, n, dt, n / dt)
    # the renderer (GPU, driver, LLVM and vector width) describes the machine: logged and
    # returned, never stored, so the cached store's bytes do not depend on the machine
    log.info("rendered with %s", renderer)
    return {"frames": n, "scales": scales, "seconds": seconds, "total_seconds": total,
            "fps": {k: n / v for k, v in seconds.items()}, "backend": r.backend,
            "gl_renderer": renderer, "near_planes": near}


class _BackgroundWriter:
    """Appends frames to the stores' writers in a thread, so compression (which releases the
    GIL) overlaps the rendering of the next frames. At most ``depth`` frames wait (memory stays
    flat); a writer error is re-raised in the caller; leaving the block closes every writer."""

    def __init__(self, writers: Mapping[float, tuple[Any, Any]], depth: int = 2) -> None:
        import queue
        import threading

        self._writers = writers
        self._queue: "queue.Queue[Optional[tuple[float, np.ndarray, np.ndarray]]]" = queue.Queue(depth)
        self._error: Optional[BaseException] = None
        self._thread = threading.Thread(target=self._run, name="store-writer", daemon=True)

    def __enter__(self) -> "_BackgroundWriter":
        self._thread.start()
        return self

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None:
                continue                    # drain after a failure
            scale, feats, ids = item
            try:
                fw, iw = self._writers[scale]
                fw.append(feats)
                iw.append(ids)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the caller
                self._error = exc

    def put(self, scale: float, feats: np.ndarray, ids: np.ndarray) -> None:
        if self._error is not None:
            raise self._error
        self._queue.put((scale, feats, ids))

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self._queue.put(None)
        self._thread.join()
        if exc_type is None:
            if self._error is not None:
                raise self._error
            for fw, iw in self._writers.values():
                fw.close()
                iw.close()
