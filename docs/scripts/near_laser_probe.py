"""The real folds scored with laser surfaces nearer than NEAR m left out of X (docs/kitti.md).

    .venv/bin/python docs/scripts/near_laser_probe.py NEAR WORKSPACE OUT 13a,13b,09,04 [--retrain] [overrides]

WORKSPACE: a checkout that ran the real leave-one-out (its params.yaml as that run applied it,
data/features, data/gt, data/models). Copies each fold's ground-truth store to OUT/gt, drops from
its mask the pixels whose laser inverse depth is above A/NEAR (a laser surface nearer than NEAR
m: about the nearest Velodyne return that projects into the image on these drives, 2.35-3.66 m
by docs/scripts/nearest_return.py, so the laser mesh there is a fusion artefact, mostly a car
that drove ahead; data.laser_support=nearest_return is the stages' rule, per sequence), and scores the fold's shipped
model with the harness (evaluate_fold) on those stores. The shipped models were trained on the
unmasked targets: that measures the scoring rule alone. With --retrain each fold's model is
trained anew (the workspace's params, seed included) on its training sequences' masked stores
(OUT/models/<fold>), so the targets follow the rule too. Prints one row per fold and scale.
"""
import shutil
import sys
from pathlib import Path

import numpy as np
import zarr

from meshedup.core import store
from meshedup.core.config import load_params, training_sequences

from _score import MASKED_HEADER, masked_fold, masked_row

RETRAIN = "--retrain" in sys.argv
sys.argv = [a for a in sys.argv if a != "--retrain"]
NEAR, WS, OUT, FOLDS = float(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4].split(",")
p = load_params(WS / "params.yaml", sys.argv[5:])
A = float(p.data.A)
print(MASKED_HEADER)


def masked_store(seq: str) -> dict[str, float]:
    """OUT/gt/<seq>.zarr: the workspace's gt store without the near laser pixels; their share of X."""
    fs, gs = WS / "data/features" / f"{seq}.zarr", OUT / "gt" / f"{seq}.zarr"
    shutil.rmtree(gs, ignore_errors=True)
    shutil.copytree(WS / "data/gt" / f"{seq}.zarr", gs)
    feats, gt = zarr.open_group(fs, mode="r"), zarr.open_group(gs, mode="r+")
    share = {}
    for s in p.evaluate.scales:
        grp = store.scale_group(s)
        F = feats[grp]["features"]
        inv_l = np.asarray(F[:, list(F.attrs["channels"]).index("laser_invdepth")])
        mask = np.asarray(gt[grp]["mask"])
        near = (inv_l > A / NEAR) & (mask > 0)
        share[grp] = near.sum() / max(int((mask > 0).sum()), 1)
        gt[grp]["mask"][...] = np.where(near, 0, mask).astype(mask.dtype)
    return share


shares = {seq: masked_store(seq) for seq in training_sequences(p)}  # every fold's training set
for fold in FOLDS:
    r = masked_fold(p, WS, OUT, fold, RETRAIN)
    for grp, share in shares[fold].items():
        print(masked_row(fold, grp[1:], share, r[grp]), flush=True)
