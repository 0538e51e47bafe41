"""What the docs scripts print for one model on one fold: the evaluation's own harness
(meshedup.eval.evaluate.evaluate_fold, no outputs written) reduced to one row per scale."""
import tempfile
from pathlib import Path

from meshedup.core import store
from meshedup.eval.evaluate import evaluate_fold


def pair(m):
    """``"RMSE / δ1"`` of a metrics dict, as the docs' tables print it."""
    return f"{m['rmse']:.4f} / {m['delta1']:.3f}"


def ungated(meta):
    """A model's metadata with no fallback and the gate at k = 0 at every scale
    (Predictor.gate_at): the correction everywhere, a diagnostic."""
    return dict(meta, fallback=None, gate={"k": 0.0, "rows": []})


def fold_rows(pred, fold, params):
    """``{scale group: row}`` for ``pred`` scored on held-out ``fold`` (data/features, data/gt):
    X RMSE and δ1, the camera surface's, the strongest reference's and the uncorrected
    surface's, and the margin over the reference in % of its RMSE."""
    with tempfile.TemporaryDirectory() as tmp:
        m = evaluate_fold(pred, fold, Path(f"data/features/{fold}.zarr"), Path(f"data/gt/{fold}.zarr"),
                          params, Path(tmp), ablation=False, outputs=[])
    rows = {}
    for s in [store.scale_group(x) for x in params.evaluate.scales]:
        ref = m[s]["strongest_reference"]
        c, su = m[s]["corrected"]["pooled"], m[s]["sets"]["corrected"]["surface"]
        r, bs = m[s][ref]["pooled"], m[s]["sets"]["baseline"]["surface"]
        rows[s] = dict(rmse=c["rmse"], delta1=c["delta1"], surface_rmse=su["rmse"], surface_delta1=su["delta1"],
                       reference=ref, reference_rmse=r["rmse"], reference_delta1=r["delta1"],
                       uncorrected_surface_rmse=bs["rmse"], uncorrected_surface_delta1=bs["delta1"],
                       margin_pct=100 * (c["rmse"] / r["rmse"] - 1))
    return rows


def masked_fold(params, ws, out, fold, retrain):
    """The evaluation of ``fold`` on the masked gt stores under ``out/gt`` (a probe's copies):
    the workspace's shipped model, or with ``retrain`` one trained anew on the fold's training
    sequences' masked stores (``out/models/<fold>``); written to ``out/eval/<fold>``."""
    from meshedup.learn.predict import load_fold_predictor
    from meshedup.learn.train import fold_stores, train_model

    model_pt = Path(ws) / "data/models" / fold / "model.pt"
    if retrain:
        tf, tg = fold_stores(params, fold, Path(ws) / "data/features", Path(out) / "gt")
        with store.atomic_dir(Path(out) / "models" / fold) as tmp:
            train_model(params, tf, tg, tmp)
        model_pt = Path(out) / "models" / fold / "model.pt"
    pred = load_fold_predictor(model_pt, fold, params)
    with store.atomic_dir(Path(out) / "eval" / fold) as tmp:
        return evaluate_fold(pred, fold, Path(ws) / f"data/features/{fold}.zarr", Path(out) / "gt" / f"{fold}.zarr",
                             params, tmp, ablation=False, outputs=[])


MASKED_HEADER = ("| fold | scale | left out of X | corrected X | camera surface | strongest reference | "
                 "inpainting | uncorrected X |\n| --- | --- | --- | --- | --- | --- | --- | --- |")
"""The header of :func:`masked_row`'s table."""


def masked_row(fold, scale, share, x):
    """One row of a probe's table: ``x`` one scale group of :func:`masked_fold`'s result,
    ``share`` the fraction of X the probe left out."""
    ref = x["strongest_reference"]
    return (f"| {fold} | {scale} | {100 * share:.2f} % | {pair(x['corrected']['pooled'])} | "
            f"{pair(x['sets']['corrected']['surface'])} (uncorrected {pair(x['sets']['baseline']['surface'])}) | "
            f"{ref} {pair(x[ref]['pooled'])} | {pair(x['inpaint']['pooled'])} | {pair(x['baseline']['pooled'])} |")
