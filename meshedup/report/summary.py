"""Summary over the leave-one-out folds: ``metrics.json``, ``report.md`` and figures.

Reads ``<eval_root>/<fold>/{details.json, timing.json, figures/}`` for every fold in
``params.folds`` (required) and ``<eval_root>/<fold>_reduced/details.json`` (the fine-tuned
reduced model of Table II; optional, reported as "not run" when absent). The mean over folds is
the arithmetic mean of each fold's pooled metric, as the paper's "Mean" rows (e.g. its baseline
RMSE 0.051 = mean of 0.079, 0.040, 0.033). Split k is the k-th fold of ``params.folds``
(the paper's split 1, 2, 3 hold out sequence 06, 05, 00).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from meshedup.core import store

from meshedup.eval import figures as viz
from meshedup.core.config import Params, sequence_input, training_sequences
from meshedup.eval.evaluate import correctors, headline, scale_keys
from meshedup.depth.scoring import LASER_NAME
from meshedup.depth.shift import LEARNT_REFERENCES
from meshedup.eval.seeds import headline_seeds
from meshedup.core.store import StoreError

TABLE_KEYS = ("rmse", "delta1", "delta2", "delta3")
KITTI_KEYS = ("abs_rel", "sq_rel", "rmse_m", "rmse_log")

PAPER_TABLE1 = {"baseline": (0.051, 0.799, 0.844, 0.870), "corrected": (0.046, 0.815, 0.874, 0.905)}
"""The paper's Table I on KITTI-VO (RMSE in 1/m, δ1, δ2, δ3): BOR2G baseline and its CNN."""

PAPER_SPLITS = {
    0.25: {"baseline": [(0.079, 0.682, 0.717, 0.742), (0.040, 0.847, 0.898, 0.926), (0.033, 0.870, 0.918, 0.943),
                        (0.051, 0.799, 0.844, 0.870)],
           "corrected": [(0.075, 0.719, 0.773, 0.807), (0.034, 0.859, 0.919, 0.949), (0.029, 0.868, 0.929, 0.959),
                         (0.046, 0.815, 0.874, 0.905)]},
    0.5: {"baseline": [(0.080, 0.671, 0.707, 0.733), (0.040, 0.840, 0.894, 0.924), (0.034, 0.866, 0.915, 0.941),
                       (0.051, 0.792, 0.839, 0.866)],
          "corrected": [(0.076, 0.710, 0.765, 0.799), (0.034, 0.859, 0.921, 0.953), (0.028, 0.875, 0.934, 0.961),
                        (0.046, 0.815, 0.873, 0.904)]},
}
"""The paper's detailed per-split table (single-view CNN; rows split 1, 2, 3, mean)."""

PAPER_TABLE2 = {"all_features": 0.815, "reduced_without_finetune": 0.806, "reduced_finetuned": 0.807}
"""The paper's Table II (δ1)."""

PAPER_MS_PER_FRAME = 72.0
"""The paper's inference time per half-size KITTI frame, ms (TensorFlow, GPU not stated)."""


def _load_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise StoreError(f"{path}: not found (run the stage that writes it first: evaluate, or realism)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise StoreError(f"{path}: not valid JSON ({exc})") from exc


def _mean(values: Sequence[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.mean(vals)) if len(vals) == len(values) and vals else None


def summarise(folds: Mapping[str, Mapping[str, Any]], reduced: Mapping[str, Mapping[str, Any] | None],
              timing: Mapping[str, Mapping[str, Any] | None], params: Params) -> dict[str, Any]:
    """Per-fold and mean metrics at each scale, ablation, Table II, timing and the checks."""
    ev = params.evaluate
    names = list(folds)
    scales = scale_keys(folds[names[0]])
    # the models' training scale comes from their checkpoints, as each fold's evaluation recorded it
    trained = {f: folds[f].get("train_scale") for f in names}
    if len(set(trained.values())) != 1 or None in trained.values():
        raise StoreError(f"folds were trained at different (or unrecorded) scales: {trained}")
    train_scale = store.scale_group(next(iter(trained.values())))
    for f in names[1:]:
        if scale_keys(folds[f]) != scales:
            raise StoreError(f"fold {f}: scales {scale_keys(folds[f])} differ from fold {names[0]}'s {scales}")
    out: dict[str, Any] = {"folds": {}, "mean": {}, "splits": {f"split{i + 1}": f for i, f in enumerate(names)}}
    corrs = [c for c in correctors(params) if all(c in folds[f][s] for f in names for s in scales)]
    out["correctors"] = corrs
    for f in names:
        out["folds"][f] = {s: {c: {"pooled": folds[f][s][c]["pooled"], "per_image": folds[f][s][c]["per_image"],
                                   "pixels": folds[f][s][c]["pixels"]} for c in corrs}
                           for s in scales}
        for s in scales:
            r = folds[f][s]
            o = out["folds"][f][s]
            for k in ("rmse_gain", "sets", "fill_no_reference", "shares", "truth", "strongest_reference",
                      "rmse_gain_vs_strongest_reference", "bootstrap", "confidence"):
                if k in r:
                    o[k] = r[k]
            o["bar"] = correction_bar(r, corrs)
    for s in scales:
        out["mean"][s] = {}
        for c in corrs:
            out["mean"][s][c] = {kind: {k: _mean([folds[f][s][c][kind].get(k) for f in names])
                                        for k in folds[names[0]][s][c][kind]}
                                 for kind in ("pooled", "per_image")}
        out["mean"][s]["rmse_gain"] = _mean([folds[f][s]["rmse_gain"] for f in names])
        sets: dict[str, Any] = {}
        for c in corrs + [LASER_NAME]:
            for sn in SET_COLUMNS:
                vals = [(folds[f][s].get("sets", {}).get(c) or {}).get(sn) for f in names]
                if all(v is not None for v in vals):
                    sets.setdefault(c, {})[sn] = {k: _mean([v[k] for v in vals]) for k in ("rmse", "delta1")}
        out["mean"][s]["sets"] = sets
        fills = {}
        for c in corrs:
            vals = [folds[f][s].get("fill_no_reference", {}).get(c) for f in names]
            if all(v is not None for v in vals):
                fills[c] = {k: _mean([v.get(k) for v in vals]) for k in vals[0] if not k.endswith("pixels")}
        out["mean"][s]["fill_no_reference"] = fills
    # ablation (train scale)
    abl = {f: folds[f]["ablation"] for f in names if "disabled" in folds[f].get("ablation", {})}
    if abl:
        groups = [g for g, v in next(iter(abl.values()))["disabled"].items() if "delta1" in v]
        out["ablation"] = {
            "scale": next(iter(abl.values()))["scale"],
            "all_features": _mean([a["all_features"]["delta1"] for a in abl.values()]),
            "baseline": _mean([a["baseline"]["delta1"] for a in abl.values()]),
            "disabled": {g: _mean([a["disabled"].get(g, {}).get("delta1") for a in abl.values()]) for g in groups},
            "folds": {f: {g: a["disabled"][g].get("delta1") for g in groups} for f, a in abl.items()},
        }
        t2 = {"all_features": out["ablation"]["all_features"],
              "reduced_without_finetune": _mean([a.get("reduced_without_finetune", {}).get("delta1")
                                                 for a in abl.values()])}
        fin = [reduced.get(f) for f in names]
        tg = {id(r): store.scale_group(r.get("train_scale", 0)) for r in fin if r is not None}
        t2["reduced_finetuned"] = (_mean([r[tg[id(r)]]["corrected"]["pooled"]["delta1"] for r in fin])
                                   if all(r is not None and tg[id(r)] in r for r in fin) else None)
        out["table2"] = t2
    # timing
    times = {f: t for f, t in timing.items() if t and "ms_per_frame" in t}
    if times:
        first = next(iter(times.values()))
        out["timing"] = {"ms_per_frame": float(np.median([t["ms_per_frame"] for t in times.values()])),
                         "ms_min": float(min(t["ms_min"] for t in times.values())),
                         "folds": {f: t["ms_per_frame"] for f, t in times.items()},
                         "scale": first.get("scale"), "size": [first.get("height"), first.get("width")],
                         "machine": first.get("machine"), "device": first.get("device")}
    # checks (reported, never used to tune)
    ts = train_scale if train_scale in scales else scales[0]
    beats = {f: {"rmse": folds[f][ts]["corrected"]["pooled"]["rmse"] < folds[f][ts]["baseline"]["pooled"]["rmse"],
                 "delta1": folds[f][ts]["corrected"]["pooled"]["delta1"] > folds[f][ts]["baseline"]["pooled"]["delta1"]}
             for f in names}
    b_d1 = out["mean"][ts]["baseline"]["pooled"]["delta1"]
    lo, hi = ev.realism_delta1
    out["checks"] = {
        "scale": ts,
        "corrected_beats_baseline_every_fold": all(v["rmse"] and v["delta1"] for v in beats.values()),
        "per_fold": beats,
        "mean_rmse_gain": out["mean"][ts]["rmse_gain"],
        "rmse_gain_of_means": _gain(out["mean"][ts]["baseline"]["pooled"]["rmse"],
                                    out["mean"][ts]["corrected"]["pooled"]["rmse"]),
        "target_rmse_gain": ev.target_rmse_gain,
        "meets_target_rmse_gain": (out["mean"][ts]["rmse_gain"] or 0.0) >= ev.target_rmse_gain,
        "baseline_delta1": b_d1,
        "realism_band": [lo, hi],
        "baseline_in_realism_band": b_d1 is not None and lo <= b_d1 <= hi,
    }
    return out


SET_COLUMNS = ("surface", "holes", "truth")
"""Pixel sets of Table I beside X (meshedup.depth.scoring): camera surface, camera holes, true scene."""


def correction_bar(r: Mapping[str, Any], corrs: Sequence[str]) -> dict[str, Any]:
    """The correction bar (README, "Results on the embedded default", per-fold table) for one
    fold and scale (``r`` = a scale block of ``details.json``): the CNN beats the strongest
    filler on X (RMSE and δ1); on camera-surface pixels its RMSE is >= 10 % below the
    uncorrected mesh's and its δ1 not lower; on holes it beats the best filler (RMSE and δ1);
    against the truth it beats every reference (RMSE). Each item True/False (None: n/a)."""
    fillers = [c for c in corrs if c not in ("baseline", "zero", "median", "corrected", *LEARNT_REFERENCES)]
    refs = [c for c in corrs if c not in ("zero", "corrected")]
    c = r["corrected"]["pooled"]
    sets = r.get("sets", {})
    out: dict[str, Any] = {}
    best = r.get("strongest_reference")  # chosen by the evaluation (evaluate.reference_names)
    if best:
        out["X_beats_strongest_reference"] = (c["rmse"] < r[best]["pooled"]["rmse"]
                                              and c["delta1"] >= r[best]["pooled"]["delta1"])
    if fillers:
        best = min(fillers, key=lambda k: r[k]["pooled"]["rmse"])
        out["X_beats_strongest_filler"] = (c["rmse"] < r[best]["pooled"]["rmse"]
                                           and c["delta1"] > r[best]["pooled"]["delta1"])
        hb = min(fillers, key=lambda k: (sets.get(k, {}).get("holes") or {}).get("rmse", math.inf))
        ch, fh = (sets.get("corrected", {}).get("holes"), sets.get(hb, {}).get("holes"))
        out["holes_beat_best_filler"] = (None if not (ch and fh) else
                                         ch["rmse"] < fh["rmse"] and ch["delta1"] > fh["delta1"])
    cs, bs = sets.get("corrected", {}).get("surface"), sets.get("baseline", {}).get("surface")
    if cs and bs:
        out["surface_rmse_gain"] = (bs["rmse"] - cs["rmse"]) / bs["rmse"]
        out["surface_rmse_10pct_better"] = out["surface_rmse_gain"] >= 0.10
        out["surface_delta1_not_lower"] = cs["delta1"] >= bs["delta1"]
    ct = sets.get("corrected", {}).get("truth")
    if ct:
        out["truth_beats_every_reference"] = all(
            ct["rmse"] < (sets.get(k, {}).get("truth") or {}).get("rmse", math.inf) for k in refs)
    return out


def _gain(base: float | None, corr: float | None) -> float | None:
    return None if base is None or corr is None or base <= 0 else (base - corr) / base


# ----------------------------------------------------------------------------- markdown
def _f(v: Any, nd: int = 3) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _metric_cells(m: Mapping[str, Any]) -> list[str]:
    return [_f(m.get("rmse"), 4)] + [_f(m.get(k)) for k in TABLE_KEYS[1:]]


def data_sources(params: Params) -> str:
    """Where the training sequences come from, e.g. ```synthetic``` or ```13a, 13b, 09: kitti_raw; 04: kitti```."""
    by: dict[str, list[str]] = {}
    for seq in training_sequences(params):
        by.setdefault(sequence_input(params, seq).source, []).append(seq)
    if len(by) == 1:
        return f"`{next(iter(by))}`"
    return "; ".join(f"{', '.join(seqs)}: `{src}`" for src, seqs in by.items())


def _interval(v: Mapping[str, Any] | None, m: str, nd: int) -> str:
    if not v:
        return "—"
    r = v[m]
    better = (r["hi"] < 0) if m == "rmse" else (r["lo"] > 0)
    worse = (r["lo"] > 0) if m == "rmse" else (r["hi"] < 0)
    mark = " (better)" if better else (" (**worse**)" if worse else "")
    return f"{r['diff']:+.{nd}f} [{r['lo']:+.{nd}f}, {r['hi']:+.{nd}f}]{mark}"


def bootstrap_lines(summary: Mapping[str, Any], folds: Sequence[str], scales: Sequence[str],
                    params: Params) -> list[str]:
    """The paired-bootstrap table: the CNN minus the fold's strongest reference, per pixel set."""
    ev = params.evaluate
    L = ["### Paired bootstrap over frames: CNN minus the strongest reference", "",
         f"Differences of the pooled metric (CNN − reference) with their {ev.bootstrap_level:.0%} percentile "
         f"interval over {ev.bootstrap_samples} resamples of the held-out frames (seed {ev.bootstrap_seed}; "
         "meshedup/depth/bootstrap.py). RMSE: negative = the CNN is better; δ1: positive = better. A "
         "difference is called better or worse only where its interval excludes zero.", "",
         _row(["Fold", "Scale", "reference", "X: RMSE", "X: δ1", "surface: RMSE", "surface: δ1", "holes: RMSE",
               "holes: δ1", "truth: RMSE", "truth: δ1"]), _row(["---"] * 11)]
    for s in scales:
        for f in folds:
            bs = summary["folds"][f][s].get("bootstrap")
            if not bs:
                continue
            cells = [f, s[1:], bs["reference"]]
            for st in ("all", "surface", "holes", "truth"):
                cells += [_interval(bs.get(st), "rmse", 4), _interval(bs.get(st), "delta1", 3)]
            L.append(_row(cells))
    return L + [""]


def confidence_lines(summary: Mapping[str, Any], folds: Sequence[str], scales: Sequence[str]) -> list[str]:
    """The confidence table: the gate each model ships with, how much of X it corrects, and the
    sparsification of the ungated network's error by its confidence (AUSE, AURG, the curve's
    RMSE with half of X removed against the oracle's). Empty without a confidence channel."""
    rows = []
    for s in scales:
        for f in folds:
            cf = summary["folds"][f][s].get("confidence")
            if not cf:
                continue
            sp = cf.get("sparsification") or {}
            fr = sp.get("fractions") or []
            half = fr.index(0.5) if 0.5 in fr else None
            k = cf.get("gate_k")
            rows.append(_row([f, s[1:], "prior everywhere" if k is None else f"{k:g}", _pct(cf.get("applied")),
                              _f(sp.get("curve", [None])[0], 4),
                              "—" if half is None else _f(sp["curve"][half], 4),
                              "—" if half is None else _f(sp["oracle"][half], 4),
                              _f(sp.get("ause"), 4), _f(sp.get("aurg"), 4)]))
    if not rows:
        return []
    return ["### Confidence and gate", "",
            "The network's second output is the Laplace scale b of its error (its expected absolute error), "
            "trained by likelihood beside the correction. The gate applies the correction only where it is "
            "larger than k·b (elsewhere the camera surface stays as it is and holes keep the filler's fill); "
            "k is chosen on validation frames of the training sequences (train.gate). *Applied*: share of X "
            "the shipped model corrects. Sparsification (ungated network on X): RMSE of the pixels kept when "
            "the least confident are removed, against the oracle that removes the largest errors; AUSE = mean "
            "gap to the oracle (0 = perfect order), AURG = mean gain over a random order (> 0 = informative).",
            "", _row(["Fold", "Scale", "gate k", "applied", "RMSE, all of X", "RMSE, 50 % kept",
                      "oracle, 50 % kept", "AUSE", "AURG"]), _row(["---"] * 9), *rows, ""]


def _pm(v: Mapping[str, Any], nd: int) -> str:
    """``mean ± sd`` (``mean`` alone with one seed)."""
    if v.get("mean") is None:
        return "—"
    return f"{v['mean']:.{nd}f}" + ("" if v.get("sd") is None else f" ± {v['sd']:.{nd}f}")


def _beyond(m: Mapping[str, Any], nd: int) -> str:
    if m.get("margin") is None:
        return "—"
    tag = {True: "yes", False: "**no**", None: "one seed"}[m.get("beyond_2sd")]
    return f"{m['margin']:+.{nd}f} ({tag})"


def seed_lines(summary: Mapping[str, Any], folds: Sequence[str], scales: Sequence[str],
               members: int = 1) -> list[str]:
    """The spread over training seeds (meshedup.eval.seeds): each seed's RMSE and δ1 on X, their
    mean ± sd, and the margin of the mean over the fold's strongest reference, called beyond the
    spread only where it exceeds 2 sd. ``members`` (``train.members``) > 1: each seed's model is
    an average of that many networks, which the text says. Empty without the evaluate stage's seeds.json."""
    sp = summary.get("seeds")
    if not sp:
        return []
    seeds = [str(x) for x in sp["folds"][folds[0]]["seeds"]]
    ship = sp["folds"][folds[0]]["train_seed"]
    who = (f"Every fold trained with seeds {', '.join(seeds)} (the shipped model: seed {ship}; the others "
           "from `seed_spread`, stage seeds), all scored alike on the held-out sequence." if len(seeds) > 1 else
           f"One training seed ({ship}), so no spread: `dvc exp run -S 'seed_spread=[1,2]'` trains every fold "
           "with two more (stage seeds) and fills the columns below.")
    if members > 1:
        who += (f" Each seed's model is an average of {members} networks (`train.members`: seed s averages "
                f"the networks of seeds {members}s to {members}s + {members - 1}), so the spread is over averages.")
    L = ["### Over training seeds", "",
         who + " *vs reference*: the strongest reference minus the network's mean "
         "(RMSE; δ1: the network's mean minus the reference's), positive = the network is better; *yes* "
         "where that margin exceeds twice the seed standard deviation.", "",
         _row(["Fold", "Scale", *[f"RMSE, seed {x}" for x in seeds], "RMSE mean ± sd", "reference",
               "RMSE vs reference", *[f"δ1, seed {x}" for x in seeds], "δ1 mean ± sd", "δ1 vs reference",
               "surface δ1 mean ± sd"]),
         _row(["---"] * (8 + 2 * len(seeds)))]
    for s in scales:
        for f in folds:
            b = sp["folds"][f].get(s)
            if not b:
                continue
            L.append(_row([f, s[1:], *[_f(b["per_seed"][x]["rmse"], 4) for x in seeds], _pm(b["rmse"], 4),
                           f"{b['reference']} {_f(b['reference_rmse'], 4)}", _beyond(b["rmse_vs_reference"], 4),
                           *[_f(b["per_seed"][x]["delta1"], 3) for x in seeds], _pm(b["delta1"], 3),
                           _beyond(b["delta1_vs_reference"], 3), _pm(b["surface_delta1"], 3)]))
        mo = sp["mean"].get(s)
        if mo:
            L.append(_row(["mean", s[1:], *[_f(mo["rmse"]["per_seed"][x], 4) for x in seeds], _pm(mo["rmse"], 4),
                           _f(mo["reference_rmse"], 4), "", *[_f(mo["delta1"]["per_seed"][x], 3) for x in seeds],
                           _pm(mo["delta1"], 3), "", ""]))
    return L + [""]


def markdown(summary: Mapping[str, Any], params: Params, figures: Mapping[str, Any]) -> str:
    """``report.md`` text from :func:`summarise` output and the figure paths (relative)."""
    folds = list(summary["folds"])
    scales = list(summary["mean"])
    ts = summary["checks"]["scale"]
    L: list[str] = ["# Meshed Up — evaluation report", ""]
    L += [f"Data: {data_sources(params)}; folds (held-out sequence) {', '.join(folds)}; "
          f"features {', '.join(params.data.features)}; A = {params.data.A:g}. "
          "RMSE is of inverse depth in 1/m; δk = fraction of valid pixels with "
          "max(d_l/d*, d*/d_l) < 1.25^k. Corrected inverse depth = A/d_c − Δ* (the paper's printed "
          "\"d* = d_c − 1/Δ*\" is a typo). Metrics are pooled over every valid pixel of the held-out "
          "sequence; means over folds are plain means of the per-fold values, as in the paper. "
          "Rebuild with `dvc repro report`; numbers: `dvc metrics show`; per-range plots: "
          "`dvc plots show`.", ""]
    m = summary["mean"][ts]
    corrs = summary["correctors"]
    labels = {"baseline": "Camera mesh, uncorrected (baseline)", "median": "Median filter (reference)",
              "nearest": "Nearest-surface fill (reference)", "inpaint": "OpenCV Navier–Stokes inpainting (reference)",
              "ipbasic": "IP-Basic morphological fill (reference)",
              "shifted": "Camera mesh shifted by the training median error, inpainted (one-number reference)",
              "guided": "Shifted, colour-guided filter (one-number reference)",
              "guided_fill": "Shifted, colour-guided fill of the holes (one-number reference)",
              "corrected": "**CNN corrected (ours)**"}
    L += [f"## Table I — depth error correction (mean of folds, scale {ts[1:]})", "",
          "X = pixels with a laser surface (the paper's valid set); *surface* = X where the camera mesh has a "
          "surface, *holes* = X where it has none (they partition X); *truth* = X scored against the true "
          "synthetic scene instead of the laser, moving cars left out (— on real data); *fills w/o laser*: "
          "fraction of the pixels without a laser surface where the corrector puts one (*sky*: the same where "
          "the truth has no surface either, so every fill is wrong).", "",
          _row(["Model", "RMSE", "δ1", "δ2", "δ3", "surface RMSE", "surface δ1", "holes RMSE", "holes δ1",
                "truth RMSE", "truth δ1", "fills w/o laser", "sky"]), _row(["---"] * 13)]
    for c in [c for c in corrs if c != "zero"] + [LASER_NAME]:
        sets = m.get("sets", {}).get(c, {})
        fl = m.get("fill_no_reference", {}).get(c, {})
        cells = (_metric_cells(m[c]["pooled"]) if c in m else ["—"] * 4)
        for sn in SET_COLUMNS:
            v = sets.get(sn)
            cells += [_f(v["rmse"], 4), _f(v["delta1"])] if v else ["—", "—"]
        cells += [_f(fl.get("filled_fraction")), _f(fl.get("filled_where_truth_empty"))]
        L.append(_row([labels.get(c, "Laser mesh (the reference), against the truth" if c == LASER_NAME else c)]
                      + cells))
    L += [_row(["*Paper, KITTI: BOR2G baseline*"] + [f"*{v:.3f}*" for v in PAPER_TABLE1["baseline"]] + [""] * 8),
          _row(["*Paper, KITTI: CNN*"] + [f"*{v:.3f}*" for v in PAPER_TABLE1["corrected"]] + [""] * 8), ""]
    L += ["### The correction bar, per fold and scale", "",
          "Strongest reference = lowest RMSE on X among every reference (median, fillers, one-number "
          "references). Bar: the CNN beats it on X (RMSE, and δ1 not lower); on "
          "camera-surface pixels its RMSE is ≥ 10 % below the uncorrected mesh's and δ1 not lower; on holes it "
          "beats the best filler (RMSE and δ1); against the truth its RMSE beats every reference.", "",
          _row(["Fold", "Scale", "strongest reference", "CNN RMSE gain over it", "X: beats it", "surface RMSE gain",
                "surface δ1 not lower", "holes: beat best filler", "truth: beats all", "baseline sq. error in holes"]),
          _row(["---"] * 10)]
    yn = lambda v: "—" if v is None else ("yes" if v else "**no**")
    for s in scales:
        for f in folds:
            r = summary["folds"][f][s]
            bar = r.get("bar", {})
            L.append(_row([f, s[1:], r.get("strongest_reference", "—"), _pct(r.get("rmse_gain_vs_strongest_reference")),
                           yn(bar.get("X_beats_strongest_reference")), _pct(bar.get("surface_rmse_gain")),
                           yn(bar.get("surface_delta1_not_lower")), yn(bar.get("holes_beat_best_filler")),
                           yn(bar.get("truth_beats_every_reference")),
                           _pct(r.get("shares", {}).get("holes", {}).get("baseline_sq_error_share"))]))
    L.append("")
    L += bootstrap_lines(summary, folds, scales, params)
    L += confidence_lines(summary, folds, scales)
    L += seed_lines(summary, folds, scales, params.train.members)
    c = summary["checks"]
    verdict = "yes" if c["corrected_beats_baseline_every_fold"] else "**no**"
    fails = [f"{f} ({', '.join(k for k, ok in v.items() if not ok)})" for f, v in c["per_fold"].items()
             if not all(v.values())]
    L += ["### Checks", "",
          f"- Corrected beats the baseline on every fold in RMSE and δ1 (scale {ts[1:]}): {verdict}"
          + (f" — fails on {'; '.join(fails)}" if fails else ""),
          f"- Mean over folds of the relative RMSE improvement: {_pct(c['mean_rmse_gain'])} (relative "
          f"improvement of the mean RMSE: {_pct(c['rmse_gain_of_means'])}; the paper: 10 %, "
          f"(0.051 − 0.046) / 0.051; target {_pct(c['target_rmse_gain'])}): "
          f"{'met' if c['meets_target_rmse_gain'] else '**not met**'}",
          f"- Realism: uncorrected δ1 on this data = {_f(c['baseline_delta1'])}; the paper's KITTI baseline "
          f"δ1 = 0.799, band {c['realism_band'][0]:.2f}–{c['realism_band'][1]:.2f}: "
          + ("inside" if c["baseline_in_realism_band"] else "**outside** (the data is "
             + ("easier" if (c["baseline_delta1"] or 0) > c["realism_band"][1] else "harder")
             + " than KITTI)"), ""]
    L += ["## Per split and scale", "",
          "Split k holds out the k-th fold's sequence (the paper: 06, 05, 00). Paper values (KITTI, "
          "single-view CNN) in italics below each block.", "",
          _row(["Split", "Held out", "Scale", "RMSE", "δ1", "δ2", "δ3", "RMSE (ours)", "δ1 (ours)",
                "δ2 (ours)", "δ3 (ours)"]), _row(["---"] * 11)]
    for s in scales:
        sc = float(s[1:])
        for i, f in enumerate(folds):
            r = summary["folds"][f][s]
            L.append(_row([f"Split {i + 1}", f, s[1:]] + _metric_cells(r["baseline"]["pooled"])
                          + _metric_cells(r["corrected"]["pooled"])))
        L.append(_row(["**Mean**", "", s[1:]] + _metric_cells(summary["mean"][s]["baseline"]["pooled"])
                      + _metric_cells(summary["mean"][s]["corrected"]["pooled"])))
        if sc in PAPER_SPLITS:
            for i, lab in enumerate(["Split 1", "Split 2", "Split 3", "Mean"]):
                pb, pc = PAPER_SPLITS[sc]["baseline"][i], PAPER_SPLITS[sc]["corrected"][i]
                L.append(_row([f"*paper {lab}*", "", s[1:]] + [f"*{v:.3f}*" for v in pb + pc]))
    L += ["", "Columns 4–7: camera mesh as it is; 8–11: corrected by the CNN.", ""]
    L += ["## Reference correctors (same harness, mean of folds)", "",
          "`zero`: Δ = 0 through the correction code path (must equal the baseline); `median`: "
          f"Δ = A/d_c − median_{params.evaluate.median_filter}×{params.evaluate.median_filter}(A/d_c), "
          "a non-learned smoother; `nearest`, `inpaint`, `ipbasic`: hole fillers (meshedup/depth/fillers.py); "
          "`shifted`, `guided`, `guided_fill`: the camera surface shifted by the training sequences' median "
          "surface error (checked leaving one training sequence out), holes filled, and that smoothed by "
          "a colour-guided filter everywhere or in the holes only (meshedup/depth/shift.py). "
          "Per-image = mean over frames of each frame's metric.", "",
          _row(["Scale", "Corrector", "RMSE", "δ1", "δ2", "δ3", "RMSE per-image", "δ1 per-image"]),
          _row(["---"] * 8)]
    for s in scales:
        for corr in summary["correctors"]:
            r = summary["mean"][s][corr]
            L.append(_row([s[1:], corr] + _metric_cells(r["pooled"])
                          + [_f(r["per_image"].get("rmse"), 4), _f(r["per_image"].get("delta1"))]))
    L += ["", "### KITTI-style depth metrics (mean of folds)", "",
          f"Laser depths ≤ {params.evaluate.depth_cap:g} m; predicted depths capped there.", "",
          _row(["Scale", "Corrector", "abs rel", "sq rel", "RMSE (m)", "RMSE log"]), _row(["---"] * 6)]
    for s in scales:
        for corr in ("baseline", "median", "corrected"):
            r = summary["mean"][s][corr]["pooled"]
            L.append(_row([s[1:], corr] + [_f(r.get(k), 4) for k in KITTI_KEYS]))
    L.append("")
    if "ablation" in summary:
        a = summary["ablation"]
        L += [f"## Feature ablation (Fig. 4; scale {a['scale']:g})", "",
              "δ1 of each fold's model with one feature group disabled (set to its training mean, 0 "
              "after normalisation); no retraining.", ""]
        if figures.get("ablation"):
            L += [f"![ablation]({figures['ablation']})", ""]
        L += [_row(["Disabled group", "δ1 (mean)"] + [f"fold {f}" for f in a["folds"]]),
              _row(["---"] * (2 + len(a["folds"])))]
        L.append(_row(["(none: all features)", _f(a["all_features"])] + [""] * len(a["folds"])))
        for g, v in a["disabled"].items():
            L.append(_row([g, _f(v)] + [_f(a["folds"][f].get(g)) for f in a["folds"]]))
        L.append(_row(["(uncorrected baseline)", _f(a["baseline"])] + [""] * len(a["folds"])))
        t2 = summary.get("table2", {})
        red = ", ".join(params.evaluate.reduced_features)
        L += ["", "## Table II — reduced feature inputs (δ1, mean of folds)", "",
              _row(["Model", "δ1", "paper (KITTI)"]), _row(["---"] * 3),
              _row(["CNN with all features", _f(t2.get("all_features")), f"{PAPER_TABLE2['all_features']:.3f}"]),
              _row([f"Only {red} (others disabled, not fine-tuned)", _f(t2.get("reduced_without_finetune")),
                    f"{PAPER_TABLE2['reduced_without_finetune']:.3f}"]),
              _row([f"Only {red}, fine-tuned {params.evaluate.finetune_epochs} epochs",
                    _f(t2.get("reduced_finetuned")) if t2.get("reduced_finetuned") is not None else "not run",
                    f"{PAPER_TABLE2['reduced_finetuned']:.3f}"]), ""]
    if "timing" in summary:
        t = summary["timing"]
        mach = t.get("machine") or {}
        L += ["## Inference time", "",
              f"{_f(t['ms_min'], 1)} ms per frame at scale {t['scale']} ({t['size'][1]}×{t['size'][0]} px; the "
              f"fastest of {params.evaluate.timing_repeats} single-frame passes per fold, the least disturbed on "
              f"a shared machine; median of the folds' medians {_f(t['ms_per_frame'], 1)} ms; per fold: "
              + ", ".join(f"{f}: {_f(v, 1)} ms" for f, v in t["folds"].items())
              + f"): the network's forward pass on a frame of that size, as the paper times it (the "
              f"evaluation at a scale other than train.scale, {params.train.scale:g}, runs the network on "
              f"the frame at {params.train.scale:g} and resizes its output). Machine: "
              f"{mach.get('cpu', '?')}, {mach.get('logical_cores', '?')} logical cores, "
              f"torch {mach.get('torch', '?')} with {mach.get('torch_threads', '?')} threads, device "
              f"{t.get('device', 'cpu')}. Network: width {params.model.width:g}, blocks {list(params.model.blocks)} "
              f"(profile `{params.profile}`). The paper: {PAPER_MS_PER_FRAME:g} ms per half-size KITTI frame "
              "(full ResNet-50 FCRN, TensorFlow).", ""]
    if figures.get("per_range"):
        L += ["## Error by depth range (all folds pooled)", ""]
        L += [f"![per_range]({p})" for p in figures["per_range"]] + [""]
    L += ["## Figures", "",
          "Frames are evenly spaced over each held-out sequence (first, middle, last; not picked).", ""]
    for f in folds:
        fig = figures.get("folds", {}).get(f, {})
        if not fig:
            continue
        L += [f"### Fold {f}", ""]
        for key, cap in (("correction", "Fig. 5 style: (a) image, (b) camera inverse depth, (c) predicted error, "
                                        "(d) corrected inverse depth, (e) ground-truth error, (f) laser inverse depth"),
                         ("errors", "Fig. 6 style: colour, ground-truth error, predicted error "
                                    "(red: camera too close, blue: too far)"),
                         ("features", "Fig. 1 style: input features"),
                         ("per_range", "error by laser depth range")):
            for p in fig.get(key, []):
                L += [f"{cap}:", "", f"![{key}]({p})", ""]
    return "\n".join(L) + "\n"


def compact(summary: Mapping[str, Any]) -> dict[str, Any]:
    """Headline numbers for ``dvc metrics show``: per scale, the mean and each fold's pooled
    RMSE/δ of baseline, median and corrected, the checks, ablation, Table II and timing."""
    def scale_block(block: Mapping[str, Any]) -> dict[str, Any]:
        out = {c: {k: block[c]["pooled"][k] for k in TABLE_KEYS} for c in block
               if isinstance(block[c], dict) and "pooled" in block[c] and c != "zero"}
        for c, sets in (block.get("sets") or {}).items():
            for sn, v in sets.items():
                if v is not None and sn in SET_COLUMNS:
                    out.setdefault(c, {})[f"{sn}_rmse"] = v["rmse"]
                    out[c][f"{sn}_delta1"] = v["delta1"]
        if "bar" in block:
            out["bar"] = dict(block["bar"])
        out["corrected"]["rmse_per_image"] = block["corrected"]["per_image"]["rmse"]
        out["corrected"]["delta1_per_image"] = block["corrected"]["per_image"]["delta1"]
        out["rmse_gain"] = block["rmse_gain"]
        return out

    out: dict[str, Any] = {
        "mean": {s: scale_block(b) for s, b in summary["mean"].items()},
        "folds": {f: {s: scale_block(b) for s, b in fb.items()} for f, fb in summary["folds"].items()},
        "checks": {k: summary["checks"][k] for k in ("corrected_beats_baseline_every_fold", "mean_rmse_gain",
                                                     "meets_target_rmse_gain", "baseline_delta1",
                                                     "baseline_in_realism_band")},
    }
    if "ablation" in summary:
        out["ablation"] = {"all_features": summary["ablation"]["all_features"], **{
            f"no_{g}": v for g, v in summary["ablation"]["disabled"].items()}}
    if "table2" in summary:
        out["table2"] = dict(summary["table2"])
    if "timing" in summary:
        out["ms_per_frame"] = summary["timing"]["ms_min"]
    return out


def mean_headline(summary: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`meshedup.eval.evaluate.headline` averaged over the folds at the checks' scale (for the
    reference: the mean of each fold's strongest one), for ``data/metrics/mean.json``."""
    ts = summary["checks"]["scale"]
    per = [headline(dict(summary["folds"][f][ts])) for f in summary["folds"]]
    out = {k: {m: _mean([h[k][m] for h in per]) for m in per[0][k]}
           for k in per[0] if all(k in h for h in per)}
    seeds = headline_seeds((summary.get("seeds") or {}).get("mean", {}).get(ts))
    if seeds is not None:  # mean ± sd over seeds of the mean over folds
        out["seeds"] = seeds
    return out


def _pct(v: Any) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def pooled_ranges(paths: Sequence[Path]) -> list[dict[str, Any]]:
    """Per-range rows of several folds pooled by pixel count (RMSE: root of the pixel-weighted
    mean square; δ1: pixel-weighted mean); [] if any file is missing."""
    if not paths or not all(p.is_file() for p in paths):
        return []
    tables = [_load_json(p) for p in paths]
    out = []
    for i, row in enumerate(tables[0]):
        r = {"depth_m": row["depth_m"], "range": row["range"]}
        n = [t[i]["pixels"] for t in tables]
        r["pixels"] = int(sum(n))
        for key in [k for k in row if k.endswith("_rmse") or k.endswith("_delta1")]:
            vals = [(t[i][key], ni) for t, ni in zip(tables, n) if ni and t[i][key] is not None]
            tot = sum(ni for _, ni in vals)
            if not tot:
                r[key] = None
            elif key.endswith("_rmse"):
                r[key] = math.sqrt(sum(v * v * ni for v, ni in vals) / tot)
            else:
                r[key] = sum(v * ni for v, ni in vals) / tot
        out.append(r)
    return out


def build_report(eval_root: Path, params: Params, out_dir: Path,
                 meshes_root: Path | None = None, realism_json: Path | None = None) -> dict[str, Any]:
    """Read every fold's evaluation under ``eval_root``, write ``out_dir`` (a temporary dir the
    caller publishes): ``details.json`` (the whole summary), ``metrics.json`` (its headline
    subset, :func:`compact`), ``report.md``, ``figures/``. Returns the summary. With
    ``meshes_root`` (data/corrected), the mesh scores of every fold (meshedup.report.meshes) go into
    the summary's ``meshes`` and a section of report.md; with ``realism_json`` (the realism
    stage's realism.json) its comparison and the transfer rows go in likewise (``realism``)."""
    eval_root, out_dir = Path(eval_root), Path(out_dir)
    folds, reduced, timing = {}, {}, {}
    for f in params.folds:
        folds[f] = _load_json(eval_root / f / "details.json")
        rp = eval_root / f"{f}_reduced" / "details.json"
        reduced[f] = _load_json(rp) if rp.is_file() else None
        tp = eval_root / f / "timing.json"
        timing[f] = _load_json(tp) if tp.is_file() else None
    if not folds:
        raise StoreError("params.folds is empty: nothing to report")
    summary = summarise(folds, reduced, timing, params)
    seed_files = {f: eval_root / f / "seeds.json" for f in folds}
    if all(p.is_file() for p in seed_files.values()):
        from meshedup.eval.seeds import mean_over_folds

        per = {f: _load_json(p) for f, p in seed_files.items()}
        summary["seeds"] = {"folds": per, "mean": {s: mean_over_folds(per, s) for s in summary["mean"]
                                                   if all(s in v for v in per.values())}}
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    figures: dict[str, Any] = {"folds": {}}
    abl = {f: folds[f]["ablation"] for f in folds if "disabled" in folds[f].get("ablation", {})}
    if abl:
        viz.ablation_figure(abl, fig_dir / "ablation.png")
        figures["ablation"] = "figures/ablation.png"
    figures["per_range"] = []
    for sk in scale_keys(folds[next(iter(folds))]):
        rows = pooled_ranges([eval_root / f / "plots" / f"per_range_{sk}.json" for f in folds])
        if rows:
            name = f"figures/per_range_{sk}.png"
            viz.per_range_figure(rows, out_dir / name, title=f"all folds pooled, scale {sk[1:]}")
            figures["per_range"].append(name)
    for f in folds:
        src = eval_root / f / "figures"
        if not src.is_dir():
            continue
        dst = fig_dir / f
        shutil.copytree(src, dst)
        pngs = sorted(p.name for p in dst.glob("*.png"))
        figures["folds"][f] = {k: [f"figures/{f}/{n}" for n in pngs if n.startswith(k)]
                               for k in ("correction", "errors", "features", "per_range")}
        figures["folds"][f]["features"] = figures["folds"][f]["features"][:1]
    text = markdown(summary, params, figures)
    if meshes_root is not None:
        from meshedup.report import meshes as mesh_report

        meshes = mesh_report.load(meshes_root, list(folds))
        pics = {}
        for f in folds:
            src = Path(meshes_root) / f / "errors.png"
            if src.is_file():
                (fig_dir / f).mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, fig_dir / f / "mesh_errors.png")
                pics[f] = f"figures/{f}/mesh_errors.png"
        summary = {**summary, "meshes": {f: {**m, "goal": mesh_report.goal(m)} for f, m in meshes.items()}}
        text += "\n".join([""] + mesh_report.markdown(meshes, pics)) + "\n"
    if realism_json is not None:
        from meshedup.eval import realism

        real = _load_json(Path(realism_json))
        summary = {**summary, "realism": {k: real[k] for k in ("drive", "comparison", "transfer")}}
        text += "\n".join([""] + realism.markdown(real)) + "\n"
    store.write_json(out_dir / "details.json", summary)
    store.write_json(out_dir / "metrics.json", compact(summary))
    (out_dir / "report.md").write_text(text)
    return summary
