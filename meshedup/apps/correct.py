"""Correct a user's own camera reconstruction with a trained model (``meshedup correct``).

Inputs: a ``model.pt`` (:mod:`meshedup.learn.predict`), a triangle mesh (PLY), a KITTI odometry
``calib.txt`` (P0..P3, Tr), a KITTI poses file (one cam0 -> world row per frame) and the folder
of the cam2 colour images ``NNNNNN.png`` (one per pose, numbered from 0). No laser, no truth.

Per frame, at ``scale`` (default: the model's training scale): the mesh's features are rendered
at the cam2 view (backend and depth range from ``render`` in params, inverse-depth scale A from
the model), the network predicts Δ*, and the corrected inverse depth is
``metrics.correct(invdepth, Δ*, A / render.zfar)``, 0 where clamped (no surface), as in the
evaluate stage's ``pred.zarr``. The corrected images are integrated into a TSDF at the same
views with the re-fusion of :mod:`meshedup.eval.remesh` (camera-mesh settings of ``fusion``, hole
fills kept within ``remesh.fill_max_px`` pixels of a camera-surface pixel).

Outputs, published atomically under ``out`` (nothing is left behind on an error):

- ``pred.zarr``: group ``s<scale>`` (attributes ``K``, ``width``, ``height``, ``poses`` cam2 ->
  world, ``scale``, ``A``) with ``(frame, y, x)`` float32 arrays ``delta`` (Δ*, the raw output
  on every pixel), ``invdepth`` (corrected, A/m, 0 = no surface) and ``camera_invdepth`` (the
  mesh's own rendered inverse depth, 0 = no surface);
- ``exr/s<scale>/NNNNNN.exr``: the same three channels per frame (header K, pose, A, scale, frame);
- ``corrected.ply``: the re-fused corrected mesh;
- ``correct.json``: inputs, frame count, the normalisation check and the fusion's statistics.

**Normalisation check.** For every input channel of the model (the prior's derived channels
aside) the mean over the camera-surface pixels of all frames is compared with the training
normalisation stored in the model (mean, std over the training sequences' camera-surface
pixels): ``z = (mean - train mean) / train std``. Channels with ``|z|`` above ``warn_sigma``
are reported as a warning (a mesh in other units, a wrong calibration or camera, another kind
of scene): the network's output there is an extrapolation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

import numpy as np

from meshedup.core.config import Params, to_dict
from meshedup.core.errors import InputError

OUT_CHANNELS = ("invdepth", "delta", "camera_invdepth")
"""Arrays of ``pred.zarr`` and channels of the EXR files, in this order."""
DESCRIPTIONS = {
    "invdepth": "corrected inverse depth A/d_c - Δ*, A/m; 0 where <= far_invdepth (no surface)",
    "delta": "predicted inverse-depth error Δ*, A/m (raw network output on every pixel)",
    "camera_invdepth": "inverse depth of the input mesh, A/m; 0 = no surface",
}
WARN_SIGMA = 4.0
"""Default of ``--warn-sigma``: warn when a channel's mean lies this many training standard
deviations from the training mean."""


class CorrectError(InputError):
    """Inputs of ``meshedup correct`` that are missing or do not fit together."""


@dataclass
class Inputs:
    """Checked inputs: cam2 -> world ``poses`` (N, 4, 4), full-size cam2 ``K``, image size."""

    model: Path
    mesh: Path
    calib: Path
    poses_file: Path
    images: Path
    poses: np.ndarray
    K: np.ndarray
    width: int
    height: int

    def image_path(self, i: int) -> Path:
        from meshedup.io.kitti import frame_name

        return self.images / frame_name(i, "png")


def open_inputs(model: Path, mesh: Path, calib: Path, poses: Path, images: Path) -> Inputs:
    """Check the files exist and agree (poses = images, numbered 0..N-1, one size); errors name
    the file. The model and mesh are read by :func:`run`."""
    from meshedup.io.kitti import frame_name, image_size, read_calib, read_poses

    model, mesh, calib, poses, images = map(Path, (model, mesh, calib, poses, images))
    if not model.is_file():
        raise CorrectError(f"{model}: model file not found")
    if not mesh.is_file():
        raise CorrectError(f"{mesh}: mesh file not found")
    cal = read_calib(calib)            # KittiFormatError naming the file and the missing key
    T_w_cam0 = read_poses(poses)
    if not images.is_dir():
        raise CorrectError(f"{images}: image folder not found")
    pngs = sorted(p.name for p in images.glob("*.png"))
    if len(pngs) != len(T_w_cam0):
        raise CorrectError(f"{images}: {len(pngs)} images but {len(T_w_cam0)} poses in {poses}")
    expected = [frame_name(i, "png") for i in range(len(T_w_cam0))]
    if pngs != expected:
        odd = sorted(set(pngs) - set(expected))[:3]
        raise CorrectError(f"{images}: images must be named {expected[0]}..{expected[-1]} "
                           f"(one per pose of {poses}); found {odd}")
    width, height = image_size(images / expected[0])
    return Inputs(model=model, mesh=mesh, calib=calib, poses_file=poses, images=images,
                  poses=T_w_cam0 @ np.linalg.inv(cal.T_cam_cam0(2)), K=cal.K(2),
                  width=width, height=height)


def camera_features(backend: Any, mesh: Any, camera: Any, image: np.ndarray, A: float,
                    rays: np.ndarray, depth_range: tuple[float, float]) -> np.ndarray:
    """(C, H, W) float32 in :data:`~meshedup.core.channels.CHANNELS` order for one view of
    the camera mesh alone: the laser channels are those of "no laser surface" (0)."""
    from meshedup.core.channels import CHANNELS
    from meshedup.render.sequence import resample_rgb
    from meshedup.render.triangles import surface_features

    cam_f, _ = surface_features(mesh, backend.ids("camera", camera), camera, A, rays, full=True,
                                depth_range=depth_range)
    rgb = resample_rgb(image, camera.width, camera.height)
    none = np.zeros((camera.height, camera.width), np.float32)
    chans = {**cam_f, "rgb.R": rgb[0], "rgb.G": rgb[1], "rgb.B": rgb[2],
             "laser_invdepth": none, "laser_valid": none}
    return np.stack([chans[c] for c in CHANNELS]).astype(np.float32, copy=False)


class NormCheck:
    """Streams per-channel sums over camera-surface pixels; :meth:`result` gives the z-scores
    against the model's training normalisation."""

    def __init__(self, predictor: Any, channels: list[str]) -> None:
        from meshedup.learn.prior import PRIOR_CHANNELS

        stats = predictor.stats
        self.names = [c for c in predictor.channels if c not in PRIOR_CHANNELS]
        self.store_idx = [channels.index(c) for c in self.names]
        self.stat_idx = [stats.channels.index(c) for c in self.names]
        self.mean = stats.mean[self.stat_idx].astype(np.float64)
        self.std = stats.std[self.stat_idx].astype(np.float64)
        self.sum = np.zeros(len(self.names))
        self.count = 0

    def add(self, feats: np.ndarray, valid: np.ndarray) -> None:
        self.sum += feats[self.store_idx][:, valid].sum(axis=1, dtype=np.float64)
        self.count += int(valid.sum())

    def result(self, warn_sigma: float) -> dict[str, Any]:
        mean = self.sum / max(self.count, 1)
        z = (mean - self.mean) / self.std
        rows = {c: {"mean": float(m), "train_mean": float(tm), "train_std": float(ts), "z": float(zz)}
                for c, m, tm, ts, zz in zip(self.names, mean, self.mean, self.std, z)}
        far = [c for c in self.names if abs(rows[c]["z"]) > warn_sigma]
        return {"pixels": self.count, "warn_sigma": float(warn_sigma), "channels": rows,
                "outside": far}


def warning_text(norm: dict[str, Any]) -> str:
    """One line naming the channels outside the training normalisation (empty if none)."""
    if not norm["outside"]:
        return ""
    parts = [f"{c} mean {norm['channels'][c]['mean']:.4g} (training {norm['channels'][c]['train_mean']:.4g}"
             f" ± {norm['channels'][c]['train_std']:.4g}, z = {norm['channels'][c]['z']:+.1f})"
             for c in norm["outside"]]
    return (f"the input's features lie far outside the model's training normalisation (|z| > "
            f"{norm['warn_sigma']:g}): {'; '.join(parts)}. The corrections are extrapolations: "
            "check the mesh's units, the calibration and the poses")


def run(inp: Inputs, out: Path, params: Params, scale: Optional[float] = None,
        warn_sigma: float = WARN_SIGMA, warn: Callable[[str], None] = print) -> dict[str, Any]:
    """Render, predict, correct and re-fuse (module docstring); writes into ``out`` (a
    temporary directory: the caller publishes it). ``warn`` receives the normalisation warning.
    Returns the summary written to ``correct.json``."""
    from meshedup.core import store
    from meshedup.core.device import select_device
    from meshedup.io.exr import frame_path, write_frame
    from meshedup.recon.fusion import write_mesh
    from meshedup.depth.metrics import correct
    from meshedup.learn.predict import Predictor
    from meshedup.eval.remesh import Views, depth_image, fuse_depths, integrable
    from meshedup.render.backends import open_backend
    from meshedup.render.camera import Camera, pixel_rays, scale_intrinsics
    from meshedup.core.channels import CHANNELS
    from meshedup.render.triangles import load_mesh

    t0 = time.perf_counter()
    if not warn_sigma > 0:
        raise CorrectError(f"--warn-sigma must be > 0, got {warn_sigma}")
    device = select_device(params.train.device, params.train.threads)
    predictor = Predictor.load(inp.model, device=device, batch=1,
                               channels_last=params.evaluate.channels_last)
    A = float(predictor.meta.get("A") or params.data.A)
    scale = float(predictor.scale if scale is None else scale)
    if not 0 < scale <= 1:
        raise CorrectError(f"--scale must be in (0, 1], got {scale}")
    r = params.render
    min_inv = A / float(r.zfar)
    mesh = load_mesh(inp.mesh)
    K, w, h = scale_intrinsics(inp.K, inp.width, inp.height, scale)
    views = Views(K=K, width=w, height=h, poses=inp.poses)
    n = len(inp.poses)
    grp = store.scale_group(scale)
    sources = {"model": str(inp.model), "mesh": str(inp.mesh), "calib": str(inp.calib),
               "poses": str(inp.poses_file), "images": str(inp.images)}
    pred_path = out / "pred.zarr"
    store.create_group(pred_path, {
        "A": A, "far_invdepth": min_inv, "units": "A/m", "inputs": sources,
        "model_features": list(predictor.features), "model_scale": float(predictor.scale),
        "params": to_dict(params), "description": {k: DESCRIPTIONS[k] for k in OUT_CHANNELS},
        "pose_convention": "cam2 -> world 4x4, world = the poses file's frame (cam0)"})
    g = store.create_group(pred_path, {"scale": scale, "A": A, "K": K, "width": w, "height": h,
                                       "poses": inp.poses}, group=grp)
    writers = {k: store.FrameWriter(g, k, n, (h, w), params.evaluate.shard_frames,
                                    {"units": "A/m", "description": DESCRIPTIONS[k]})
               for k in OUT_CHANNELS}
    norm = NormCheck(predictor, list(CHANNELS))
    valid_c = CHANNELS.index("valid")
    inv_ci = CHANNELS.index("invdepth")
    max_px = float(params.remesh.fill_max_px)
    counts = {"surface_pixels": 0, "hole_pixels": 0, "hole_pixels_integrated": 0, "clamped_pixels": 0}
    rays = pixel_rays(K, w, h)
    depth_range = (float(r.znear), float(r.zfar))
    backend = open_backend(r.backend, {"camera": mesh}, r.znear, r.zfar, r.platform)

    def depths() -> Iterator[np.ndarray]:
        from meshedup.io.kitti import read_image

        for i in range(n):
            path = inp.image_path(i)
            image = read_image(path)
            if image.ndim != 3 or (image.shape[1], image.shape[0]) != (inp.width, inp.height):
                raise CorrectError(f"{path}: image {image.shape} is not a {inp.width}x{inp.height} "
                                   f"colour image like {inp.image_path(0)}")
            feats = camera_features(backend, mesh, Camera(K, w, h, inp.poses[i]), image, A, rays,
                                    depth_range)
            valid = feats[valid_c] > 0
            norm.add(feats, valid)
            inv_c = feats[inv_ci]
            delta = predictor.predict(feats[None], CHANNELS)[0]
            corr, clamped = correct(inv_c, delta, min_inv)
            inv = np.where(clamped, np.float32(0), corr)
            frame = {"invdepth": inv, "delta": delta, "camera_invdepth": inv_c}
            for k in OUT_CHANNELS:
                writers[k].append(frame[k])
            write_frame(frame_path(out / "exr", scale, i), np.stack([frame[k] for k in OUT_CHANNELS]),
                        OUT_CHANNELS, K=K, pose=inp.poses[i], A=A, scale=scale, frame=i)
            keep = integrable(inv_c, inv, max_px)
            counts["surface_pixels"] += int(valid.sum())
            counts["hole_pixels"] += int((~valid).sum())
            counts["hole_pixels_integrated"] += int((keep & ~valid).sum())
            counts["clamped_pixels"] += int(clamped.sum())
            if i == n - 1:  # before the last frame is integrated (the consumer's zip stops here)
                finish()
            yield depth_image(inv, keep, A)

    def finish() -> None:
        if norm.count == 0:
            raise CorrectError(f"{inp.mesh}: no surface in view in any of the {n} frames (poses "
                               f"{inp.poses_file} and calibration {inp.calib} do not look at it?)")
        text = warning_text(norm.result(warn_sigma))
        if text:
            warn(text)

    try:
        mesh_out, stats = fuse_depths(views, depths(), params, f"correct {inp.mesh}")
    finally:
        backend.close()
    for wr in writers.values():
        wr.close()
    write_mesh(out / "corrected.ply", mesh_out)
    nres = norm.result(warn_sigma)
    summary = {
        "frames": n, "scale": scale, "width": w, "height": h, "A": A, "far_invdepth": min_inv,
        "inputs": sources, "model_scale": float(predictor.scale),
        "model_train_sequences": predictor.meta.get("train_sequences"),
        "normalisation": nres, "warning": warning_text(nres) or None,
        "fill_max_px": max_px, "pixels": counts, "fusion": stats.report(),
        "mesh": {"vertices": len(mesh_out.vertices), "triangles": len(mesh_out.triangles)},
        "outputs": {"pred": "pred.zarr", "exr": f"exr/{grp}", "mesh": "corrected.ply"},
    }
    store.write_json(out / "correct.json", summary)
    summary["seconds"] = time.perf_counter() - t0
    return summary


def main(model: Path, mesh: Path, calib: Path, poses: Path, images: Path, out: Path,
         params: Params, scale: Optional[float] = None, warn_sigma: float = WARN_SIGMA,
         overwrite: bool = False, warn: Callable[[str], None] = print) -> dict[str, Any]:
    """Check the inputs, refuse an existing ``out`` (unless ``overwrite``), run into a temporary
    sibling of ``out`` and publish it only when everything succeeded."""
    from meshedup.core.store import atomic_dir

    inp = open_inputs(model, mesh, calib, poses, images)
    out = Path(out)
    if out.exists() and not overwrite:
        raise CorrectError(f"{out}: already exists (choose another --out, or --overwrite)")
    with atomic_dir(out) as tmp:
        summary = run(inp, tmp, params, scale, warn_sigma, warn)
    return summary


def describe(summary: dict[str, Any], out: Path) -> str:
    """The command's closing line."""
    return (f"{out}: {summary['frames']} frames at scale {summary['scale']:g} "
            f"({summary['width']}x{summary['height']}): pred.zarr, exr/, corrected.ply "
            f"({summary['mesh']['triangles']} triangles) in {summary.get('seconds', 0):.1f} s"
            + (" (with a normalisation warning, see correct.json)" if summary["warning"] else ""))


__all__ = ["CorrectError", "Inputs", "NormCheck", "OUT_CHANNELS", "WARN_SIGMA", "camera_features",
           "describe", "main", "open_inputs", "run", "warning_text"]
