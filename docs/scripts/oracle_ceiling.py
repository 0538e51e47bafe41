"""How much of the camera-surface error is smooth: oracle ceilings from the truth (docs/kitti.md).

    .venv/bin/python docs/scripts/oracle_ceiling.py WORKSPACE SEQ [SEQ ...] [--scale 0.25]

On the camera-surface pixels of X (ground-truth mask, laser and camera inverse depth both > 0) of
each held-out sequence, pooled RMSE in 1/m of the camera mesh corrected by:
  uncorrected   Δ* = 0
  network       the fold model's evaluated output (data/eval/<seq>/pred.zarr)
  constant      one number per frame, the median Δgt of that frame's pixels (an oracle)
  smooth σ      Δgt itself low-passed (normalised Gaussian over the frame's pixels, σ px): an
                oracle that knows the truth but only its smooth part
These read the answer: they are ceilings for what a correction of that kind could reach, never
results. The gap between "smooth σ" and the network says how much smooth error is left to learn;
what "smooth σ" leaves is error at finer scales than σ (laser noise included).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml
import zarr
from scipy.ndimage import gaussian_filter

from meshedup.core import store

SIGMAS = (16, 8, 4, 2)


def smooth(values: np.ndarray, valid: np.ndarray, sigma: float) -> np.ndarray:
    num = gaussian_filter(np.where(valid, values, 0.0), sigma, mode="constant")
    den = gaussian_filter(valid.astype(np.float64), sigma, mode="constant")
    return np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workspace", type=Path)
    ap.add_argument("seqs", nargs="+")
    ap.add_argument("--scale", default="0.25")
    args = ap.parse_args()
    grp = store.scale_group(float(args.scale))
    A = float(yaml.safe_load((args.workspace / "params.yaml").read_text())["data"]["A"])
    names = ["uncorrected", "network", "constant"] + [f"smooth {s}" for s in SIGMAS]
    print(f"camera-surface pixels of X, pooled RMSE (1/m) at scale {args.scale}; ratio to uncorrected")
    print("| sequence | pixels | " + " | ".join(names) + " |")
    print("|" + " --- |" * (len(names) + 2))
    for seq in args.seqs:
        ws = args.workspace / "data"
        feats = zarr.open_group(ws / "features" / f"{seq}.zarr", mode="r")[grp]["features"]
        channels = list(feats.attrs["channels"])
        gt = zarr.open_group(ws / "gt" / f"{seq}.zarr", mode="r")[grp]
        pred = zarr.open_group(ws / "eval" / seq / "pred.zarr", mode="r")[grp]["invdepth"]
        ic, il = channels.index("invdepth"), channels.index("laser_invdepth")
        sq = {n: 0.0 for n in names}
        count = 0
        for f in range(feats.shape[0]):
            x = np.asarray(feats[f, [ic, il]], dtype=np.float64)
            inv_c, inv_l = x[0], x[1]
            valid = (np.asarray(gt["mask"][f]) > 0) & (inv_l > 0) & (inv_c > 0)
            if not valid.any():
                continue
            d = np.asarray(gt["delta"][f], dtype=np.float64)
            est = {"uncorrected": inv_c, "network": np.asarray(pred[f], dtype=np.float64),
                   "constant": inv_c - np.median(d[valid])}
            for s in SIGMAS:
                est[f"smooth {s}"] = inv_c - smooth(d, valid, s)
            for n in names:
                sq[n] += float(((est[n] - inv_l)[valid] ** 2).sum())
            count += int(valid.sum())
        rmse = {n: np.sqrt(sq[n] / count) / A for n in names}
        print(f"| {seq} | {count} | " + " | ".join(
            f"{rmse[n]:.4f} ({rmse[n] / rmse['uncorrected']:.2f})" for n in names) + " |")


if __name__ == "__main__":
    main()
