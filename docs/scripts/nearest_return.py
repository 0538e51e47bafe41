"""The nearest Velodyne return in image_2 per sequence, and the rule's threshold (docs/kitti.md).

    .venv/bin/python docs/scripts/nearest_return.py WORKSPACE SEQ[,SEQ...] [overrides]

WORKSPACE: a checkout whose data stages ran (data/raw/<seq>). Prints, per sequence, what
``data.laser_support: nearest_return`` makes of it (meshedup.targets.groundtruth.nearest_return):
the nearest return with range >= fusion.laser_min_depth that lands in image_2, its frame, and the
depth below which laser-mesh surfaces are no target (less fusion.voxel_length).
"""
import sys
from pathlib import Path

from meshedup.core.config import load_params
from meshedup.io.kitti import open_raw
from meshedup.targets.groundtruth import nearest_return

WS, SEQS = Path(sys.argv[1]), sys.argv[2].split(",")
p = load_params(WS / "params.yaml", sys.argv[3:])
print("| sequence | frames | nearest return in image_2 (m) | its frame | targets from (m) |")
print("| --- | --- | --- | --- | --- |")
for name in SEQS:
    seq = open_raw(WS / "data/raw" / name)
    depth, frame = nearest_return(seq, p.fusion.laser_min_depth)
    print(f"| {name} | {len(seq)} | {depth:.2f} | {frame} | {depth - p.fusion.voxel_length:.2f} |", flush=True)
