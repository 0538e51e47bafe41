"""`meshedup correct` on a real drive, as documented in docs/correct.md ("Correcting a real drive").

Run from the repository root, with the venv active, after the real leave-one-out experiment
(docs/kitti.md) has left its outputs in the workspace::

    python docs/scripts/correct_real.py 13b /tmp/correct-real [--model data/models/13b/model.pt]

For fold FOLD it corrects the fold's own camera mesh (``data/fused/FOLD/camera.ply``) with a
model that never saw that sequence (default: the fold's model, trained on the other real
sequences), through the command a user types, timed with its peak memory; then scores the input
camera mesh and ``corrected.ply`` against the laser mesh (``data/fused/FOLD/laser.ply``) where the
cameras see it, with the remesh stage's metrics (meshedup/eval/mesh_metrics.py: F at
``remesh.taus``, accuracy, completeness). Prints a table and writes ``OUT/FOLD/scores.json``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("fold")
    ap.add_argument("out", type=Path)
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("-S", dest="overrides", action="append", default=["fusion.camera_sdf_trunc=1.5"],
                    help="params overrides for meshedup correct (default: the real runs' camera truncation)")
    args = ap.parse_args()
    f = args.fold
    raw = Path("data/raw") / f / "dataset"
    model = args.model or Path("data/models") / f / "model.pt"
    out = args.out / f
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = ["meshedup", "correct", str(model), "--mesh", f"data/fused/{f}/camera.ply",
           "--calib", str(raw / "sequences" / f / "calib.txt"), "--poses", str(raw / "poses" / f"{f}.txt"),
           "--images", str(raw / "sequences" / f / "image_2"), "--out", str(out), "--overwrite",
           *[a for o in args.overrides for a in ("-S", o)]]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    wall = time.perf_counter() - t0
    peak_gib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2 ** 20

    from meshedup.core import store
    from meshedup.core.config import load_params
    from meshedup.eval import mesh_metrics as mm
    from meshedup.eval.remesh import load_mesh
    from meshedup.recon import quality as q

    params = load_params("params.yaml", args.overrides)
    summary = json.loads((out / "correct.json").read_text())
    g = store.open_group(out / "pred.zarr", store.scale_group(summary["scale"]))
    cams = q.CameraGeometry(K=np.asarray(g.attrs["K"]), width=int(g.attrs["width"]),
                            height=int(g.attrs["height"]), poses=np.asarray(g.attrs["poses"]))
    laser = load_mesh(Path("data/fused") / f / "laser.ply")
    scene = q.scene_of(laser)
    pts = q.visible_truth(q.true_depths(scene, cams, 1), cams, params.stereo.min_depth,
                          params.fusion.depth_max, 1, params.remesh.sample_spacing)
    r = params.remesh
    rows = {}
    for name, path in (("input camera mesh", Path("data/fused") / f / "camera.ply"),
                       ("corrected", out / "corrected.ply")):
        m, _, _ = mm.compare(load_mesh(path), scene, pts, r.taus, params.fusion.completeness_tol,
                             r.sample_spacing, r.seed, what=name)
        rows[name] = m
    px = summary["pixels"]
    result = {"fold": f, "model": str(model), "model_card": summary["model"], "frames": summary["frames"],
              "scale": summary["scale"], "wall_s": wall, "s_per_frame": wall / summary["frames"],
              "peak_rss_gib": peak_gib, "applied_share": px["applied_pixels"] / (px["applied_pixels"] + px["abstained_pixels"]),
              "scores_vs_laser": rows}
    (out / "scores.json").write_text(json.dumps(result, indent=1))
    print(f"fold {f}: {summary['frames']} frames at {summary['scale']:g} in {wall:.1f} s "
          f"({wall / summary['frames']:.2f} s/frame incl. start-up and re-fusion), peak RSS {peak_gib:.2f} GiB; "
          f"gate k {summary['model']['gate_k']}, correction applied on {result['applied_share']:.1%} of pixels")
    taus = [mm.tau_key(t) for t in r.taus]
    print("| mesh | " + " | ".join(f"F@{t} m" for t in taus) + " | accuracy median (m) | completeness |")
    print("| --- |" + " --- |" * (len(taus) + 2))
    for name, m in rows.items():
        print(f"| {name} | " + " | ".join(f"{m['fscore'][t]['f']:.3f}" for t in taus)
              + f" | {m['accuracy_median']:.3f} | {m['completeness']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
