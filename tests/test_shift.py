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
from meshedup.depth.shift import checked_offset, guided_smooth, learnt_reference, shifted_fill, surface_offset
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
    assert m["one_number_offset"] == offsets


def test_evaluation_without_an_offset_scores_no_one_number_reference(tmp_path):
    fs, gs = write_fold(tmp_path, "06", n=2)
    out = tmp_path / "eval"
    out.mkdir()
    m = evaluate_fold(ConstantPredictor(0.0), "06", fs, gs, PARAMS, out, outputs=[], ablation=False)
    assert "shifted" not in m["s0.25"] and "guided" not in m["s0.25"]


# ----------------------------------------------------------------------------- the offset's check
def _surface(inv_l: float, offset: float, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Camera-surface samples of a plane at inverse depth ``inv_l`` whose camera surface lies
    ``offset`` off (Δgt = offset everywhere), ``(inv_c, Δgt)`` as surface_samples gives them."""
    return (np.full(n, inv_l + offset, np.float32), np.full(n, offset, np.float32))


def test_a_surface_offset_shared_by_every_training_sequence_passes_the_check():
    # both sequences 0.05 off at inverse depth 0.2 (depth ratio 0.25/0.2 = 1.25: δ1 = 0 as it
    # is); shifted by the other's median they are exact (δ1 = 1): the whole median is kept
    samples = [_surface(0.2, 0.05), _surface(0.2, 0.05)]
    off, rec = checked_offset(samples, [1.0, 0.5], 0.001, 1.25, ["a", "b"])
    assert off == pytest.approx(0.05) and rec["share"] == 1.0 and rec["checked"]
    assert rec["held_out"]["a"]["delta1_before"] == 0.0 and rec["held_out"]["a"]["delta1_after"] == 1.0


def test_an_offset_that_does_not_transfer_between_sequences_shrinks_to_zero():
    # a: a plane at 0.1, exact (Δgt = 0); b: a plane at 0.25 whose camera surface is 0.06 off
    # (ratio 0.31 / 0.25 = 1.24 < 1.25: δ1 = 1 as it is). Left out, a gets b's median (0.06)
    # times the share, b gets a's (0): b never changes, a decides
    a, b = _surface(0.1, 0.0), _surface(0.25, 0.06)
    off, rec = checked_offset([a, b], [1.0, 0.5, 0.25], 0.001, 1.25, ["a", "b"])
    # share s moves a by 0.06 s: ratios 0.1 / 0.04 = 2.5, 0.1 / 0.07 = 1.43, 0.1 / 0.085 = 1.18,
    # so shares 1 and 0.5 lower a's δ1 (1 -> 0) and 0.25 does not; the offset is 0.25 x the
    # pooled median (0.03)
    assert rec["share"] == 0.25 and off == pytest.approx(0.25 * np.median(np.r_[a[1], b[1]]))
    assert rec["held_out"]["a"]["delta1_after"] == rec["held_out"]["a"]["delta1_before"] == 1.0
    # no share passing: the offset is 0
    off0, rec0 = checked_offset([a, b], [1.0, 0.5], 0.001, 1.25, ["a", "b"])
    assert off0 == 0.0 and rec0["share"] == 0.0


def test_the_check_is_off_without_shares_or_with_one_training_sequence():
    a, b = _surface(0.1, 0.0), _surface(0.25, 0.06)
    med = float(np.median(np.r_[a[1], b[1]]))
    assert checked_offset([a, b], [], 0.001, 1.25)[0] == pytest.approx(med)
    off, rec = checked_offset([b], [1.0, 0.5], 0.001, 1.25)
    assert off == pytest.approx(0.06) and not rec["checked"] and rec["share"] == 1.0


def test_the_guided_fill_keeps_the_shifted_surface_and_smooths_only_the_holes():
    rng = np.random.default_rng(0)
    inv = rng.uniform(0.05, 0.5, (1, 24, 32)).astype(np.float32)
    inv[0, 8:14, 10:20] = 0  # a hole
    rgb = rng.uniform(0, 1, (1, 3, 24, 32)).astype(np.float32)
    min_inv = PARAMS.data.A / PARAMS.render.zfar
    shifted = learnt_reference("shifted", inv, rgb, float(OFFSET), CFG, 1.0, min_inv)
    guided = learnt_reference("guided", inv, rgb, float(OFFSET), CFG, 1.0, min_inv)
    fill_only = learnt_reference("guided_fill", inv, rgb, float(OFFSET), CFG, 1.0, min_inv)
    surf = inv > 0
    np.testing.assert_array_equal(fill_only[surf], shifted[surf])
    np.testing.assert_array_equal(fill_only[~surf], guided[~surf])
    assert not np.array_equal(guided[surf], shifted[surf])  # the guided one does smooth the surface
