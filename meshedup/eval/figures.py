"""Figures (PNG) like the paper's: features (Fig. 1), correction (Fig. 5), errors (Fig. 6),
ablation (Fig. 4) and the per-depth-range error.

Colour conventions: inverse depth uses ``viridis`` (near = bright) on black where the mesh has
no surface; a signed error Δ = A/d_c - A/d_l is drawn over the grey image with ``RdBu_r``:
**red = positive = camera surface too close**, **blue = negative = camera surface too far**,
opacity growing with |Δ|. Both error panels of a frame share one symmetric colour scale.
Uses matplotlib's object API (no pyplot state, no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.colors import SymLogNorm
from matplotlib.figure import Figure

PERCENTILE = 99.0
"""Inverse-depth colour ranges span the 99th percentile of the shown values (robust to outliers)."""

ERROR_PERCENTILE = 99.0
"""Signed-error colour ranges span the 99th percentile of |Δgt| ..."""

ERROR_LINEAR_PERCENTILE = 50.0
"""... on a symmetric-log scale, linear up to the median |Δgt|: the errors are heavy-tailed
(median ~0.002 1/m, 99th percentile ~0.3 1/m), and small broad errors (a biased road) should
stay visible beside gross ones at object borders, as in the paper's figures."""

META = {"Software": None}  # keep PNGs byte-stable across matplotlib patch versions


def _save(fig: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, metadata=META)
    return path


def _grey(rgb: np.ndarray) -> np.ndarray:
    g = rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32) if rgb.ndim == 3 else rgb
    return np.clip(g, 0, 1)


def _lim(values: np.ndarray, floor: float) -> float:
    values = np.abs(values[np.isfinite(values)])
    return max(float(np.percentile(values, PERCENTILE)) if values.size else 0.0, floor)


def _invdepth(ax: Any, fig: Figure, inv: np.ndarray, vmax: float, title: str, A: float) -> None:
    shown = np.ma.masked_where(~(inv > 0), inv / A)
    cmap = _cmap("viridis", bad="black")
    im = ax.imshow(shown, cmap=cmap, vmin=0.0, vmax=vmax / A, interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.025, pad=0.01, label="1/m")
    _title(ax, title)


def _cmap(name: str, bad: str) -> Any:
    import matplotlib

    return matplotlib.colormaps[name].with_extremes(bad=bad)


def error_norm(delta_gt: np.ndarray, A: float) -> SymLogNorm:
    """Symmetric-log colour norm of a frame's signed errors (in 1/m, A divided out)."""
    mag = np.abs(delta_gt[np.isfinite(delta_gt)]) / A
    lim = max(float(np.percentile(mag, ERROR_PERCENTILE)) if mag.size else 0.0, 1e-3)
    lin = min(max(float(np.percentile(mag, ERROR_LINEAR_PERCENTILE)) if mag.size else 0.0, 1e-4), lim / 2)
    return SymLogNorm(linthresh=lin, linscale=0.5, vmin=-lim, vmax=lim, base=10)


def _error(ax: Any, fig: Figure, grey: np.ndarray, delta: np.ndarray, where: np.ndarray, norm: SymLogNorm,
           title: str, A: float, legend: bool = True) -> None:
    ax.imshow(grey * 0.7, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    d = np.where(where, delta / A, np.nan)
    alpha = np.where(where, np.clip(np.abs(np.nan_to_num(norm(d).filled(0.5)) - 0.5) * 2, 0.0, 1.0) ** 0.5, 0.0)
    im = ax.imshow(d, cmap="RdBu_r", norm=norm, alpha=alpha, interpolation="nearest")
    lo_k = int(np.ceil(np.log10(5 * norm.linthresh)))
    hi_k = int(np.floor(np.log10(norm.vmax)))
    pos = [10.0 ** k for k in range(lo_k, hi_k + 1)]
    cb = fig.colorbar(im, ax=ax, fraction=0.025, pad=0.01, ticks=[-v for v in pos[::-1]] + [0.0] + pos)
    cb.ax.set_yticklabels([f"{t:g}" for t in cb.get_ticks()])
    cb.set_label("Δ, 1/m (symlog)")
    cb.solids.set_alpha(1.0)
    _title(ax, title + ("  (red: camera too close, blue: too far)" if legend else ""))


def _title(ax: Any, text: str) -> None:
    ax.set_title(text, fontsize=10, loc="left")
    ax.set_xticks([])
    ax.set_yticks([])


def _panel_size(h: int, w: int, cols: int) -> tuple[float, float]:
    width = 7.0 * cols
    return width, (7.0 * h / w + 0.45)


def correction_figure(fd: Any, A: float, path: Path, title: str = "") -> Path:
    """The paper's Fig. 5: image, camera inverse depth, predicted error (overlay), corrected
    inverse depth, ground-truth error (overlay), laser inverse depth; 3 x 2 panels.

    ``fd`` is a :class:`meshedup.eval.evaluate.FrameData` (arrays ``(H, W)``, rgb ``(H, W, 3)``).
    """
    h, w = fd.inv_c.shape
    grey = _grey(fd.rgb)
    vmax = _lim(np.concatenate([fd.inv_c[fd.inv_c > 0], fd.inv_l[fd.inv_l > 0]]), 1e-6)
    norm = error_norm(fd.delta_gt[fd.mask], A)
    fw, ph = _panel_size(h, w, 2)
    fig = Figure(figsize=(fw, 3 * ph + 0.4), layout="constrained")
    axs = fig.subplots(3, 2)
    axs[0, 0].imshow(fd.rgb, interpolation="nearest")
    _title(axs[0, 0], "(a) image")
    _invdepth(axs[0, 1], fig, fd.inv_c, vmax, "(b) camera inverse depth", A)
    _error(axs[1, 0], fig, grey, fd.delta_pred, fd.inv_c > 0, norm, "(c) predicted error Δ*", A)
    _invdepth(axs[1, 1], fig, fd.inv_corr, vmax, "(d) corrected inverse depth", A)
    _error(axs[2, 0], fig, grey, fd.delta_gt, fd.mask, norm, "(e) ground-truth error Δgt", A)
    _invdepth(axs[2, 1], fig, fd.inv_l, vmax, "(f) laser inverse depth", A)
    if title:
        fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def features_figure(fd: Any, path: Path, title: str = "") -> Path:
    """The paper's Fig. 1: the input features of one frame (those present in the store)."""
    f = fd.features
    panels: list[tuple[str, np.ndarray, dict[str, Any]]] = [("image (rgb)", fd.rgb, {})]
    if all(f"mesh_rgb.{c}" in f for c in "RGB"):
        panels.append(("mesh colour (mesh_rgb)", np.stack([f[f"mesh_rgb.{c}"] for c in "RGB"], -1).clip(0, 1), {}))
    surf = fd.inv_c > 0
    if "invdepth" in f:
        panels.append(("inverse depth, 1/m", f["invdepth"], {"cmap": "viridis", "mask": surf}))
    if "area" in f:
        panels.append(("triangle area, log10 m²", np.log10(np.maximum(f["area"], 1e-6)),
                       {"cmap": "magma", "mask": surf & (f["area"] > 0)}))
    if all(f"normal.{c}" in f for c in "XYZ"):
        n = np.stack([f[f"normal.{c}"] for c in "XYZ"], -1)
        panels.append(("surface normal (x, y, z -> r, g, b)", np.where(surf[..., None], (n + 1) / 2, 0).clip(0, 1), {}))
    if "edge_ratio" in f:
        panels.append(("edge length ratio, log10", np.log10(np.maximum(f["edge_ratio"], 1.0)),
                       {"cmap": "magma", "mask": surf}))
    if "view_angle" in f:
        panels.append(("surface-to-camera angle, deg", np.degrees(f["view_angle"]),
                       {"cmap": "cividis", "mask": surf}))
    h, w = fd.inv_c.shape
    rows = -(-len(panels) // 2)
    fw, ph = _panel_size(h, w, 2)
    fig = Figure(figsize=(fw, rows * ph + 0.4), layout="constrained")
    axs = np.atleast_2d(fig.subplots(rows, 2))
    for ax in axs.ravel()[len(panels):]:
        ax.set_axis_off()
    for ax, (name, img, kw) in zip(axs.ravel(), panels):
        if "cmap" in kw:
            shown = np.ma.masked_where(~kw["mask"], img)
            vals = img[kw["mask"]]
            lo, hi = (np.percentile(vals, [1, 99]) if vals.size else (0.0, 1.0))
            im = ax.imshow(shown, cmap=_cmap(kw["cmap"], "black"), vmin=lo, vmax=max(hi, lo + 1e-6),
                           interpolation="nearest")
            fig.colorbar(im, ax=ax, fraction=0.025, pad=0.01)
        else:
            ax.imshow(img, interpolation="nearest")
        _title(ax, name)
    if title:
        fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def error_grid_figure(frames: Sequence[Any], path: Path, A: float = 1.0, title: str = "") -> Path:
    """The paper's Fig. 6: one row per frame: colour, ground-truth error, predicted error."""
    h, w = frames[0].inv_c.shape
    fw, ph = _panel_size(h, w, 3)
    fig = Figure(figsize=(fw * 0.75, len(frames) * ph * 0.75 + 0.6), layout="constrained")
    axs = np.atleast_2d(fig.subplots(len(frames), 3))
    for row, fd in zip(axs, frames):
        grey = _grey(fd.rgb)
        norm = error_norm(fd.delta_gt[fd.mask], A)
        row[0].imshow(fd.rgb, interpolation="nearest")
        _title(row[0], f"(a) frame {fd.index}")
        _error(row[1], fig, grey, fd.delta_gt, fd.mask, norm, "(b) ground-truth error", A, legend=False)
        _error(row[2], fig, grey, fd.delta_pred, fd.inv_c > 0, norm, "(c) predicted error", A, legend=False)
    fig.suptitle((title + ": " if title else "") + "signed inverse-depth error, red = camera too close, "
                 "blue = camera too far", fontsize=11)
    return _save(fig, path)


def per_range_figure(rows: Sequence[Mapping[str, Any]], path: Path, title: str = "",
                     correctors: Sequence[str] = ("baseline", "median", "corrected")) -> Path:
    """Inverse-depth RMSE and δ1 per laser-depth range, one bar per corrector."""
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    x = np.arange(len(rows))
    width = 0.8 / len(correctors)
    for k, name in enumerate(correctors):
        rm = [np.nan if r[f"{name}_rmse"] is None else r[f"{name}_rmse"] for r in rows]
        d1 = [np.nan if r[f"{name}_delta1"] is None else r[f"{name}_delta1"] for r in rows]
        ax1.bar(x + (k - (len(correctors) - 1) / 2) * width, rm, width, label=name)
        ax2.bar(x + (k - (len(correctors) - 1) / 2) * width, d1, width, label=name)
    labels = [f"{r['range']}\n{r['pixels']} px" for r in rows]
    for ax, yl in ((ax1, "inverse-depth RMSE, 1/m"), (ax2, "δ1")):
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_xlabel("laser depth range")
        ax.set_ylabel(yl)
        ax.grid(axis="y", alpha=0.3)
    ax2.set_ylim(0, 1)
    ax1.legend(fontsize=8)
    fig.suptitle(("Error by depth range" + (f" — {title}" if title else "")), fontsize=11)
    return _save(fig, path)


def ablation_figure(ablations: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    """The paper's Fig. 4: δ1 with each feature group disabled (bars: mean over folds; dots:
    folds), against δ1 with all features (dashed) and the uncorrected baseline (dotted)."""
    folds = list(ablations)
    groups = [g for g, v in next(iter(ablations.values()))["disabled"].items() if "delta1" in v]
    vals = np.array([[ablations[f]["disabled"].get(g, {}).get("delta1", np.nan) for g in groups]
                     for f in folds], dtype=float)
    full = np.array([ablations[f]["all_features"]["delta1"] for f in folds])
    base = np.array([ablations[f]["baseline"]["delta1"] for f in folds])
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(groups))
    ax.bar(x, np.nanmean(vals, 0) if len(groups) else [], 0.6, color="tab:blue", alpha=0.8,
           label="δ1, group disabled (mean of folds)")
    if len(folds) > 1:
        for i, f in enumerate(folds):
            ax.plot(x, vals[i], "o", ms=4, label=f"fold {f}", alpha=0.8)
    ax.axhline(full.mean(), color="k", ls="--", lw=1.2, label=f"all features ({full.mean():.3f})")
    ax.axhline(base.mean(), color="grey", ls=":", lw=1.5, label=f"uncorrected ({base.mean():.3f})")
    allv = np.concatenate([vals[np.isfinite(vals)], full, base])
    lo, hi = float(allv.min()), float(allv.max())
    pad = max(0.01, 0.25 * (hi - lo))
    ax.set_ylim(max(0.0, lo - pad), min(1.0, hi + pad))
    ax.set_xticks(x, groups)
    ax.set_xlabel("disabled feature group")
    ax.set_ylabel("δ1 (pooled)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("Feature ablation: accuracy δ1 with one group disabled", fontsize=11)
    return _save(fig, path)
