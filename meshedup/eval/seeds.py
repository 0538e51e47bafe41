"""The spread over training seeds: one fold's models, trained alike but for ``train.seed``.

The evaluate stage scores the shipped model (``train.seed``) and the models of the seeds stage
(``seed_spread``) on the held-out sequence; :func:`seed_row` takes each one's numbers from a
scale block of :func:`meshedup.eval.evaluate.evaluate_fold`, :func:`fold_spread` puts them side by
side with the strongest reference, and :func:`mean_over_folds` gives the report's and
``data/metrics/mean.json``'s mean ± sd over seeds of the mean over folds.

A margin counts only beyond twice the seed standard deviation: ``beyond_2sd`` is True when the
strongest reference's RMSE minus the network's mean RMSE exceeds 2 sd, False when it does not,
None with a single seed (no spread to compare with).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

ROW_KEYS = ("rmse", "delta1", "surface_rmse", "surface_delta1")
"""What each seed's row holds: pooled RMSE (1/m) and δ1 of the correction on X and on the
camera-surface pixels."""


def seed_row(res: Mapping[str, Any]) -> dict[str, float | None]:
    """The network's pooled RMSE and δ1 on X and on the camera surface, from one scale block."""
    x = res["corrected"]["pooled"]
    surf = (res.get("sets", {}).get("corrected") or {}).get("surface") or {}
    return {"rmse": x["rmse"], "delta1": x["delta1"],
            "surface_rmse": surf.get("rmse"), "surface_delta1": surf.get("delta1")}


def spread(values: Sequence[float | None]) -> dict[str, Any]:
    """``{"n", "mean", "sd"}`` of ``values``: sd is the sample standard deviation (ddof 1), None
    for fewer than two values; mean None if any value is missing."""
    if not values or any(v is None or (isinstance(v, float) and math.isnan(v)) for v in values):
        return {"n": len(values), "mean": None, "sd": None}
    a = np.asarray(values, np.float64)
    return {"n": len(values), "mean": float(a.mean()), "sd": float(a.std(ddof=1)) if len(a) > 1 else None}


def _margin(reference: float | None, s: Mapping[str, Any], higher_is_better: bool) -> dict[str, Any]:
    """The network's mean against ``reference`` (positive = the network is better), and whether
    that exceeds twice the seed sd."""
    if reference is None or s["mean"] is None:
        return {"margin": None, "beyond_2sd": None}
    m = (s["mean"] - reference) if higher_is_better else (reference - s["mean"])
    return {"margin": float(m), "beyond_2sd": None if s["sd"] is None else bool(m > 2.0 * s["sd"])}


def fold_spread(rows: Mapping[str, Mapping[str, Mapping[str, Any]]], details: Mapping[str, Any],
                train_seed: int) -> dict[str, Any]:
    """One fold's seed table: ``rows`` = {seed: {scale group: :func:`seed_row`}} (every seed at
    the same scales), ``details`` = the shipped model's ``details.json`` (its strongest reference
    per scale). Returns ``{"train_seed", "seeds": [...], <scale>: {"per_seed", <key>: spread...,
    "reference", "reference_rmse", "reference_delta1", "rmse_vs_reference",
    "delta1_vs_reference"}}``."""
    seeds = list(rows)
    if not seeds:
        raise ValueError("fold_spread: no seeds")
    scales = list(rows[seeds[0]])
    for s in seeds[1:]:
        if list(rows[s]) != scales:
            raise ValueError(f"fold_spread: seed {s} scored at {list(rows[s])}, seed {seeds[0]} at {scales}")
    out: dict[str, Any] = {"train_seed": int(train_seed), "seeds": [int(s) for s in seeds]}
    for sk in scales:
        block: dict[str, Any] = {"per_seed": {str(s): dict(rows[s][sk]) for s in seeds}}
        for k in ROW_KEYS:
            block[k] = spread([rows[s][sk][k] for s in seeds])
        best = details.get(sk, {}).get("strongest_reference")
        ref = details[sk][best]["pooled"] if best else {}
        block["reference"] = best
        block["reference_rmse"], block["reference_delta1"] = ref.get("rmse"), ref.get("delta1")
        block["rmse_vs_reference"] = _margin(ref.get("rmse"), block["rmse"], higher_is_better=False)
        block["delta1_vs_reference"] = _margin(ref.get("delta1"), block["delta1"], higher_is_better=True)
        out[sk] = block
    return out


def mean_over_folds(folds: Mapping[str, Mapping[str, Any]], scale_key: str) -> dict[str, Any]:
    """Mean ± sd over seeds of the mean over folds at ``scale_key`` (each seed's RMSE and δ1 on
    X averaged over the folds first, as the report's mean rows), with each seed's value; the
    strongest reference as the mean of each fold's. ``folds`` = {fold: :func:`fold_spread`}."""
    names = list(folds)
    seeds = folds[names[0]]["seeds"]
    for f in names[1:]:
        if folds[f]["seeds"] != seeds:
            raise ValueError(f"mean_over_folds: fold {f} has seeds {folds[f]['seeds']}, "
                             f"fold {names[0]} {seeds}")
    out: dict[str, Any] = {"seeds": list(seeds), "scale": scale_key}
    for k in ("rmse", "delta1"):
        per = {str(s): float(np.mean([folds[f][scale_key]["per_seed"][str(s)][k] for f in names]))
               for s in seeds}
        out[k] = {**spread(list(per.values())), "per_seed": per}
    refs = [folds[f][scale_key]["reference_rmse"] for f in names]
    out["reference_rmse"] = None if None in refs else float(np.mean(refs))
    return out


def headline_seeds(block: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The ``seeds`` entry of a ``data/metrics`` headline from one scale's spread (a block of
    :func:`fold_spread` or :func:`mean_over_folds`): ``{n, rmse_mean, rmse_sd, delta1_mean,
    delta1_sd}``; None without a block or with a single seed (no spread to show)."""
    if not block or block["rmse"]["n"] <= 1:
        return None
    return {"n": block["rmse"]["n"],
            **{f"{k}_{v}": block[k][v] for k in ("rmse", "delta1") for v in ("mean", "sd")}}
