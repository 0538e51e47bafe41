"""Losses on valid pixels: BerHu (reverse Huber; Laina et al. 2016, Owen 2007) for Δ, and the
Laplace negative log-likelihood of a per-pixel scale for the confidence (Kendall & Gal 2017)."""

from __future__ import annotations

import torch


def berhu(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
          c_fraction: float = 0.2) -> torch.Tensor:
    """Mean BerHu of ``x = pred - target`` over pixels where ``mask`` is true.

    ``B(x) = |x|`` for ``|x| <= c``, ``(x^2 + c^2) / (2c)`` above, with
    ``c = c_fraction * max|x|`` over the valid pixels of the whole batch, held constant in the
    gradient (detached). A batch without valid pixels gives 0, still attached to ``pred`` (so
    ``backward`` works and gives zero gradients). Units: those of Δ (A/m).

    Args:
        pred: ``(N, H, W)`` or ``(N, 1, H, W)`` predicted Δ.
        target: same shape as ``pred``, Δgt.
        mask: same shape, bool or 0/1, valid pixels.
        c_fraction: threshold as a fraction of the batch's max absolute error (> 0).
    Returns:
        scalar tensor.
    """
    if pred.shape != target.shape or pred.shape != mask.shape:
        raise ValueError(f"berhu: shapes differ: pred {tuple(pred.shape)}, target "
                         f"{tuple(target.shape)}, mask {tuple(mask.shape)}")
    if not c_fraction > 0:
        raise ValueError(f"berhu: c_fraction must be > 0, got {c_fraction}")
    m = mask.bool()
    x = (pred - target)[m]
    if x.numel() == 0:
        return pred.sum() * 0.0
    a = x.abs()
    c = (c_fraction * a.max()).detach()
    # Where c == 0 every |x| is 0 <= c, so the quadratic branch is never taken; the clamp only
    # keeps its (unused) value finite.
    quad = (x * x + c * c) / (2 * c.clamp_min(torch.finfo(x.dtype).tiny))
    return torch.where(a <= c, a, quad).mean()


def laplace_nll(log_scale: torch.Tensor, residual: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean Laplace negative log-likelihood ``|r| / b + log b`` (constant ``log 2`` dropped) of
    ``residual`` under per-pixel scale ``b = exp(log_scale)``, over pixels where ``mask`` is true.

    Minimised, per pixel, at ``b = |r|`` (so a trained ``b`` estimates the expected absolute
    residual ``E|r|``). Pass the residual detached to train the scale alone. A batch without
    valid pixels gives 0, still attached to ``log_scale``.

    Args:
        log_scale: ``(N, H, W)`` log b, in the residual's units.
        residual: same shape, prediction minus target.
        mask: same shape, bool or 0/1, valid pixels.
    """
    if log_scale.shape != residual.shape or log_scale.shape != mask.shape:
        raise ValueError(f"laplace_nll: shapes differ: log_scale {tuple(log_scale.shape)}, residual "
                         f"{tuple(residual.shape)}, mask {tuple(mask.shape)}")
    m = mask.bool()
    s, r = log_scale[m], residual[m]
    if s.numel() == 0:
        return log_scale.sum() * 0.0
    return (r.abs() * torch.exp(-s) + s).mean()
