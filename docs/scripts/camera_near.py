"""Camera-mesh surfaces nearer than the stereo can measure, per sequence (docs/kitti.md).

    .venv/bin/python docs/scripts/camera_near.py WORKSPACE SEQ[,SEQ...] [overrides]

WORKSPACE: a checkout whose render and groundtruth stages ran with ``render.camera_near: none``.
Prints, per sequence at scale 0.25, the near plane ``render.camera_near: stereo_range`` would
clip the camera mesh at (meshedup.render.sequence.camera_znear) and, of the camera surface on X
(laser target and camera surface), the share nearer than that plane, its share of the squared
Δgt, and the inverse-depth RMSE there and elsewhere.
"""
import sys
from pathlib import Path

import numpy as np
import zarr

from meshedup.core.channels import CHANNELS
from meshedup.core.config import load_params
from meshedup.io.kitti import open_raw
from meshedup.render.sequence import camera_znear

WS, SEQS = Path(sys.argv[1]), sys.argv[2].split(",")
p = load_params(WS / "params.yaml", ["render.camera_near=stereo_range", *sys.argv[3:]])
print("| sequence | frames | near plane (m) | camera surface nearer | its share of the squared error | RMSE there | RMSE elsewhere |")
print("| --- | --- | --- | --- | --- | --- | --- |")
for name in SEQS:
    seq = open_raw(WS / "data/raw" / name)
    z = camera_znear(p, float(seq.calib.K(2)[0, 0]), seq.calib.baseline)
    feats = zarr.open_group(str(WS / f"data/features/{name}.zarr"), mode="r")["s0.25/features"]
    gt = zarr.open_group(str(WS / f"data/gt/{name}.zarr"), mode="r")["s0.25"]
    near = sq_near = sq_far = n_surf = 0.0
    for i in range(feats.shape[0]):
        f = feats[i]
        surf = (gt["mask"][i] > 0) & (f[CHANNELS.index("valid")] > 0.5)
        d2 = gt["delta"][i].astype(np.float64) ** 2
        is_near = surf & (f[CHANNELS.index("invdepth")] > p.data.A / z)
        near, n_surf = near + is_near.sum(), n_surf + surf.sum()
        sq_near, sq_far = sq_near + d2[is_near].sum(), sq_far + d2[surf & ~is_near].sum()
    print(f"| {name} | {feats.shape[0]} | {z:.2f} | {near / n_surf:.2%} | {sq_near / (sq_near + sq_far):.1%} "
          f"| {np.sqrt(sq_near / max(near, 1)):.4f} | {np.sqrt(sq_far / (n_surf - near)):.4f} |", flush=True)
