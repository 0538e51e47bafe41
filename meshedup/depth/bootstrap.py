"""Paired bootstrap over frames: is depth corrector B really better than corrector A?

Two correctors scored on the same frames and the same valid pixels (the per-frame values of
:meth:`meshedup.depth.metrics.MetricAccumulator.frame_values`) give two pooled metrics whose
difference is partly noise: another set of frames from the same scenes would give another
difference. The bootstrap (Efron & Tibshirani, *An Introduction to the Bootstrap*, Chapman &
Hall, 1993, ch. 6 and 13) estimates that noise by resampling the frames with replacement and
recomputing the pooled metrics on every resample; the percentile interval of the resampled
difference B - A is the interval reported. A claim that B beats A is made only where that
interval excludes zero (``excludes_zero``); an interval containing zero means the frames do not
show a difference at that level.

- **Frames, not pixels, are resampled**: the pixels of one frame share a pose, a scene and a
  mesh, so their errors are strongly correlated; resampling pixels as if independent would give
  intervals far too narrow. Frames are the (approximately) exchangeable units.
- **Paired**: each resample uses the same frame indices for A and B, so the frame-to-frame
  variation common to both correctors (easy and hard frames) cancels in the difference.
- **Pooled** metrics as the project defines them (``metrics.py``): per frame f with n_f valid
  pixels, sq_f = rmse_f**2 * n_f and hit_f = delta1_f * n_f (0 for an empty frame); RMSE =
  sqrt(sum sq / sum n), δ1 = sum hit / sum n over the (resampled, with multiplicity) frames.
  Empty frames stay in the resampling and contribute nothing; a resample whose frames have no
  pixel at all has undefined metrics and is left out of the interval (counted in
  ``samples_empty``).
- Deterministic given the seed: the resample indices are ``default_rng(seed).integers(0, F,
  size=(samples, F))``; the sums are matrix-vector products of the (samples, F) count matrix.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from meshedup.depth.metrics import MetricsError

MIN_SAMPLES = 100


class BootstrapError(MetricsError):
    """Bootstrap inputs that cannot be compared (a ``ValueError``): unpaired frames, no pixel,
    bad ``samples`` or ``level``."""


def frame_stats(frames: Sequence[Mapping[str, float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame sums ``(sq, hit, n)`` from per-frame metrics (float64 arrays of length F).

    Args:
        frames: per-frame dicts with ``pixels``, ``rmse`` and ``delta1`` (as
            :meth:`~meshedup.depth.metrics.MetricAccumulator.frame_values` returns them).

    Returns:
        ``sq_f = rmse_f**2 * n_f`` (the frame's sum of squared inverse-depth errors),
        ``hit_f = delta1_f * n_f`` (its δ1 hits) and ``n_f`` (its valid pixels); sq and hit are
        0 where n_f == 0 (whose rmse and delta1 are NaN).

    Raises:
        BootstrapError: a missing key, a negative or non-finite pixel count, or a non-finite
            rmse/delta1 on a frame with pixels (the message names the frame index).
    """
    m = len(frames)
    sq, hit, n = np.zeros(m), np.zeros(m), np.zeros(m)
    for i, f in enumerate(frames):
        try:
            nf, rmse, d1 = float(f["pixels"]), float(f["rmse"]), float(f["delta1"])
        except KeyError as e:
            raise BootstrapError(f"frame {i}: missing key {e.args[0]!r} "
                                 "(need pixels, rmse, delta1)") from None
        if not (math.isfinite(nf) and nf >= 0):
            raise BootstrapError(f"frame {i}: pixel count must be finite and >= 0, got {nf}")
        if nf == 0:
            continue
        if not (math.isfinite(rmse) and math.isfinite(d1)):
            raise BootstrapError(f"frame {i}: {nf:g} pixels but rmse={rmse}, delta1={d1}")
        n[i], sq[i], hit[i] = nf, rmse * rmse * nf, d1 * nf
    return sq, hit, n


def _interval(diff: np.ndarray, level: float) -> tuple[float, float]:
    alpha = (1.0 - level) / 2.0
    lo, hi = np.percentile(diff, [100.0 * alpha, 100.0 * (1.0 - alpha)])
    return float(lo), float(hi)


def paired_bootstrap(a: Sequence[Mapping[str, float]], b: Sequence[Mapping[str, float]], *,
                     samples: int, seed: int, level: float = 0.95) -> dict[str, Any]:
    """Paired percentile bootstrap of the pooled RMSE and δ1 differences B - A over frames.

    Args:
        a, b: per-frame metrics of correctors A and B on the same frames, in the same order,
            with the same pixel counts (see :func:`frame_stats`).
        samples: bootstrap resamples S (>= 100; 1000-2000 is usual).
        seed: seed of ``numpy.random.default_rng``; the same seed gives the same result.
        level: two-sided confidence level of the interval, 0 < level < 1.

    Returns:
        A JSON-able dict::

            {"frames": F, "samples": S, "samples_empty": int, "level": level, "seed": seed,
             "rmse": {"a", "b", "diff": b - a, "rel": (a - b) / a, "lo", "hi", "excludes_zero"},
             "delta1": {"a", "b", "diff": b - a, "lo", "hi", "excludes_zero"}}

        ``a``/``b``/``diff`` are the pooled values on all frames; ``lo``/``hi`` the
        ((1-level)/2, 1-(1-level)/2) percentiles of the resampled difference (for RMSE a
        negative difference means B is better, for δ1 a positive one); ``excludes_zero`` is
        ``lo > 0 or hi < 0``. ``rel`` is None where A's pooled RMSE is 0. ``samples_empty``
        counts resamples without any pixel (left out of the interval).

    Raises:
        BootstrapError (a ValueError): bad ``samples``/``level``/``seed``, lists of different
            length, a frame whose pixel counts differ between A and B (named), no frame, no pixel.
    """
    if (isinstance(samples, bool) or not isinstance(samples, (int, np.integer))
            or samples < MIN_SAMPLES):
        raise BootstrapError(f"samples must be an integer >= {MIN_SAMPLES}, got {samples!r}")
    if not (isinstance(level, (int, float, np.floating)) and 0.0 < float(level) < 1.0):
        raise BootstrapError(f"level must be in (0, 1), got {level!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise BootstrapError(f"seed must be an integer, got {seed!r}")
    if len(a) != len(b):
        raise BootstrapError(f"A has {len(a)} frames but B has {len(b)}: not paired")
    sq_a, hit_a, n = frame_stats(a)
    sq_b, hit_b, n_b = frame_stats(b)
    bad = np.flatnonzero(n != n_b)
    if bad.size:
        i = int(bad[0])
        raise BootstrapError(f"frame {i}: A has {n[i]:g} pixels but B has {n_b[i]:g} "
                             f"({bad.size} frame(s) differ): not scored on the same pixels")
    frames = len(n)
    if frames == 0:
        raise BootstrapError("no frame to resample")
    total = float(n.sum())
    if total == 0:
        raise BootstrapError(f"no valid pixel in any of {frames} frame(s): metrics undefined")

    samples, level, seed = int(samples), float(level), int(seed)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, frames, size=(samples, frames))
    rows = np.repeat(np.arange(samples) * frames, frames)
    counts = np.bincount(rows + idx.ravel(), minlength=samples * frames)
    w = counts.reshape(samples, frames).astype(np.float64)  # w[s, f]: copies of frame f in s

    # one matrix-vector product per quantity: identical inputs give bit-identical sums
    ns = w @ n
    ok = ns > 0
    ns = ns[ok]
    if ns.size == 0:  # possible (if improbable) with few non-empty frames among many
        raise BootstrapError(f"every one of {samples} resamples has no valid pixel")
    w = w[ok]
    rmse_diff = np.sqrt((w @ sq_b) / ns) - np.sqrt((w @ sq_a) / ns)
    d1_diff = (w @ hit_b) / ns - (w @ hit_a) / ns

    rmse_a = math.sqrt(float(sq_a.sum()) / total)
    rmse_b = math.sqrt(float(sq_b.sum()) / total)
    d1_a = float(hit_a.sum()) / total
    d1_b = float(hit_b.sum()) / total
    r_lo, r_hi = _interval(rmse_diff, level)
    d_lo, d_hi = _interval(d1_diff, level)
    return {
        "frames": frames, "samples": samples, "samples_empty": int(samples - ns.size),
        "level": level, "seed": seed,
        "rmse": {"a": rmse_a, "b": rmse_b, "diff": rmse_b - rmse_a,
                 "rel": (rmse_a - rmse_b) / rmse_a if rmse_a > 0 else None,
                 "lo": r_lo, "hi": r_hi, "excludes_zero": bool(r_lo > 0 or r_hi < 0)},
        "delta1": {"a": d1_a, "b": d1_b, "diff": d1_b - d1_a,
                   "lo": d_lo, "hi": d_hi, "excludes_zero": bool(d_lo > 0 or d_hi < 0)},
    }
