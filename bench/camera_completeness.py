"""Camera-mesh completeness and accuracy against the laser from feature stores (not a test).

For one or more feature stores (``data/features/<seq>.zarr``, or a render run's output), pooled
over their frames at one scale, on the laser-surface pixels X (the ground-truth mask):

- ``completeness``: share of X where the camera mesh has a surface;
- ``surface_delta1``: δ1 (``evaluate.thresholds[0]``) of the camera surface against the laser there;
- ``baseline_delta1``: δ1 on all of X with holes at the far plane ``A / render.zfar``, as the
  ``evaluate`` stage's ``baseline``.

Usage: ``python bench/camera_completeness.py FEATURES.zarr [...] [--scale S]`` (default
``train.scale``; prints JSON).
The README's "Camera-mesh completeness" table was measured with it (after
``python -m pipeline.render RAW FUSED OUT.zarr EXR 'render.scales=[0.25]' render.write_exr=false``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.depth.metrics import depth_ratio


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("features", type=Path, nargs="+", help="feature stores (zarr)")
    ap.add_argument("--scale", type=float, default=None, help="scale group to score (default train.scale)")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    args = ap.parse_args()
    p = load_params(args.params, [])
    thr = float(p.evaluate.thresholds[0])
    scale = p.train.scale if args.scale is None else args.scale
    n_x = n_s = hit_s = hit_b = 0
    for path in args.features:
        g = store.open_group(path)[store.scale_group(scale)]
        arr = g["features"]
        A = float(g.attrs["A"])
        idx = store.channel_index(arr, ["invdepth", "laser_invdepth", "valid", "laser_valid"], path)
        b = store.read_frames(arr, (slice(None), idx), path).astype(np.float64)
        inv, linv, val, lval = (b[:, i] for i in range(4))
        x = (lval > 0.5) & (linv > 0)
        s = x & (val > 0.5) & (inv > 0)
        base = np.where(s, inv, A / float(p.render.zfar))
        n_x += int(x.sum())
        n_s += int(s.sum())
        hit_s += int((depth_ratio(inv[s], linv[s]) < thr).sum())
        hit_b += int((depth_ratio(base[x], linv[x]) < thr).sum())
    print(json.dumps({"laser_pixels": n_x, "completeness": n_s / n_x,
                      "surface_delta1": hit_s / max(n_s, 1), "baseline_delta1": hit_b / n_x}))


if __name__ == "__main__":
    main()
