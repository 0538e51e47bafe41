"""Table rows of a real leave-one-out run with seeds (docs/kitti.md), from its data/eval.

    .venv/bin/python docs/scripts/seed_rows.py WORKSPACE FOLD[,FOLD...]

WORKSPACE: a checkout that ran the evaluation with ``seed_spread`` (data/eval/<fold>/details.json
and seeds.json; data/gt/<fold>.zarr for the share of laser surface the ground truth left out).
Per fold and scale: each seed's model on X (pooled RMSE / δ1) and its camera-surface δ1 (after
s), the camera-surface RMSE of the seeds against the uncorrected mesh's, the strongest reference,
inpainting, the uncorrected mesh, and the RMSE margin over the strongest reference per seed and
as mean ± sd (sd over seeds, n - 1).
"""
import json
import sys
from pathlib import Path

import numpy as np
import zarr

from _score import pair

WS, FOLDS = Path(sys.argv[1]), sys.argv[2].split(",")
print("| fold | scale | left out | seeds 0 · 1 · 2: X RMSE / δ1, s surface δ1 | surface RMSE (uncorrected) | "
      "strongest reference | inpainting | uncorrected (s surface δ1) | margin mean ± sd (per seed) |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
for fold in FOLDS:
    details = json.loads((WS / f"data/eval/{fold}/details.json").read_text())
    seeds = json.loads((WS / f"data/eval/{fold}/seeds.json").read_text())
    gt = zarr.open_group(str(WS / f"data/gt/{fold}.zarr"), mode="r")
    for grp in (g for g in details if g.startswith("s") and g in seeds):
        x, per = details[grp], seeds[grp]["per_seed"]
        ref = x["strongest_reference"]
        margins = [100 * (per[k]["rmse"] / x[ref]["pooled"]["rmse"] - 1) for k in sorted(per)]
        cells = " · ".join(f"{pair(per[k])} s{per[k]['surface_delta1']:.3f}"
                           for k in sorted(per))
        surf = " · ".join(f"{per[k]['surface_rmse']:.4f}" for k in sorted(per))
        base = x["sets"]["baseline"]["surface"]
        near = float(gt[grp].attrs.get("near_laser_fraction", 0.0))
        spread = f"{np.mean(margins):+.1f} ± {np.std(margins, ddof=1):.1f} %" if len(margins) > 1 else f"{margins[0]:+.1f} %"
        print(f"| {fold} | {grp[1:]} | {100 * near:.2f} % | {cells} | {surf} ({base['rmse']:.4f}) | "
              f"{ref} {pair(x[ref]['pooled'])} | {pair(x['inpaint']['pooled'])} | "
              f"{pair(x['baseline']['pooled'])} (s{base['delta1']:.3f}) | "
              f"{spread} ({', '.join(f'{m:+.1f}' for m in margins)}) |")
