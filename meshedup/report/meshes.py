"""The mesh section of ``report.md``: per fold, the scores of ``remesh@<fold>``
(``data/corrected/<fold>/metrics.json``, :mod:`meshedup.eval.remesh`) as a table, and the mesh bar's
goal checked per fold (corrected F at the middle threshold above the camera mesh's, the
control's and the reference's; corrected median accuracy not worse than the camera mesh's)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from meshedup.core.store import StoreError

LABELS = {"camera": "Camera mesh (stereo TSDF)", "control": "Control: camera depth re-fused, uncorrected",
          "reference": "Reference filler re-fused", "corrected": "**CNN corrected, re-fused**",
          "laser": "Laser mesh"}
"""Row labels, in table order."""


def load(root: Path, folds: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``{fold: metrics}`` from ``root/<fold>/metrics.json``; StoreError naming a missing or
    unreadable file."""
    out = {}
    for f in folds:
        p = Path(root) / f / "metrics.json"
        try:
            out[f] = json.loads(p.read_text())
        except FileNotFoundError as exc:
            raise StoreError(f"{p}: not found (run the remesh@{f} stage)") from exc
        except json.JSONDecodeError as exc:
            raise StoreError(f"{p}: not valid JSON ({exc})") from exc
        if "meshes" not in out[f] or "taus" not in out[f]:
            raise StoreError(f"{p}: no 'meshes'/'taus' (not a remesh metrics file)")
    return out


def _pct(n: Any, d: Any) -> str:
    return "" if n is None or not d else f"{100 * n / d:.1f} %"


def goal(m: Mapping[str, Any]) -> dict[str, Any]:
    """The mesh bar on one fold: F at the middle threshold of the corrected mesh above the
    camera's, the control's and the reference's, and its median accuracy not worse than the
    camera mesh's."""
    taus = [f"{t:g}" for t in m["taus"]]
    tau = taus[len(taus) // 2]
    rows = m["meshes"]
    f = {k: rows[k]["fscore"][tau]["f"] for k in ("camera", "control", "reference", "corrected") if k in rows}
    beats = {k: f["corrected"] > f[k] for k in ("camera", "control", "reference") if k in f}
    acc_ok = rows["corrected"]["accuracy_median"] <= rows["camera"]["accuracy_median"]
    return {"tau": tau, "f": f, "f_beats": beats, "accuracy_not_worse": acc_ok,
            "met": all(beats.values()) and acc_ok}


def markdown(meshes: Mapping[str, Mapping[str, Any]], figures: Mapping[str, str]) -> list[str]:
    """Report lines: the mesh table per fold, the goal check, the pictures."""
    first = next(iter(meshes.values()))
    taus = [f"{t:g}" for t in first["taus"]]
    surf = {m["reference_surface"] for m in meshes.values()}
    against = "the true scene (`truth.ply`)" if surf == {"truth"} else (
        "the **laser mesh** (no true scene: real data; this is agreement with the laser, not accuracy)"
        if surf == {"laser"} else "the true scene or, where none, the laser mesh (column 'vs')")
    L = ["## Meshes: re-fusion of the corrected depth", "",
         f"Each held-out sequence's inverse depth at scale {first['scale']:g} re-fused along the virtual "
         f"cameras (TSDF, camera-mesh settings), scored against {against}. Accuracy: distance of "
         "surface samples of the mesh to the reference (median / p90, m); completeness: fraction of "
         "the reference seen by the cameras within range lying within "
         f"{first['meshes']['camera']['completeness_tol']:g} m of the mesh; Chamfer: mean of both "
         "directions' mean distances (m); F at τ: Tanks-and-Temples F-score (surface sampled every "
         f"{first['sample_spacing']:g} m). A hole pixel is integrated only where the filler / "
         f"corrector claims a surface within {first['fill_max_px']:g} px of a camera-surface pixel "
         "(no laser, no truth); 'holes integrated' = share of the camera-hole pixels re-fused, "
         "'of them no true surface' = how much of that is sky / empty space (synthetic only).", ""]
    head = (["Fold", "vs", "Mesh", "accuracy median / p90 (m)", "completeness", "Chamfer (m)"]
            + [f"F@{t} m" for t in taus] + ["holes integrated", "of them no true surface"])
    L += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for fold, m in meshes.items():
        for k in [k for k in LABELS if k in m["meshes"]] + [k for k in m["meshes"] if k not in LABELS]:
            r = m["meshes"][k]
            cells = [fold, m["reference_surface"], LABELS.get(k, k),
                     f"{r['accuracy_median']:.3f} / {r['accuracy_p90']:.2f}", f"{r['completeness']:.3f}",
                     f"{r['chamfer']:.3f}"] + [f"{r['fscore'][t]['f']:.3f}" for t in taus]
            cells += [_pct(r.get("hole_pixels_integrated"), r.get("hole_pixels")),
                      _pct(r.get("hole_pixels_integrated_no_true_surface"), r.get("hole_pixels_integrated"))]
            if k == "reference" and r.get("filler"):
                cells[2] += f" ({r['filler']})"
            L.append("| " + " | ".join(cells) + " |")
    L += [""]
    checks = {f: goal(m) for f, m in meshes.items()}
    for f, g in checks.items():
        beat = ", ".join(f"{k} {'yes' if v else '**no**'}" for k, v in g["f_beats"].items())
        L.append(f"- Fold {f}: corrected F@{g['tau']} m {g['f']['corrected']:.3f} above: {beat}; median "
                 f"accuracy not worse than the camera mesh: {'yes' if g['accuracy_not_worse'] else '**no**'}"
                 f" — goal {'met' if g['met'] else '**not met**'}.")
    L += [""]
    for f, p in figures.items():
        L += [f"Fold {f}, distance of each mesh's surface to the reference (top view):", "", f"![mesh errors {f}]({p})", ""]
    return L
