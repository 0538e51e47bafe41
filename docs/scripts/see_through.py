"""Where the laser mesh passes behind a surface the laser itself measured (docs/kitti.md).

    .venv/bin/python docs/scripts/see_through.py WORKSPACE SEQ[,SEQ...] [--scale S] [--tol T] [overrides]
    .venv/bin/python docs/scripts/see_through.py WORKSPACE SEQS --score OUT --folds FOLDS [--retrain]

WORKSPACE: a checkout whose data stages ran (data/raw, data/features, data/gt of each SEQ).
A fence, foliage or a thin pole lets part of the laser's beams through: the laser mesh, fused
from many scans, often closes behind it, while the cameras see the structure. There the
target Δgt = A/d_c - A/d_l says the camera mesh is wrong where it is right. This probe reads
only the sequence's own sensors and meshes (no model, no truth): per frame it projects the
frame's own Velodyne returns (range >= fusion.laser_min_depth, the returns the laser mesh is
fused from) into image_2 at the render scale, and on the camera surface of X (a target pixel
where the camera mesh has a surface) counts

- *in front*: the laser mesh lies beyond the δ1 ratio (evaluate.thresholds[0]) behind the camera
  surface, d_l > 1.25 d_c (the camera is nearer than the laser mesh says);
- *seen by the laser*: of those, the pixels where a return of that same scan lies within
  ``tol`` (relative) of the camera's depth d_c: the laser measured a surface where the camera
  mesh has one, and its mesh passes behind it;
- *at its mesh*: of those, the pixels with a return within ``tol`` of the laser mesh's depth and
  none at the camera's: the laser measured what its mesh says, the camera surface is in free
  space (a camera error, what a corrector is for);
- *any return*: pixels of the camera surface with any return at all (the scan's coverage at
  this scale, to read the shares against).

It prints the shares of the camera surface's pixels and of its squared error (uncorrected,
Δgt² pooled over the sequence) in each set. A bound on what a see-through rule could move, not
a rule: the returns are sparse (64 beams), so pixels no beam crossed are counted as not seen.

With ``--score OUT --folds F`` the seen pixels are left out of copies of the gt stores
(OUT/gt, every SEQ, at every evaluate.scales scale) and each fold's shipped model is scored on
them by the evaluation's harness (evaluate_fold): the scoring rule alone, as the models were
trained on the unmasked targets. With ``--retrain`` each fold's model is trained anew on its
training sequences' masked stores first (OUT/models/<fold>), so its targets follow the rule too.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.io.kitti import open_raw
from meshedup.render.camera import scale_intrinsics

ap = argparse.ArgumentParser()
ap.add_argument("workspace", type=Path)
ap.add_argument("seqs")
ap.add_argument("--scale", type=float, default=0.25)
ap.add_argument("--tol", type=float, default=0.1, help="relative depth tolerance of a return to d_c")
ap.add_argument("--score", type=Path, help="OUT: also score each fold of --folds without the seen pixels")
ap.add_argument("--folds", default="", help="folds to score (with --score)")
ap.add_argument("--retrain", action="store_true", help="with --score: train each fold's model anew on "
                "its training sequences' masked stores (the workspace's params) before scoring it")
args, over = ap.parse_known_args()
WS = args.workspace
p = load_params(WS / "params.yaml", over)
ratio = float(p.evaluate.thresholds[0])
A = float(p.data.A)


def returns_in_view(seq, i, Ks, w, h):
    """Pixel (row, col) and depth (cam2 z, m) of frame i's returns in image_2 at the scale."""
    P2, T = seq.calib.P[2], seq.calib.T_cam0_velo
    pts = np.asarray(seq.velodyne(i)[:, :3], np.float64)
    pts = pts[np.einsum("ij,ij->i", pts, pts) >= p.fusion.laser_min_depth ** 2]
    cam0 = pts @ T[:3, :3].T + T[:3, 3]
    uvw = cam0 @ P2[:, :3].T + P2[:, 3]          # image_2 pixels (full size) times depth
    z = uvw[:, 2]
    front = z > 1e-6
    u_full, v_full, z = uvw[front, 0] / z[front], uvw[front, 1] / z[front], z[front]
    K = np.asarray(P2[:3, :3], np.float64)
    # full-size pixel -> scaled pixel: u' = (u + 0.5) sx - 0.5 (meshedup.render.camera)
    sx, sy = Ks[0, 0] / K[0, 0], Ks[1, 1] / K[1, 1]
    u = np.rint((u_full + 0.5) * sx - 0.5).astype(int)
    v = np.rint((v_full + 0.5) * sy - 0.5).astype(int)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return v[inside], u[inside], z[inside]


def see_through(name, scale):
    """Counts, squared errors and the *seen* mask ``(n, h, w)`` of sequence ``name`` at ``scale``."""
    seq = open_raw(WS / "data/raw" / name)
    fpath, gpath, grp = WS / f"data/features/{name}.zarr", WS / f"data/gt/{name}.zarr", store.scale_group(scale)
    feats = store.open_group(fpath)[grp]["features"]
    gt = store.open_group(gpath)[grp]
    idx = store.channel_index(feats, ("invdepth", "valid", "laser_invdepth"), fpath)
    n, _, h, w = feats.shape
    if n != len(seq):
        sys.exit(f"{fpath}: {n} frames, {WS / 'data/raw' / name}: {len(seq)}")
    Ks, _, _ = scale_intrinsics(np.asarray(seq.calib.P[2][:3, :3]), *seq.image_size, scale)
    counts = dict(surface=0, any=0, front=0, seen=0, confirmed=0)
    err = dict(surface=0.0, front=0.0, seen=0.0, confirmed=0.0)
    seen_all = np.zeros((n, h, w), bool)
    for i in range(n):
        inv, val, linv = (np.asarray(feats[i, k]) for k in idx)
        mask = np.asarray(gt["mask"][i]) > 0
        delta = np.asarray(gt["delta"][i], np.float64)
        surf = mask & (val > 0.5) & (inv > 0)
        d_c = np.where(surf, A / np.where(inv > 0, inv, 1), 0.0)
        d_l = np.where(linv > 0, A / np.where(linv > 0, linv, 1), np.inf)
        front = surf & (d_l > ratio * d_c)
        r, c, z = returns_in_view(seq, i, Ks, w, h)
        any_ret = np.zeros((h, w), bool)
        any_ret[r, c] = True
        on = surf[r, c]
        near = on & (np.abs(z - d_c[r, c]) <= args.tol * d_c[r, c])
        seen_px = np.zeros((h, w), bool)
        seen_px[r[near], c[near]] = True
        seen = front & seen_px
        at_l = on & (np.abs(z - d_l[r, c]) <= args.tol * d_l[r, c])  # a return at the laser mesh
        conf_px = np.zeros((h, w), bool)
        conf_px[r[at_l], c[at_l]] = True
        confirmed = front & conf_px & ~seen_px
        seen_all[i] = seen
        for k, m in (("surface", surf), ("any", surf & any_ret), ("front", front), ("seen", seen),
                     ("confirmed", confirmed)):
            counts[k] += int(m.sum())
        for k, m in (("surface", surf), ("front", front), ("seen", seen), ("confirmed", confirmed)):
            err[k] += float((delta[m] ** 2).sum())
    return counts, err, seen_all


print(f"δ1 ratio {ratio}, a return within {args.tol:.0%} of the camera's depth")
print("| sequence | scale | frames | camera surface of X (px) | with any return | in front (d_l > 1.25 d_c) | "
      "in front, seen by the laser | in front, the laser's return at its mesh | share of the surface's squared "
      "error (in front · seen · at its mesh) |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
seen_masks = {}
for name in args.seqs.split(","):
    for scale in (p.evaluate.scales if args.score else [args.scale]):
        counts, err, seen_masks[name, scale] = see_through(name, scale)
        s, e = max(counts["surface"], 1), max(err["surface"], 1e-30)
        print(f"| {name} | {scale} | {len(seen_masks[name, scale])} | {counts['surface']} | {counts['any'] / s:.1%} | "
              f"{counts['front'] / s:.2%} | {counts['seen'] / s:.2%} | {counts['confirmed'] / s:.2%} | "
              f"{err['front'] / e:.1%} · {err['seen'] / e:.1%} · {err['confirmed'] / e:.1%} |",
              flush=True)

if args.score:  # the folds scored (and with --retrain trained) without the seen pixels
    import shutil

    import zarr

    from _score import MASKED_HEADER, masked_fold, masked_row

    out, shares = args.score, {}
    for name in args.seqs.split(","):  # every sequence's gt store, masked
        gs = out / "gt" / f"{name}.zarr"
        shutil.rmtree(gs, ignore_errors=True)
        shutil.copytree(WS / "data/gt" / f"{name}.zarr", gs)
        gt = zarr.open_group(gs, mode="r+")
        for scale in p.evaluate.scales:
            grp = store.scale_group(scale)
            mask = np.asarray(gt[grp]["mask"])
            shares[name, grp] = seen_masks[name, scale].sum() / max(int((mask > 0).sum()), 1)
            gt[grp]["mask"][...] = np.where(seen_masks[name, scale], 0, mask).astype(mask.dtype)
    print("\n" + MASKED_HEADER)
    for fold in args.folds.split(","):
        r = masked_fold(p, WS, out, fold, args.retrain)
        for scale in p.evaluate.scales:
            grp = store.scale_group(scale)
            print(masked_row(fold, scale, shares[fold, grp], r[grp]), flush=True)
