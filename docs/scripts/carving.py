"""What free-space carving removed, per sequence and mesh (docs/kitti.md, "Free-space carving").

    .venv/bin/python docs/scripts/carving.py WORKSPACE SEQ[,SEQ...] [BASE_WORKSPACE]

WORKSPACE: a checkout whose fuse stages ran with ``fusion.carve_views`` > 0. Prints, per sequence
and mesh, the vertices kept and carved (report.json's ``vertices_carved``) and, where the fuse
report has a ``quality`` section (synthetic data: accuracy and completeness against the true
scene), those figures; with BASE_WORKSPACE (the same sequences fused without carving) its
quality figures beside them.
"""
import json
import sys
from pathlib import Path

WS, SEQS = Path(sys.argv[1]), sys.argv[2].split(",")
BASE = Path(sys.argv[3]) if len(sys.argv) > 3 else None
Q = ("accuracy_mean", "accuracy_median", "accuracy_p90", "completeness")


def report(ws: Path, seq: str) -> dict:
    return json.loads((ws / "data/fused" / seq / "report.json").read_text())


def quality(r: dict, mesh: str) -> str:
    q = r["quality"].get(mesh)
    return " / ".join(f"{q[k]:.4f}" for k in Q) if q else "—"


print("| sequence | mesh | vertices kept | carved | share | accuracy mean / median / p90 (m), completeness"
      + (" | without carving" if BASE else "") + " |")
print("| --- | --- | --- | --- | --- | ---" + (" | ---" if BASE else "") + " |")
for seq in SEQS:
    r = report(WS, seq)
    b = report(BASE, seq) if BASE else None
    for mesh in ("camera", "laser"):
        kept, cut = r[mesh]["vertices"], r[mesh]["vertices_carved"]
        row = f"| {seq} | {mesh} | {kept} | {cut} | {cut / (kept + cut):.2%} | {quality(r, mesh)}"
        print(row + (f" | {quality(b, mesh)}" if b else "") + " |")
