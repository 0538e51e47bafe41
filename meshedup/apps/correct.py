"""Correct a user's own camera reconstruction with a trained model (``meshedup correct``).

Inputs: a ``model.pt`` (:mod:`meshedup.learn.predict`), a triangle mesh (PLY, metres, in the
trajectory's world frame), the camera trajectory in one of the formats of
:mod:`meshedup.io.cameras` (KITTI odometry ``calib.txt`` + poses file, an Open3D
``PinholeCameraTrajectory`` JSON, or a COLMAP text model) and the folder of its colour images.
No laser, no truth. Before anything is rendered, :func:`meshedup.io.cameras.check_rig` checks
that the trajectory looks at the mesh (a swapped pose convention, OpenGL axes or a mesh in
millimetres fail with an error naming the check and the likely cause).

Per frame, at ``scale`` (default: the model's training scale): the mesh's features are rendered
at the cam2 view (backend and depth range from ``render`` in params, inverse-depth scale A from
the model; at another scale than the model's, also at the model's, where the network runs and
from which its output is resized), the network predicts Δ* and its confidence, and the corrected inverse depth is
``metrics.correct(invdepth, Δ*, A / render.zfar)``, 0 where clamped (no surface), as in the
evaluate stage's ``pred.zarr``, on the pixels where the model's gate applies the correction;
where it abstains the input is left as it was (the mesh's own inverse depth; a hole stays a
hole). The corrected images are integrated into a TSDF at the same
views with the re-fusion of :mod:`meshedup.eval.remesh` (camera-mesh settings of ``fusion``, hole
fills kept within ``remesh.fill_max_px`` pixels of a camera-surface pixel).

Outputs, published atomically under ``out`` (nothing is left behind on an error):

- ``pred.zarr``: group ``s<scale>`` (attributes ``K``, ``width``, ``height``, ``poses`` camera ->
  world, ``scale``, ``A``) with the ``(frame, y, x)`` float32 arrays of :data:`OUT_CHANNELS`;
- ``exr/s<scale>/NNNNNN.exr``: the same channels per frame (header K, pose, A, scale, frame);
- ``corrected.ply``: the re-fused corrected mesh, with per-vertex ``expected_error_m`` (the
  confidence: the mean over the views that see the vertex of the expected absolute depth error
  of its pixel, d^2 b / A, metres; NaN where no view's correction reaches it) and ``corrected``
  (share of those views where the correction was applied);
- ``correct.json``: inputs, the model card (training data, scale, gate, validation scores),
  frame count, the view check, the normalisation check and the fusion's statistics.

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
from meshedup.io.cameras import CameraRig, check_rig, motion_warning, read_rig
from meshedup.learn.domain import REAL, for_calibration, for_domain

OUT_CHANNELS = ("invdepth", "delta", "camera_invdepth", "confidence", "applied")
"""Arrays of ``pred.zarr`` and channels of the EXR files, in this order."""
DESCRIPTIONS = {
    "invdepth": "corrected inverse depth A/d_c - Δ* where applied (0 where <= far_invdepth: no "
                "surface), the input's own elsewhere; A/m",
    "delta": "predicted inverse-depth error Δ*, A/m (the network's output on every pixel, ungated)",
    "camera_invdepth": "inverse depth of the input mesh, A/m; 0 = no surface",
    "confidence": "expected absolute error of the corrected inverse depth (Laplace scale b), A/m; "
                  "NaN for a model without a confidence channel",
    "applied": "1 where the model's gate applies the correction, 0 where it abstains (input kept)",
}
WARN_SIGMA = 4.0
"""Default of ``--warn-sigma``: warn when a channel's mean lies this many training standard
deviations from the training mean."""


class CorrectError(InputError):
    """Inputs of ``meshedup correct`` that are missing or do not fit together."""


@dataclass
class Inputs:
    """Checked inputs: the model and mesh files and the camera rig (:class:`CameraRig`)."""

    model: Path
    mesh: Path
    rig: CameraRig

    @property
    def poses(self) -> np.ndarray:
        return self.rig.poses


def open_inputs(model: Path, mesh: Path, images: Path, *, calib: Path | None = None,
                poses: Path | None = None, trajectory: Path | None = None,
                colmap: Path | None = None) -> Inputs:
    """Check the files exist and agree; the camera format follows from the files given (KITTI:
    ``calib`` and ``poses``; Open3D: ``trajectory``; COLMAP: ``colmap``, the text model's
    folder). Errors name the file. The model and mesh are read by :func:`run`."""
    model, mesh = Path(model), Path(mesh)
    if not model.is_file():
        raise CorrectError(f"{model}: model file not found")
    if not mesh.is_file():
        raise CorrectError(f"{mesh}: mesh file not found")
    given = [f for f, v in (("kitti", calib or poses), ("open3d", trajectory), ("colmap", colmap)) if v]
    if len(given) != 1:
        raise CorrectError("give the cameras in one format: --calib and --poses (KITTI), --trajectory "
                           f"(Open3D JSON) or --colmap (COLMAP text model folder); got {given or 'none'}")
    rig = read_rig(given[0], Path(images), calib=calib, poses=poses, trajectory=trajectory, colmap=colmap)
    return Inputs(model=model, mesh=mesh, rig=rig)


def model_card(meta: dict[str, Any], scale: float) -> dict[str, Any]:
    """What ``model.pt`` says of itself: training sequences, scale, the gate and why it falls
    back (if it does), the validation scores the gate was chosen on against its prior's
    (``_zero``; of a model without them, its last epoch's), and the params it was trained with.
    Held-out scores are the evaluate stage's, not in here."""
    hist = meta.get("history") or []
    gate = meta.get("gate") or {}
    val = {k: v for k, v in (gate.get("scores") or (hist[-1] if hist else {})).items() if k.startswith("val/")}
    return {"train_sequences": [Path(str(s)).name.removesuffix(".zarr") for s in meta.get("train_sequences") or []],
            "scale": float(scale), "gate_k": None if meta.get("fallback") else gate.get("k", 0.0),
            "fallback": meta.get("fallback"), "validation": val,
            "data": ((meta.get("params") or {}).get("data") or {}).get("sequences"),
            "model": (meta.get("params") or {}).get("model")}


def vertex_confidence(vertices: np.ndarray, views: Any, inv: np.ndarray, conf: np.ndarray,
                      applied: np.ndarray, A: float, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex of the corrected mesh: the mean over the views whose corrected depth at the
    vertex's pixel lies within ``tol`` metres of it of the expected depth error there
    (``d^2 b / A``, metres; NaN where no such view has a confidence, inf where the model's
    confidence overflowed), and the share of those
    views where the correction was applied. ``inv``, ``conf``, ``applied``: (N, H, W) frames."""
    v = np.asarray(vertices, dtype=np.float64)
    hv = np.c_[v, np.ones(len(v))]
    err_sum, seen, app = np.zeros(len(v)), np.zeros(len(v)), np.zeros(len(v))
    for i, T in enumerate(views.poses):
        c = (np.linalg.inv(T) @ hv.T)[:3]
        z = c[2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        u = np.rint(views.K[0, 0] * c[0] / zs + views.K[0, 2]).astype(np.int64)
        w = np.rint(views.K[1, 1] * c[1] / zs + views.K[1, 2]).astype(np.int64)
        ok = front & (u >= 0) & (u < views.width) & (w >= 0) & (w < views.height)
        idx = np.flatnonzero(ok)
        q = inv[i][w[idx], u[idx]].astype(np.float64)
        d = np.where(q > 0, A / np.where(q > 0, q, 1.0), np.inf)
        hit = np.abs(d - z[idx]) <= tol
        idx, d = idx[hit], d[hit]
        b = conf[i][w[idx], u[idx]].astype(np.float64)
        fin = np.isfinite(b)
        np.add.at(err_sum, idx[fin], d[fin] ** 2 * b[fin] / A)
        np.add.at(seen, idx[fin], 1.0)
        np.add.at(app, idx[fin], applied[i][w[idx[fin]], u[idx[fin]]])
    # an overflowed confidence (b = inf, a network far outside its training) gives inf: unknown
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return (err_sum / seen).astype(np.float32), (app / seen).astype(np.float32)


def write_confident_mesh(path: Path, mesh: Any, expected_error: np.ndarray, corrected: np.ndarray) -> None:
    """Binary PLY of an open3d mesh with vertex normals and the per-vertex attributes
    ``expected_error_m`` and ``corrected`` (trimesh's PLY writer keeps custom properties)."""
    import trimesh
    from trimesh.exchange.ply import export_ply

    tm = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.triangles), process=False,
                         vertex_normals=np.asarray(mesh.vertex_normals) if mesh.has_vertex_normals() else None)
    tm.vertex_attributes["expected_error_m"] = np.asarray(expected_error, np.float32)
    tm.vertex_attributes["corrected"] = np.asarray(corrected, np.float32)
    Path(path).write_bytes(export_ply(tm, encoding="binary", vertex_normal=mesh.has_vertex_normals(),
                                      include_attributes=True))


def read_vertex_attributes(path: Path) -> dict[str, np.ndarray]:
    """The per-vertex properties of a PLY other than position, normal and colour (for
    ``corrected.ply``: ``expected_error_m``, ``corrected``), read with trimesh."""
    import trimesh

    tm = trimesh.load(Path(path), process=False)
    data = tm.metadata.get("_ply_raw", {}).get("vertex", {}).get("data")
    skip = {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha"}
    return {} if data is None else {k: np.asarray(data[k]) for k in data.dtype.names if k not in skip}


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
        warn_sigma: float = WARN_SIGMA, warn: Callable[[str], None] = print,
        domain: str = REAL) -> dict[str, Any]:
    """Check the views, render, predict, correct and re-fuse (module docstring); writes into
    ``out`` (a temporary directory: the caller publishes it). ``warn`` receives the
    normalisation warning. Returns the summary written to ``correct.json``."""
    from meshedup.core import store
    from meshedup.core.device import select_device
    from meshedup.io.exr import frame_path, write_frame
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
    rig = inp.rig
    device = select_device(params.train.device, params.train.threads)
    loaded = Predictor.load(inp.model, device=device, batch=1, channels_last=params.evaluate.channels_last)
    # the learnt offset only on a calibration it was learnt on: the rig's K at the model's scale
    predictor = for_domain(for_calibration(loaded, scale_intrinsics(rig.K, rig.width, rig.height,
                                                                    float(loaded.scale))[0]), domain)
    A = float(predictor.meta.get("A") or params.data.A)
    scale = float(predictor.scale if scale is None else scale)
    if not 0 < scale <= 1:
        raise CorrectError(f"--scale must be in (0, 1], got {scale}")
    r = params.render
    min_inv = A / float(r.zfar)
    mesh = load_mesh(inp.mesh)
    try:
        view_check = check_rig(np.asarray(mesh.vertices), rig, (float(r.znear), float(r.zfar)))
    except InputError as exc:
        raise CorrectError(f"{inp.mesh} with {rig.sources}: {exc}") from exc
    view_check["motion_warning"] = motion_warning(rig)
    if view_check["motion_warning"]:
        warn(view_check["motion_warning"])
    if getattr(predictor, "abstains", None):
        warn(f"the model abstains everywhere: {predictor.abstains} (--domain {domain})")
    elif predictor.meta.get("offset_withheld"):
        warn(f"the model's learnt offset is withheld: {predictor.meta['offset_withheld']}")
    K, w, h = scale_intrinsics(rig.K, rig.width, rig.height, scale)
    views = Views(K=K, width=w, height=h, poses=rig.poses)
    n = len(rig)
    grp = store.scale_group(scale)
    sources = {"model": str(inp.model), "mesh": str(inp.mesh), **rig.sources}
    card = {**model_card(predictor.meta, predictor.scale), "gate_k_applied": predictor.gate_at(scale),
            "domain": domain, "abstains": getattr(predictor, "abstains", None),
            "offset_withheld": predictor.meta.get("offset_withheld")}
    pred_path = out / "pred.zarr"
    store.create_group(pred_path, {
        "A": A, "far_invdepth": min_inv, "units": "A/m", "inputs": sources,
        "model_features": list(predictor.features), "model_scale": float(predictor.scale),
        "params": to_dict(params), "description": {k: DESCRIPTIONS[k] for k in OUT_CHANNELS},
        "images": [str(p) for p in rig.images],
        "pose_convention": "camera -> world 4x4, OpenCV axes (x right, y down, z forward)"})
    g = store.create_group(pred_path, {"scale": scale, "A": A, "K": K, "width": w, "height": h,
                                       "poses": rig.poses}, group=grp)
    writers = {k: store.FrameWriter(g, k, n, (h, w), params.evaluate.shard_frames,
                                    {"units": "A/m", "description": DESCRIPTIONS[k]})
               for k in OUT_CHANNELS}
    norm = NormCheck(predictor, list(CHANNELS))
    valid_c = CHANNELS.index("valid")
    inv_ci = CHANNELS.index("invdepth")
    max_px = float(params.remesh.fill_max_px)
    counts = {"surface_pixels": 0, "hole_pixels": 0, "hole_pixels_integrated": 0, "clamped_pixels": 0,
              "applied_pixels": 0, "abstained_pixels": 0}
    rays = pixel_rays(K, w, h)
    # the network runs at its training scale: frames at another scale are rendered there too
    net_scale = float(predictor.runs_at(scale))
    coarse_view = None
    if not np.isclose(net_scale, scale):
        Kc, wc, hc = scale_intrinsics(rig.K, rig.width, rig.height, net_scale)
        coarse_view = (Kc, wc, hc, pixel_rays(Kc, wc, hc))
    depth_range = (float(r.znear), float(r.zfar))
    backend = open_backend(r.backend, {"camera": mesh}, r.znear, r.zfar, r.platform)

    def depths() -> Iterator[np.ndarray]:
        from meshedup.io.kitti import read_image

        for i in range(n):
            path = rig.images[i]
            image = read_image(path)
            if image.ndim != 3 or (image.shape[1], image.shape[0]) != (rig.width, rig.height):
                raise CorrectError(f"{path}: image {image.shape} is not a {rig.width}x{rig.height} "
                                   f"colour image like {rig.images[0]}")
            feats = camera_features(backend, mesh, Camera(K, w, h, rig.poses[i]), image, A, rays,
                                    depth_range)
            valid = feats[valid_c] > 0
            norm.add(feats, valid)
            inv_c = feats[inv_ci]
            coarse = None
            if coarse_view is not None:
                Kc, wc, hc, rays_c = coarse_view
                coarse = camera_features(backend, mesh, Camera(Kc, wc, hc, rig.poses[i]), image, A, rays_c,
                                         depth_range)[None]
            pr = predictor.predict_all(feats[None], CHANNELS, scale=scale, coarse=coarse)
            delta, applied = pr.raw[0], pr.applied[0]
            corr, clamped = correct(inv_c, delta, min_inv)
            # where the gate abstains the input stays as it was: its surface, its holes
            inv = np.where(applied, np.where(clamped, np.float32(0), corr), inv_c).astype(np.float32)
            conf = (pr.scale[0] if pr.scale is not None else np.full(inv.shape, np.nan, np.float32))
            frame = {"invdepth": inv, "delta": delta, "camera_invdepth": inv_c, "confidence": conf,
                     "applied": applied.astype(np.float32)}
            for k in OUT_CHANNELS:
                writers[k].append(frame[k])
            write_frame(frame_path(out / "exr", scale, i), np.stack([frame[k] for k in OUT_CHANNELS]),
                        OUT_CHANNELS, K=K, pose=rig.poses[i], A=A, scale=scale, frame=i)
            keep = integrable(inv_c, inv, max_px)
            counts["surface_pixels"] += int(valid.sum())
            counts["hole_pixels"] += int((~valid).sum())
            counts["hole_pixels_integrated"] += int((keep & ~valid).sum())
            counts["clamped_pixels"] += int((clamped & applied).sum())
            counts["applied_pixels"] += int(applied.sum())
            counts["abstained_pixels"] += int((~applied).sum())
            if i == n - 1:  # before the last frame is integrated (the consumer's zip stops here)
                finish()
            yield depth_image(inv, keep, A)

    def finish() -> None:
        if norm.count == 0:
            raise CorrectError(f"{inp.mesh}: no surface in view in any of the {n} frames (the cameras "
                               f"{rig.sources} do not look at it?)")
        text = warning_text(norm.result(warn_sigma))
        if text:
            warn(text)

    try:
        mesh_out, stats = fuse_depths(views, depths(), params, f"correct {inp.mesh}")
    finally:
        backend.close()
    for wr in writers.values():
        wr.close()
    vc = vertex_confidence(np.asarray(mesh_out.vertices), views, g["invdepth"][:], g["confidence"][:],
                           g["applied"][:], A, 2.0 * float(params.fusion.voxel_length))
    write_confident_mesh(out / "corrected.ply", mesh_out, *vc)
    nres = norm.result(warn_sigma)
    summary = {
        "frames": n, "scale": scale, "width": w, "height": h, "A": A, "far_invdepth": min_inv,
        "inputs": sources, "model_scale": float(predictor.scale),
        "model_train_sequences": card["train_sequences"], "model": card,
        "view_check": view_check, "normalisation": nres, "warning": warning_text(nres) or None,
        "fill_max_px": max_px, "pixels": counts, "fusion": stats.report(),
        "mesh": {"vertices": len(mesh_out.vertices), "triangles": len(mesh_out.triangles),
                 "vertices_with_confidence": int(np.isfinite(vc[0]).sum())},
        "outputs": {"pred": "pred.zarr", "exr": f"exr/{grp}", "mesh": "corrected.ply"},
    }
    store.write_json(out / "correct.json", summary)
    summary["seconds"] = time.perf_counter() - t0
    return summary


def main(model: Path, mesh: Path, images: Path, out: Path, params: Params, *,
         calib: Optional[Path] = None, poses: Optional[Path] = None, trajectory: Optional[Path] = None,
         colmap: Optional[Path] = None, scale: Optional[float] = None, warn_sigma: float = WARN_SIGMA,
         overwrite: bool = False, warn: Callable[[str], None] = print, domain: str = REAL) -> dict[str, Any]:
    """Check the inputs, refuse an existing ``out`` (unless ``overwrite``), run into a temporary
    sibling of ``out`` and publish it only when everything succeeded. ``domain``: what the images
    are (``real``, or ``synthetic`` for the generator's); a model trained in another domain
    abstains (:mod:`meshedup.learn.domain`)."""
    from meshedup.core.store import atomic_dir

    inp = open_inputs(model, mesh, images, calib=calib, poses=poses, trajectory=trajectory, colmap=colmap)
    out = Path(out)
    if out.exists() and not overwrite:
        raise CorrectError(f"{out}: already exists (choose another --out, or --overwrite)")
    with atomic_dir(out) as tmp:
        summary = run(inp, tmp, params, scale, warn_sigma, warn, domain)
    return summary


def describe(summary: dict[str, Any], out: Path) -> str:
    """The command's closing line."""
    return (f"{out}: {summary['frames']} frames at scale {summary['scale']:g} "
            f"({summary['width']}x{summary['height']}): pred.zarr, exr/, corrected.ply "
            f"({summary['mesh']['triangles']} triangles) in {summary.get('seconds', 0):.1f} s"
            + (" (with a normalisation warning, see correct.json)" if summary["warning"] else ""))


__all__ = ["CorrectError", "Inputs", "NormCheck", "OUT_CHANNELS", "WARN_SIGMA", "camera_features",
           "describe", "main", "model_card", "open_inputs", "read_vertex_attributes", "run", "vertex_confidence", "warning_text",
           "write_confident_mesh"]
