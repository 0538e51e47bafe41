"""Sparsification curves of a per-pixel confidence (Ilg et al. 2018; Poggi et al. 2020).

Remove the fraction ``f`` of pixels the confidence trusts least (largest predicted error) and
score the rest; the oracle removes the pixels of largest *actual* error instead. A confidence
that orders pixels as their errors do follows the oracle's curve; one that orders them at
random gives a flat curve. The area between the curve and the oracle's (AUSE) is 0 for a
perfect confidence; the area between the random curve and the curve (AURG) is positive for
an informative one. Errors are absolute inverse-depth errors; curves give the RMSE of the
pixels kept, in the errors' units.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np


def _kept_rmse(err_sorted_desc_removed: np.ndarray, fractions: Sequence[float]) -> list[float]:
    """RMSE of what remains after removing the first ``f`` of ``err_sorted_desc_removed``
    (squared errors in removal order)."""
    n = err_sorted_desc_removed.size
    tail = np.cumsum(err_sorted_desc_removed[::-1])[::-1]  # tail[i] = sum of squares from i on
    out = []
    for f in fractions:
        i = min(int(round(f * n)), n - 1)
        out.append(float(np.sqrt(tail[i] / (n - i))))
    return out


def sparsification(errors: np.ndarray, uncertainty: np.ndarray,
                   fractions: Sequence[float]) -> dict[str, Any]:
    """The sparsification curve of ``uncertainty`` for ``errors`` and the oracle's.

    Args:
        errors: per-pixel errors (any shape; signed or absolute, their magnitude is scored).
        uncertainty: same shape, larger = less trusted (e.g. a Laplace scale b; +inf allowed).
        fractions: removed shares in ``[0, 1)``, increasing (0 = every pixel).
    Returns:
        ``{"fractions", "curve", "oracle", "random", "ause", "aurg", "pixels"}``: RMSE of the kept
        pixels per fraction (the random order's is the full RMSE at every fraction, its
        expectation), and the mean gaps (AUSE = curve - oracle, AURG = random - curve) over the
        fractions.
    Raises:
        ValueError: mismatched shapes, no pixel, non-finite errors, NaN or -inf uncertainty, bad
            fractions (the caller's arrays: a bug, not bad input).
    """
    e = np.abs(np.asarray(errors, dtype=np.float64)).ravel()
    u = np.asarray(uncertainty, dtype=np.float64).ravel()
    if e.shape != u.shape:
        raise ValueError(f"sparsification: errors {np.shape(errors)} and uncertainty "
                                  f"{np.shape(uncertainty)} differ in shape")
    if e.size == 0:
        raise ValueError("sparsification: no pixel")
    if not np.isfinite(e).all() or np.isnan(u).any() or (u == -np.inf).any():
        # +inf uncertainty is allowed: a scale that overflowed is the least confident of all
        raise ValueError("sparsification: non-finite errors, or NaN or -inf uncertainty")
    fr = [float(f) for f in fractions]
    if not fr or any(not 0 <= f < 1 for f in fr) or any(b <= a for a, b in zip(fr, fr[1:])):
        raise ValueError(f"sparsification: fractions must increase within [0, 1), got {fr}")
    sq = e * e
    # stable sorts, so that ties keep pixel order and the result is the same on every run
    by_u = sq[np.argsort(-u, kind="stable")]
    by_e = np.sort(sq, kind="stable")[::-1]
    curve, oracle = _kept_rmse(by_u, fr), _kept_rmse(by_e, fr)
    full = float(np.sqrt(sq.mean()))
    return {"fractions": fr, "curve": curve, "oracle": oracle, "random": [full] * len(fr),
            "ause": float(np.mean(np.subtract(curve, oracle))),
            "aurg": float(np.mean(full - np.asarray(curve))), "pixels": int(e.size)}
