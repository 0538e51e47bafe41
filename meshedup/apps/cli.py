"""The ``meshedup`` command (entry point declared in pyproject).

Subcommands (argparse; add one with a ``_add_<name>`` function registered in :data:`COMMANDS`):

- ``meshedup inspect PATH``: summarise any project zarr store — groups, arrays (shape, dtype,
  dimension names, chunks, shards), per-channel value ranges, mean and valid fraction
  (non-zero pixels; ids >= 0), and the attributes.
- ``meshedup inspect PATH --export-frame N --out DIR``: also write PNG previews of frame N of
  every frame array: ``DIR/<group>/<array>/<channel>.png`` plus one contact sheet per array
  (``DIR/<group>/<array>.png``, with colour bars). Signed channels (values on both sides of 0,
  e.g. Δ) use a diverging map centred on 0; others a sequential map; ids a cyclic map.
- ``meshedup kitti-raw-to-odometry DRIVE OUT --seq NAME [--first N] [--last M] [--calib-dir DIR]``:
  write frames N..M of a KITTI raw synced drive as odometry sequence NAME under the odometry
  root OUT (``OUT/sequences/NAME``, ``OUT/poses/NAME.txt``; meshedup.io.kitti_raw): calib, times and
  poses computed, images and scans hard-linked (copied where linking is impossible).
- ``meshedup correct MODEL.pt --mesh M.ply (--calib calib.txt --poses poses.txt | --trajectory
  T.json | --colmap DIR) --images DIR --out DIR [--scale S] [--params params.yaml] [-S key=value ...]
  [--warn-sigma K]``: correct a camera reconstruction of one's own with a trained model
  (meshedup.apps.correct): the mesh's features rendered along the camera trajectory (KITTI,
  Open3D or COLMAP), Δ* and its confidence predicted, corrected inverse depth written
  (``pred.zarr``, ``exr/``) and re-fused into ``corrected.ply``; no laser, no truth.

Errors the user can fix (a missing or inconsistent input, named in the message) print one line
and exit with status 2; a machine that lacks something (no OpenGL for the renderer) exits 3.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Sequence

import numpy as np

from meshedup.core.errors import EnvironmentUnavailable, InputError
from meshedup.core.isa import pin_cpu_isa

pin_cpu_isa()  # before torch is imported: the same numerics as the pipeline's stages (meshedup.core.isa)
from meshedup.core.store import StoreError, open_group, read_frames


# ----------------------------------------------------------------------------- store walking
def _arrays(group: Any, prefix: str = "") -> Iterator[tuple[str, Any, Any]]:
    """(group path, group, array) for every array under ``group``, depth first, sorted."""
    for name, arr in sorted(group.arrays(), key=lambda kv: kv[0]):
        yield prefix, group, arr
    for name, sub in sorted(group.groups(), key=lambda kv: kv[0]):
        yield from _arrays(sub, f"{prefix}/{name}" if prefix else name)


def _channels(arr: Any) -> list[str]:
    """Channel names of a frame array: its ``channels`` attribute, or the array name."""
    if arr.ndim == 4:
        names = list(arr.attrs.get("channels", []))
        return names if len(names) == arr.shape[1] else [f"c{i}" for i in range(arr.shape[1])]
    return [arr.basename]


def _frame(arr: Any, i: int, store: Path) -> np.ndarray:
    """Frame ``i`` as (C, H, W) (3-D arrays get C = 1)."""
    data = read_frames(arr, i, store)
    return data[None] if arr.ndim == 3 else data


def channel_stats(arr: Any, store: Path) -> list[dict[str, Any]]:
    """Per channel of a (frame, [channel,] y, x) array: min, max, mean and ``valid`` fraction
    over all frames (streamed one frame at a time); non-finite values are counted. ``valid`` is
    the fraction of non-zero pixels (0 = no surface / invalid), or of ids >= 0 for integer
    arrays (-1 = none)."""
    integer = np.issubdtype(arr.dtype, np.integer)
    names = _channels(arr)
    C = len(names)
    lo, hi = np.full(C, np.inf), np.full(C, -np.inf)
    total, nonzero, nonfinite = np.zeros(C), np.zeros(C), np.zeros(C)
    count = 0
    for i in range(arr.shape[0]):
        f = _frame(arr, i, store).reshape(C, -1).astype(np.float64)
        finite = np.isfinite(f)
        nonfinite += (~finite).sum(axis=1)
        g = np.where(finite, f, np.nan)
        with np.errstate(all="ignore"):
            lo = np.fmin(lo, np.nanmin(g, axis=1))
            hi = np.fmax(hi, np.nanmax(g, axis=1))
            total += np.nansum(g, axis=1)
        nonzero += ((f >= 0) if integer else (finite & (f != 0))).sum(axis=1)
        count += f.shape[1]
    return [{"channel": n, "min": float(lo[k]), "max": float(hi[k]),
             "mean": float(total[k] / max(count, 1)), "valid": float(nonzero[k] / max(count, 1)),
             "nonfinite": int(nonfinite[k])} for k, n in enumerate(names)]


def _short(value: Any, width: int = 96) -> str:
    """One-line rendering of an attribute value (large arrays summarised by shape)."""
    arr = None
    if isinstance(value, list) and value and isinstance(value[0], (list, int, float)):
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (ValueError, TypeError):
            arr = None
    if arr is not None and arr.ndim >= 2 and arr.size > 16:
        return f"array{list(arr.shape)} (min {arr.min():.4g}, max {arr.max():.4g})"
    if isinstance(value, dict):
        text = "{" + ", ".join(f"{k}: {_short(v, 30)}" for k, v in value.items()) + "}"
    else:
        text = repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def summarise(path: Path, out: Callable[[str], None] = print) -> None:
    """Print the summary of the store at ``path`` (see module docstring)."""
    root = open_group(path)
    out(f"store {path}")
    out("\ngroup / (root)")
    for k, v in sorted(root.attrs.items()):
        out(f"  @{k}: {_short(v)}")
    seen_groups: set[str] = {""}
    for gpath, group, arr in _arrays(root):
        if gpath not in seen_groups:
            seen_groups.add(gpath)
            out(f"\ngroup /{gpath}")
            for k, v in sorted(group.attrs.items()):
                out(f"  @{k}: {_short(v)}")
        dims = getattr(arr.metadata, "dimension_names", None)
        out(f"  array {arr.basename}: shape {list(arr.shape)} {arr.dtype} dims {list(dims or [])} "
            f"chunks {list(arr.chunks)} shards {list(arr.shards) if arr.shards else None}")
        for k, v in sorted(arr.attrs.items()):
            out(f"    @{k}: {_short(v)}")
        if arr.ndim in (3, 4) and arr.shape[0] > 0:
            out(f"    {'channel':<16} {'min':>11} {'max':>11} {'mean':>11} {'valid':>8}")
            for s in channel_stats(arr, path):
                bad = f"  ({s['nonfinite']} non-finite!)" if s["nonfinite"] else ""
                out(f"    {s['channel']:<16} {s['min']:>11.5g} {s['max']:>11.5g} {s['mean']:>11.5g} "
                    f"{100 * s['valid']:>7.2f}%{bad}")


# ----------------------------------------------------------------------------- previews
def _style(name: str, img: np.ndarray, dtype: Any) -> dict[str, Any]:
    """imshow/imsave colour settings for one channel image."""
    finite = img[np.isfinite(img)]
    nz = finite[finite != 0]
    if np.issubdtype(dtype, np.integer) or name.endswith("_id"):
        return {"cmap": "tab20", "vmin": -1, "vmax": max(float(finite.max()) if finite.size else 1, 1)}
    if nz.size == 0:
        return {"cmap": "gray", "vmin": 0.0, "vmax": 1.0}
    lo, hi = float(np.percentile(nz, 1)), float(np.percentile(nz, 99))
    if nz.min() < 0 < nz.max():
        m = max(abs(lo), abs(hi)) or 1.0
        return {"cmap": "RdBu_r", "vmin": -m, "vmax": m}
    if name in ("valid", "laser_valid", "mask") or set(np.unique(nz)) <= {1.0}:
        return {"cmap": "gray", "vmin": 0.0, "vmax": 1.0}
    return {"cmap": "viridis", "vmin": lo, "vmax": hi if hi > lo else lo + 1.0}


def export_frame(path: Path, frame: int, out_dir: Path) -> list[Path]:
    """Write PNG previews of ``frame`` of every frame array in the store; returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = open_group(path)
    written: list[Path] = []
    for gpath, _, arr in _arrays(root):
        if arr.ndim not in (3, 4):
            continue
        if not 0 <= frame < arr.shape[0]:
            raise StoreError(f"{path}/{arr.path}: frame {frame} out of range (0..{arr.shape[0] - 1})")
        data = _frame(arr, frame, path)
        names = _channels(arr)
        folder = Path(out_dir) / (gpath or "root") / arr.basename
        folder.mkdir(parents=True, exist_ok=True)
        styles = []
        for name, img in zip(names, data):
            st = _style(name, img.astype(np.float64), arr.dtype)
            styles.append(st)
            p = folder / f"{name}.png"
            plt.imsave(p, np.nan_to_num(img.astype(np.float64)), **st)
            written.append(p)
        for group_name in ("rgb", "mesh_rgb"):
            idx = [names.index(f"{group_name}.{ch}") for ch in "RGB" if f"{group_name}.{ch}" in names]
            if len(idx) == 3:
                p = folder / f"{group_name}.png"
                plt.imsave(p, np.clip(data[idx].transpose(1, 2, 0), 0, 1))
                written.append(p)
        cols = min(4, len(names))
        rows = -(-len(names) // cols)
        h, w = data.shape[-2:]
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.2 * rows * h / w + 0.6 * rows),
                                 squeeze=False)
        for ax in axes.ravel():
            ax.axis("off")
        for ax, name, img, st in zip(axes.ravel(), names, data, styles):
            im = ax.imshow(np.nan_to_num(img.astype(np.float64)), interpolation="nearest", **st)
            ax.set_title(name, fontsize=9)
            fig.colorbar(im, ax=ax, orientation="horizontal", fraction=0.05, pad=0.02)
        fig.suptitle(f"{path.name} /{gpath} {arr.basename} frame {frame}", fontsize=10)
        sheet = Path(out_dir) / (gpath or "root") / f"{arr.basename}.png"
        fig.savefig(sheet, dpi=90, bbox_inches="tight")
        plt.close(fig)
        written.append(sheet)
    return written


# ----------------------------------------------------------------------------- commands
def _add_inspect(sub: Any) -> None:
    p = sub.add_parser("inspect", help="summarise a project zarr store; optionally export PNGs")
    p.add_argument("path", type=Path, help="a .zarr store (features, stereo, gt, predictions)")
    p.add_argument("--export-frame", type=int, default=None, metavar="N",
                   help="write PNG previews of frame N")
    p.add_argument("--out", type=Path, default=None, help="folder for the previews")
    p.set_defaults(func=_inspect)


def _inspect(args: argparse.Namespace) -> int:
    if args.export_frame is not None and args.out is None:
        raise SystemExit("meshedup inspect: --export-frame needs --out DIR")
    summarise(args.path)
    if args.export_frame is not None:
        files = export_frame(args.path, args.export_frame, args.out)
        print(f"\nwrote {len(files)} previews of frame {args.export_frame} to {args.out}")
    return 0


def _add_kitti_raw(sub: Any) -> None:
    p = sub.add_parser("kitti-raw-to-odometry",
                       help="write a KITTI raw synced drive (a frame range) in the odometry layout")
    p.add_argument("drive", type=Path, help="<date>/<date>_drive_XXXX_sync folder")
    p.add_argument("out", type=Path, help="odometry root to write into (holds sequences/, poses/)")
    p.add_argument("--seq", required=True, help="sequence name to write, e.g. 13")
    p.add_argument("--first", type=int, default=0, help="first frame, raw numbering (default 0)")
    p.add_argument("--last", type=int, default=None, help="last frame, inclusive (default: the last)")
    p.add_argument("--calib-dir", type=Path, default=None,
                   help="folder of the calib_*.txt files (default: the drive folder's parent)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing sequence NAME")
    p.set_defaults(func=_kitti_raw_to_odometry)


def _kitti_raw_to_odometry(args: argparse.Namespace) -> int:
    from meshedup.io.kitti_raw import convert

    seq = convert(args.drive, args.out, args.seq, args.calib_dir, args.first, args.last,
                  overwrite=args.overwrite)
    print(f"wrote {len(seq)} frames of {args.drive} as sequence {args.seq} under {seq.root}")
    return 0


def _add_correct(sub: Any) -> None:
    from meshedup.apps.correct import WARN_SIGMA

    p = sub.add_parser(
        "correct", help="correct a camera reconstruction of your own with a trained model",
        description="Render the mesh's features along the cam2 trajectory, predict the "
        "inverse-depth error with MODEL, and write the corrected inverse depth (OUT/pred.zarr, "
        "OUT/exr/s<scale>/NNNNNN.exr), the re-fused corrected mesh (OUT/corrected.ply) and "
        "OUT/correct.json. Needs no laser and no truth. Settings (render backend, zfar, "
        "fusion voxel size, remesh.fill_max_px, device) come from --params; A from the model.")
    p.add_argument("model", type=Path, help="model.pt of the train stage (data/models/<fold>/model.pt)")
    p.add_argument("--mesh", type=Path, required=True, help="the camera mesh to correct (PLY)")
    cams = p.add_argument_group("cameras, in one of three formats (meshedup/io/cameras.py)")
    cams.add_argument("--calib", type=Path, default=None,
                      help="KITTI: odometry calib.txt (P0..P3, Tr; cam2 is the colour camera), with --poses")
    cams.add_argument("--poses", type=Path, default=None,
                      help="KITTI: poses file, one cam0 -> world row of 12 numbers per frame")
    cams.add_argument("--trajectory", type=Path, default=None,
                      help="Open3D PinholeCameraTrajectory JSON (world -> camera extrinsics); frames "
                      "match the images in name order")
    cams.add_argument("--colmap", type=Path, default=None,
                      help="COLMAP text model folder (cameras.txt, images.txt; PINHOLE, SIMPLE_PINHOLE "
                      "or undistorted OPENCV)")
    p.add_argument("--images", type=Path, required=True,
                   help="folder of the colour images (KITTI: image_2 with 000000.png.., one per pose)")
    p.add_argument("--out", type=Path, required=True, help="output folder (must not exist)")
    p.add_argument("--scale", type=float, default=None,
                   help="image scale of the virtual views (default: the model's training scale)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="params file (default params.yaml)")
    p.add_argument("-S", "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a params value, e.g. -S render.backend=raycast (repeatable)")
    p.add_argument("--warn-sigma", type=float, default=WARN_SIGMA, metavar="K",
                   help="warn when a feature channel's mean over the mesh's surface pixels lies "
                   f"more than K training standard deviations from the model's training mean "
                   f"(default {WARN_SIGMA:g})")
    p.add_argument("--domain", choices=["real", "synthetic"], default="real",
                   help="what the images are: real camera images (default) or the synthetic "
                   "generator's; a model trained on the other kind abstains (leaves the mesh as it is)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    p.set_defaults(func=_correct)


def _correct(args: argparse.Namespace) -> int:
    from meshedup.core.config import load_params
    from meshedup.apps.correct import describe, main as correct_main

    params = load_params(args.params, args.overrides)

    def warn(text: str) -> None:
        print(f"meshedup correct: warning: {text}", file=sys.stderr)

    summary = correct_main(args.model, args.mesh, args.images, args.out, params, calib=args.calib,
                           poses=args.poses, trajectory=args.trajectory, colmap=args.colmap,
                           scale=args.scale, warn_sigma=args.warn_sigma, overwrite=args.overwrite, warn=warn,
                           domain=args.domain)
    print(describe(summary, args.out))
    return 0


COMMANDS: list[Callable[[Any], None]] = [_add_inspect, _add_kitti_raw, _add_correct]
"""Subcommand registrars: each adds a parser with ``set_defaults(func=...)``."""


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="meshedup", description="Meshed Up: tools for the project's data")
    sub = ap.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    args = ap.parse_args(argv)
    try:
        return int(args.func(args))
    except (InputError, FileNotFoundError) as exc:  # bad input; anything else is a bug: traceback
        print(f"meshedup {args.command}: {exc}", file=sys.stderr)
        return 2
    except EnvironmentUnavailable as exc:
        print(f"meshedup {args.command}: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
