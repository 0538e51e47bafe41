"""One-number references (meshedup.depth.shift): the surface offset, the shifted fill, the guided
smoother, and their place in the evaluation harness."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import zarr

from eval_fixtures import PLANE_INV, ConstantPredictor, write_fold
from meshedup.core.channels import CHANNELS
from meshedup.core.config import load_params
from meshedup.core.store import StoreError
from meshedup.depth.shift import guided_smooth, shifted_fill, surface_offset
from meshedup.eval.evaluate import evaluate_fold
from meshedup.learn.train import fold_stores

PARAMS = load_params("params.yaml", ["evaluate.figure_frames=2", "evaluate.timing_repeats=1"])
CFG = PARAMS.references
OFFSET = np.float32(-0.0025)  # the camera surface lies behind the laser: A/d_c - A/d_l < 0
INV = CHANNELS.index("invdepth")


def _plant_offset(fs: Path, gs: Path, offset: float) -> None:
    """Make every camera-surface pixel of a fixture sequence exactly ``offset`` off the laser."""
    fz, gz = zarr.open_group(str(fs), mode="r+"), zarr.open_group(str(gs), mode="r+")
    for grp in ("s0.25", "s0.5"):
        feats = fz[f"{grp}/features"][:]
        inv_l = feats[:, CHANNELS.index("laser_invdepth")]
        surf = feats[:, INV] > 0
        feats[:, INV] = np.where(surf, np.where(inv_l > 0, inv_l, PLANE_INV) + offset, 0)
        fz[f"{grp}/features"][:] = feats
        mask = gz[f"{grp}/mask"][:].astype(bool)
        gz[f"{grp}/delta"][:] = np.where(mask, feats[:, INV] - inv_l, 0).astype(np.float32)


def test_surface_offset_recovers_a_planted_offset(tmp_path):
    stores = [write_fold(tmp_path, s, n=3) for s in ("00", "05")]
    for fs, gs in stores:
        _plant_offset(fs, gs, OFFSET)
    for scale in (0.25, 0.5):
        got = surface_offset([f for f, _ in stores], [g for _, g in stores], scale)
        # Δgt = (0.5 + offset) - 0.5 in float32: the planted offset up to float32 rounding at 0.5
        assert got == pytest.approx(float(OFFSET), abs=1e-7)


def test_surface_offset_ignores_holes_and_pixels_without_laser(tmp_path):
    fs, gs = write_fold(tmp_path, "00", n=2)
    _plant_offset(fs, gs, OFFSET)
    gz = zarr.open_group(str(gs), mode="r+")
    # a wrong Δgt outside the mask must not count
    d = gz["s0.25/delta"][:]
    m = gz["s0.25/mask"][:].astype(bool)
    d[~m] = 9.0
    gz["s0.25/delta"][:] = d
    assert surface_offset([fs], [gs], 0.25) == pytest.approx(float(OFFSET), abs=1e-7)


def test_the_offset_of_a_fold_never_reads_the_held_out_sequence(tmp_path):
    p = load_params("params.yaml", ["data.sequences=[06,05,00]"])
    for s in ("00", "05", "06"):
        fs, gs = write_fold(tmp_path, s, n=2)
        _plant_offset(fs, gs, OFFSET)
    # corrupt the held-out sequence's stores: reading either would raise
    for sub in ("features", "gt"):
        for f in (tmp_path / sub / "06.zarr").rglob("*"):
            if f.is_file():
                f.write_bytes(b"garbage")
    feats, gts = fold_stores(p, "06", tmp_path / "features", tmp_path / "gt")
    assert surface_offset(feats, gts, 0.25) == pytest.approx(float(OFFSET), abs=1e-7)
    with pytest.raises(Exception):
        surface_offset([tmp_path / "features" / "06.zarr"], [tmp_path / "gt" / "06.zarr"], 0.25)


def test_no_surface_pixel_is_a_named_error(tmp_path):
    fs, gs = write_fold(tmp_path, "00", n=2)
    fz = zarr.open_group(str(fs), mode="r+")
    f = fz["s0.25/features"][:]
    f[:, INV] = 0
    fz["s0.25/features"][:] = f
    with pytest.raises(StoreError, match="no camera-surface pixel"):
        surface_offset([fs], [gs], 0.25)


def test_shifted_fill_removes_the_offset_and_fills_holes_from_the_shifted_surface():
    inv = np.full((2, 12, 16), PLANE_INV + OFFSET, np.float32)
    inv[:, 3:6, 4:9] = 0  # a hole inside the surface
    for name in CFG.fillers:
        out = shifted_fill(inv, float(OFFSET), replace(CFG, shift_filler=name), 1.0, 1e-3)
        assert out.shape == inv.shape
        np.testing.assert_allclose(out, PLANE_INV, atol=1e-6)


def test_shifted_fill_keeps_far_surface_above_the_far_plane():
    inv = np.array([[0.004, 0.5]], np.float32)
    out = shifted_fill(inv, 0.01, CFG, 1.0, 0.002)
    assert out[0, 0] == pytest.approx(0.002) and out[0, 1] == pytest.approx(0.49)


def test_guided_smoother_keeps_a_constant_and_never_invents_surface():
    rng = np.random.default_rng(0)
    rgb = rng.random((20, 30, 3), dtype=np.float32)
    filled = np.full((20, 30), 0.25, np.float32)
    filled[:, :5] = 0  # a frame edge without any surface
    out = guided_smooth(filled, rgb, CFG)
    assert (out[:, :5] == 0).all()
    # a constant stays, beyond the two window radii the zeros reach
    np.testing.assert_allclose(out[:, 5 + 2 * CFG.guided_radius + 1:], 0.25, atol=1e-5)


def test_guided_smoother_stops_at_a_colour_edge():
    """A depth step that coincides with a colour edge survives the smoother; the same step under a
    flat colour is blurred."""
    depth = np.full((16, 32), 0.2, np.float32)
    depth[:, 16:] = 0.6
    edge = np.zeros((16, 32, 3), np.float32)
    edge[:, 16:] = 1.0
    flat = np.full((16, 32, 3), 0.5, np.float32)
    cfg = replace(CFG, guided_radius=3, guided_eps=1e-4)
    err_edge = np.abs(guided_smooth(depth, edge, cfg) - depth).max()
    err_flat = np.abs(guided_smooth(depth, flat, cfg) - depth).max()
    assert err_edge < 0.01 < err_flat


def test_evaluation_scores_the_one_number_references_with_the_offset(tmp_path):
    fs, gs = write_fold(tmp_path, "06", n=3)
    _plant_offset(fs, gs, OFFSET)
    out = tmp_path / "eval"
    out.mkdir()
    offsets = {"s0.25": float(OFFSET), "s0.5": float(OFFSET)}
    m = evaluate_fold(ConstantPredictor(0.0), "06", fs, gs, PARAMS, out, outputs=[], ablation=False,
                      surface_offset=offsets)
    for s in ("s0.25", "s0.5"):
        r = m[s]
        # shifted back onto the laser plane: exact on the surface, filled holes on the plane too
        assert r["shifted"]["pooled"]["rmse"] < 1e-5 < r["baseline"]["pooled"]["rmse"]
        assert r["sets"]["shifted"]["surface"]["delta1"] == 1.0
        assert r["guided"]["pooled"]["rmse"] < 1e-4
        assert r["strongest_reference"] in ("shifted", "guided")
    assert m["median_surface_error"] == offsets


def test_evaluation_without_an_offset_scores_no_one_number_reference(tmp_path):
    fs, gs = write_fold(tmp_path, "06", n=2)
    out = tmp_path / "eval"
    out.mkdir()
    m = evaluate_fold(ConstantPredictor(0.0), "06", fs, gs, PARAMS, out, outputs=[], ablation=False)
    assert "shifted" not in m["s0.25"] and "guided" not in m["s0.25"]
