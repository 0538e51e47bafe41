"""Re-fusion of per-pixel inverse depth along the virtual cameras into meshes, and their scores
(stage ``remesh@<fold>``).

The held-out sequence's inverse-depth images at the training scale (``train.scale``) are
integrated at the virtual cameras of the features store (its scale group's ``K``, ``width``,
``height`` and root ``poses``, cam2 -> world) into a ScalableTSDFVolume with the camera mesh's
settings (``fusion.voxel_length``, ``camera_sdf_trunc``, ``depth_max``). Three re-fusions, one path:

- ``control``: the camera mesh's own rendered inverse depth (features channel ``invdepth``),
  uncorrected: what re-fusion alone does to the camera mesh;
- ``reference``: the strongest non-learnt filler of the fold (``strongest_filler`` at the
  training scale in ``details.json``) applied to the same images;
- ``corrected``: the network's corrected inverse depth (``pred.zarr``, ``invdepth``).

**Which pixels are integrated** (no laser, no truth): every camera-surface pixel (camera inverse
depth > 0), and a hole pixel only if the filler or the corrector gives it a surface (> 0), it
lies within ``remesh.fill_max_px`` pixels (Euclidean, at the training scale) of a camera-surface
pixel, *and* its hole region is enclosed: a connected hole region that reaches the image's top
row is open sky (or the space above roofs) and is dropped (:func:`integrable`). Every filler,
and so the corrector, fills every hole, sky included; the two rules keep the enclosed holes of
the camera's own surfaces (road, façades, cars). The same mask is used for the reference and the corrector. Depth
beyond ``fusion.depth_max`` is not integrated (as for the camera mesh). How many integrated hole
pixels show no true surface (sky) is reported when a truth store is available.

Scores (:mod:`meshedup.eval.mesh_metrics`) of the camera, control, reference, corrected and laser
meshes against the true scene (synthetic ``truth.ply``), or on real data against the laser mesh
(labelled ``reference_surface: laser``; the laser's own row is then left out).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from meshedup.core import store
from meshedup.core.config import Params
from meshedup.core.errors import InputError
from meshedup.eval.evaluate import open_truth
from meshedup.recon.fusion import (FusionError, VolumeStats, extract_mesh, extrinsic, integrate_all,
                             intrinsic, new_volume, rgbd, write_mesh)
from meshedup.recon.fusion import Integration


class RemeshError(InputError):
    """Inputs of the re-fusion that cannot be used (missing group, mismatched shapes, no reference)."""


MESHES = ("camera", "control", "reference", "corrected", "laser")
"""Rows of the mesh table, in report order."""
REFUSED = ("control", "reference", "corrected")
"""The meshes this stage builds."""
FIG_WIDTH_IN, FIG_ROW_IN, FIG_TITLE_IN, FIG_DPI, POINT_SIZE = 12.0, 4.0, 0.4, 100, 0.5
"""errors.png layout: width, at most this height per mesh row plus a title's (inches),
resolution, scatter marker size."""
FIG_EXTENT_PCT, FIG_BAR_SHRINK = 0.5, 0.6
"""errors.png: axes span the 0.5th..99.5th percentile of all samples (far outliers off the page);
colour bar length as a fraction of the figure height."""


@dataclass(frozen=True)
class Views:
    """The virtual cameras of one scale: ``K`` 3x3, image size, poses (N, 4, 4) cam -> world."""

    K: np.ndarray
    width: int
    height: int
    poses: np.ndarray


def views_of(features_store: Path, scale: float) -> Views:
    """The virtual cameras of ``features_store``'s scale group (attributes ``K``, ``width``,
    ``height``; ``poses`` on the group or the root)."""
    g = store.open_group(features_store, store.scale_group(scale))
    a = {**dict(store.open_group(features_store).attrs), **dict(g.attrs)}
    missing = [k for k in ("K", "width", "height", "poses") if k not in a]
    if missing:
        raise RemeshError(f"{features_store}/{store.scale_group(scale)}: attributes {missing} missing")
    K = np.asarray(a["K"], dtype=np.float64)
    poses = np.asarray(a["poses"], dtype=np.float64)
    if K.shape != (3, 3) or poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise RemeshError(f"{features_store}/{store.scale_group(scale)}: K {K.shape} or poses "
                          f"{poses.shape} malformed (want 3x3 and (N, 4, 4))")
    return Views(K=K, width=int(a["width"]), height=int(a["height"]), poses=poses)


def integrable(inv_c: np.ndarray, filled: np.ndarray, max_px: float) -> np.ndarray:
    """(H, W) bool: camera-surface pixels (``inv_c`` > 0, where ``filled`` > 0 too), and hole
    pixels with ``filled`` > 0 within ``max_px`` pixels of a camera-surface pixel, in a hole
    region enclosed by the image's surface: a hole region (4-connected camera-hole pixels) that
    reaches the image's top row is open sky or the space above roofs, and is never integrated."""
    from scipy.ndimage import distance_transform_edt, label

    inv_c, filled = np.asarray(inv_c), np.asarray(filled)
    if inv_c.shape != filled.shape or inv_c.ndim != 2:
        raise RemeshError(f"camera {inv_c.shape} and filled {filled.shape} inverse depth must be "
                          "the same (H, W)")
    if max_px < 0:
        raise RemeshError(f"remesh.fill_max_px must be >= 0, got {max_px}")
    surface = inv_c > 0
    if not surface.any():
        return np.zeros(inv_c.shape, bool)
    regions, _ = label(~surface)
    open_sky = np.isin(regions, np.unique(regions[0][regions[0] > 0]))
    near = distance_transform_edt(~surface) <= max_px
    return (filled > 0) & near & ~open_sky


def depth_image(inv: np.ndarray, keep: np.ndarray, A: float) -> np.ndarray:
    """(H, W) float32 depth A / inv (metres) where ``keep`` and inv > 0, else 0."""
    inv = np.asarray(inv, dtype=np.float64)
    ok = keep & (inv > 0)
    return np.where(ok, A / np.where(ok, inv, 1.0), 0.0).astype(np.float32)


def _frames(views: Views, depths: Iterable[np.ndarray], depth_max: float) -> Iterator[tuple[int, Integration]]:
    intr = intrinsic(views.K, views.width, views.height)
    for i, (T, d) in enumerate(zip(views.poses, depths)):
        if d.shape != (views.height, views.width):
            raise RemeshError(f"frame {i}: depth {d.shape} does not match the views "
                              f"({views.height}, {views.width})")
        valid = int(np.count_nonzero((d > 0) & (d <= depth_max)))
        yield i, Integration(rgbd(d, None, depth_max), intr, extrinsic(T), valid)


def fuse_depths(views: Views, depths: Iterable[np.ndarray], params: Params, what: str) -> tuple[Any, VolumeStats]:
    """TSDF mesh (camera-mesh settings, depth stride ``remesh.depth_stride``) of depth images
    (metres, 0 = none) at ``views``' cameras, in frame order."""
    cfg = params.fusion
    volume = new_volume(cfg, color=False, stride=params.remesh.depth_stride, sdf_trunc=cfg.camera_sdf_trunc)
    stats = integrate_all(volume, _frames(views, depths, cfg.depth_max),
                          VolumeStats(frames=len(views.poses)), f"remesh {what}")
    return extract_mesh(volume, what, stats), stats


def load_mesh(path: Path) -> Any:
    """An open3d TriangleMesh from a PLY; RemeshError naming the file if missing or empty."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise RemeshError(f"{path}: mesh not found")
    mesh = o3d.io.read_triangle_mesh(str(path))
    if len(mesh.triangles) == 0:
        raise RemeshError(f"{path}: mesh has no triangles")
    return mesh


def _array(path: Path, group: str, name: str) -> Any:
    g = store.open_group(path, group)
    return store.open_array(g, name, path)


def strongest_filler(details: Path, scale: float) -> str:
    """The fold's strongest non-learnt filler at ``scale`` (``details.json`` of evaluate)."""
    try:
        d = json.loads(Path(details).read_text())
    except FileNotFoundError as exc:
        raise RemeshError(f"{details}: not found (the evaluate stage's details.json)") from exc
    except json.JSONDecodeError as exc:
        raise RemeshError(f"{details}: not valid JSON ({exc})") from exc
    name = (d.get(store.scale_group(scale)) or {}).get("strongest_filler")
    if not name:
        raise RemeshError(f"{details}: no '{store.scale_group(scale)}.strongest_filler' "
                          "(references.fillers empty, or scale not evaluated)")
    return str(name)


@dataclass
class Inputs:
    """The paths of one fold's re-fusion."""

    features: Path
    pred: Path
    details: Path
    fused: Path
    raw: Path
    truth_store: Path | None


def model_scale(pred: Path) -> float:
    """The scale the fold's model was trained at, as the evaluate stage recorded it in
    ``pred.zarr`` (the checkpoint's, the one source of a model's scale)."""
    attrs = store.open_group(pred).attrs
    if "model_scale" not in attrs:
        raise RemeshError(f"{pred}: no 'model_scale' attribute (written by an older evaluate stage: rerun it)")
    return float(attrs["model_scale"])


def refuse(inp: Inputs, params: Params) -> tuple[dict[str, Any], dict[str, Any], Views, dict[str, float]]:
    """The three re-fused meshes, what went in (per mesh), the views and seconds per mesh."""
    from meshedup.depth.fillers import fill

    store.open_group(inp.features)  # inputs are checked in the stage's argument order
    scale = model_scale(inp.pred)
    A = float(params.data.A)
    grp = store.scale_group(scale)
    views = views_of(inp.features, scale)
    feats = _array(inp.features, grp, "features")
    ci = store.channel_index(feats, ["invdepth"], inp.features)[0]
    pred = _array(inp.pred, grp, "invdepth")
    n = len(views.poses)
    if feats.shape[0] != n or tuple(pred.shape) != (n, views.height, views.width):
        raise RemeshError(f"{inp.pred}/{grp}/invdepth: shape {tuple(pred.shape)} does not match "
                          f"{inp.features}/{grp} ({n} frames of {views.width}x{views.height})")
    ta = open_truth(inp.truth_store, scale, (n, views.height, views.width))
    truth = None if ta is None else ta[0]
    ref_name = strongest_filler(inp.details, scale)
    max_px = float(params.remesh.fill_max_px)
    counts = {k: {"surface_pixels": 0, "hole_pixels_integrated": 0, "hole_pixels": 0,
                  "hole_pixels_integrated_no_true_surface": 0 if truth is not None else None}
              for k in REFUSED}
    per_frame: dict[str, list[np.ndarray]] = {k: [] for k in REFUSED}
    for i in range(n):
        inv_c = store.read_frames(feats, i, inp.features)[ci].astype(np.float32)
        candidates = {"control": inv_c, "reference": fill(ref_name, inv_c, params.references, A),
                      "corrected": store.read_frames(pred, i, inp.pred).astype(np.float32)}
        hole = inv_c <= 0
        t = None if truth is None else store.read_frames(truth, i, inp.truth_store)
        for k, inv in candidates.items():
            keep = integrable(inv_c, inv, max_px)
            c = counts[k]
            c["surface_pixels"] += int((keep & ~hole).sum())
            c["hole_pixels"] += int(hole.sum())
            c["hole_pixels_integrated"] += int((keep & hole).sum())
            if t is not None:
                c["hole_pixels_integrated_no_true_surface"] += int((keep & hole & (t <= 0)).sum())
            per_frame[k].append(depth_image(inv, keep, A))
    meshes, info, seconds = {}, {}, {}
    for k in REFUSED:
        t0 = time.perf_counter()
        meshes[k], stats = fuse_depths(views, per_frame[k], params, f"{k} re-fusion of {inp.pred}")
        seconds[k] = time.perf_counter() - t0
        info[k] = {**stats.report(), **counts[k]}
    info["reference"]["filler"] = ref_name
    return meshes, info, views, seconds


def reference_surface(inp: Inputs, params: Params, views: Views) -> tuple[str, Any, np.ndarray]:
    """``(label, scene, points)``: the true scene (``raw/truth.ply``) or, without one, the laser
    mesh; its part the views see within [stereo.min_depth, fusion.depth_max], thinned to one
    point per ``remesh.sample_spacing``."""
    from meshedup.recon import quality as q

    truth_ply = inp.raw / "truth.ply"
    label, path = ("truth", truth_ply) if truth_ply.is_file() else ("laser", inp.fused / "laser.ply")
    mesh = q.load_truth(path) if label == "truth" else load_mesh(path)
    scene = q.scene_of(mesh)
    cams = q.CameraGeometry(K=views.K, width=views.width, height=views.height, poses=views.poses)
    shape = (len(views.poses), views.height, views.width)
    truth = open_truth(inp.truth_store, model_scale(inp.pred), shape) if label == "truth" else None
    if truth is None:  # ray-cast the reference at the views
        depths = q.true_depths(scene, cams, 1)
    else:  # the truth stage's rasters at the same views, without the moving cars the truth lacks
        inv, dyn = truth
        A = float(params.data.A)
        t_all = store.read_frames(inv, slice(None), inp.truth_store).astype(np.float64)
        d_all = store.read_frames(dyn, slice(None), inp.truth_store).astype(bool)
        ok = (t_all > 0) & ~d_all
        depths = list(np.where(ok, A / np.where(ok, t_all, 1.0), 0.0))
    pts = q.visible_truth(depths, cams, params.stereo.min_depth, params.fusion.depth_max, 1,
                          params.remesh.sample_spacing)
    return label, scene, pts


def run(inp: Inputs, out: Path, params: Params, fold: str) -> dict[str, Any]:
    """Write ``control.ply``, ``reference.ply``, ``corrected.ply``, ``errors/<mesh>.ply`` (vertex
    colours = distance to the reference surface), ``errors.png`` and ``metrics.json`` into ``out``
    (a temporary directory; the caller publishes it). Returns the metrics."""
    from meshedup.eval import mesh_metrics as mm

    r = params.remesh
    t_start = time.perf_counter()
    refused, info, views, seconds = refuse(inp, params)
    label, scene, ref_pts = reference_surface(inp, params, views)
    meshes = {"camera": load_mesh(inp.fused / "camera.ply"), **refused}
    if label == "truth":
        meshes["laser"] = load_mesh(inp.fused / "laser.ply")
    for k in REFUSED:
        write_mesh(out / f"{k}.ply", refused[k])
    (out / "errors").mkdir()
    rows: dict[str, Any] = {}
    shown: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for k in MESHES:
        if k not in meshes:
            continue
        m, samples, d = mm.compare(meshes[k], scene, ref_pts, r.taus, params.fusion.completeness_tol,
                                   r.sample_spacing, r.seed, what=k)
        rows[k] = {**m, **info.get(k, {})}
        shown[k] = (samples, d)
        coloured, _ = mm.error_coloured_mesh(meshes[k], scene, r.error_cap)
        write_mesh(out / "errors" / f"{k}.ply", coloured)
    mesh_error_figure(shown, views.poses, r.error_cap, r.figure_points, r.seed, out / "errors.png",
                      f"fold {fold}: distance to the {label} surface (m)")
    result = {
        "fold": fold, "scale": model_scale(inp.pred),
        "reference_surface": label, "taus": [float(t) for t in r.taus],
        "fill_max_px": float(r.fill_max_px), "sample_spacing": float(r.sample_spacing),
        "meshes": rows,
    }
    store.write_json(out / "metrics.json", result)
    result["seconds"] = {"refuse": seconds, "total": time.perf_counter() - t_start}
    return result


def mesh_error_figure(shown: dict[str, tuple[np.ndarray, np.ndarray]], poses: np.ndarray, cap: float,
                      max_points: int, seed: int, path: Path, title: str) -> Path:
    """Top view (world z forward across, x right up the page) of each mesh's surface samples
    coloured by distance to the reference surface (0..``cap`` m), largest errors drawn last, at
    most ``max_points`` per panel; the camera trajectory in white. One row per mesh."""
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    from meshedup.eval.figures import META

    allp = np.concatenate([p for p, _ in shown.values()])
    lo, hi = np.percentile(allp, [FIG_EXTENT_PCT, 100 - FIG_EXTENT_PCT], axis=0)
    aspect = max(hi[0] - lo[0], 1.0) / max(hi[2] - lo[2], 1.0)  # x extent over z extent
    row = min(FIG_ROW_IN, FIG_WIDTH_IN * aspect) + FIG_TITLE_IN
    fig = Figure(figsize=(FIG_WIDTH_IN, row * len(shown)), layout="constrained")
    axes = fig.subplots(len(shown), 1, squeeze=False, sharex=True, sharey=True)[:, 0]
    rng = np.random.default_rng(seed)
    norm = Normalize(0.0, cap)
    im = None
    for ax, (name, (pts, d)) in zip(axes, shown.items()):
        pick = rng.choice(len(pts), size=min(max_points, len(pts)), replace=False)
        pick = pick[np.argsort(d[pick], kind="stable")]
        im = ax.scatter(pts[pick, 2], pts[pick, 0], c=d[pick], s=POINT_SIZE, cmap="magma_r",
                        norm=norm, linewidths=0)
        ax.plot(poses[:, 2, 3], poses[:, 0, 3], color="white", linewidth=1)
        ax.set_facecolor("0.35")
        ax.set_xlim(lo[2], hi[2])
        ax.set_ylim(lo[0], hi[0])
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(f"{name}: median {np.median(d):.3f} m", fontsize="small")
        ax.set_ylabel("x (m)")
    axes[-1].set_xlabel("z (m)")
    if im is not None:
        fig.colorbar(im, ax=list(axes), label=f"distance (m), capped at {cap:g}", shrink=FIG_BAR_SHRINK)
    fig.suptitle(title, fontsize="medium")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=FIG_DPI, metadata=META)
    return path
