"""Realism statistics (meshedup.eval.realism) and the rectification error of the generator."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from meshedup.eval import realism
from meshedup.core.config import ConfigError, load_params
from meshedup.synth.generate import rectification_error

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


@pytest.fixture(scope="module")
def params():
    return load_params(PARAMS)


def test_depth_edges_mark_a_step_and_grow_by_edge_px() -> None:
    inv = np.full((6, 10), 1 / 10.0)
    inv[:, 5:] = 1 / 20.0  # a step from 10 m to 20 m between columns 4 and 5
    laser = np.ones(inv.shape, bool)
    e0 = realism.depth_edges(inv, laser, ratio=1.1, grow_px=0)
    assert e0[:, 4].all() and e0[:, 5].all() and e0.sum() == 12
    e2 = realism.depth_edges(inv, laser, ratio=1.1, grow_px=2)
    assert e2[:, 2:8].all() and not e2[:, :2].any() and not e2[:, 8:].any()
    assert not realism.depth_edges(inv, laser, ratio=2.5, grow_px=2).any()  # the jump is 2.0
    laser[:, 5:] = False  # no laser on the far side: no depth difference to measure
    assert not realism.depth_edges(inv, laser, ratio=1.1, grow_px=0).any()


def test_frame_stats_of_a_plane_with_a_known_error(params) -> None:
    """Laser plane at 2 m (inverse depth 0.5); the camera sees it at 2.2 m on the left half, at
    4 m on the next quarter, and has a hole on the last quarter."""
    A = params.data.A
    inv_l = np.full((8, 16), A / 2.0, np.float32)
    inv_c = np.zeros_like(inv_l)
    inv_c[:, :8] = A / 2.2
    inv_c[:, 8:12] = A / 4.0
    mask = np.ones(inv_l.shape, np.uint8)
    fs = realism.FrameStats(A, params.evaluate.range_edges, params.realism, params.evaluate.thresholds[0])
    fs.add(inv_c, inv_l, mask)
    fs.add(inv_c, inv_l, mask)
    p = fs.pooled()
    assert p["hole_share"] == pytest.approx(0.25)
    e1, e2 = 1 / 2.2 - 0.5, 0.25 - 0.5
    assert p["surface_rmse"] == pytest.approx(np.sqrt((2 * e1 ** 2 + e2 ** 2) / 3), rel=1e-5)
    assert p["surface_delta1"] == pytest.approx(2 / 3)  # 2.2/2 = 1.1 < 1.25; 4/2 = 2 is not
    assert p["range_0_5m/hole_share"] == pytest.approx(0.25)  # every pixel is at 2 m
    assert np.isnan(p["range_5_10m/hole_share"])
    assert p["delta_p50"] == pytest.approx(e1, rel=1e-5)  # 2/3 of the surface has error e1
    assert fs.per_frame["hole_share"] == [pytest.approx(0.25)] * 2
    r = fs.result()
    assert r["frames"] == 2 and sum(r["delta_histogram"]["counts"]) == 2 * 96
    # e2 = -0.25 lies below the first edge: it counts in the first bin
    assert r["delta_histogram"]["counts"][0] == 2 * 32


def test_compare_says_within_only_between_the_real_quantiles() -> None:
    real = {"per_frame": {"hole_share": [0.1, 0.2, 0.3, 0.4, 0.5]}, "pooled": {"hole_share": 0.3}}
    inside = {"per_frame": {"hole_share": [0.25, 0.3, 0.35]}, "pooled": {"hole_share": 0.3}}
    outside = {"per_frame": {"hole_share": [0.8, 0.9]}, "pooled": {"hole_share": 0.85}}
    empty = {"per_frame": {"hole_share": [float("nan")]}, "pooled": {"hole_share": float("nan")}}
    (row,) = realism.compare(inside, real, (0.1, 0.9))
    assert row["within"] and row["real_lo"] == pytest.approx(0.14) and row["real_hi"] == pytest.approx(0.46)
    assert row["train_median"] == pytest.approx(0.3)
    assert not realism.compare(outside, real, (0.1, 0.9))[0]["within"]
    assert not realism.compare(empty, real, (0.1, 0.9))[0]["within"]


def test_rectification_error_shifts_the_right_image_by_focal_tan_yaw() -> None:
    f, yaw = 718.856, 0.04
    E = rectification_error(yaw)
    p = np.array([0.0, 0.0, 10.0, 1.0])  # on the optical axis of the calibrated cam3
    q = np.linalg.inv(E) @ p  # the same point in the rotated camera's frame
    assert f * q[0] / q[2] == pytest.approx(f * np.tan(np.deg2rad(yaw)), rel=1e-9)  # moves right
    assert np.allclose(rectification_error(0.0), np.eye(4))


@pytest.mark.parametrize("override, key", [
    ("realism.spread=[0.9,0.1]", "realism.spread"),
    ("realism.edge_ratio=1.0", "realism.edge_ratio"),
    ("realism.delta_edges=[0.1,0.0]", "realism.delta_edges"),
    ("realism.last=-1", "realism: frame range"),
])
def test_bad_realism_params_name_the_key(override: str, key: str) -> None:
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_params(PARAMS, [override])


def test_the_real_drive_is_a_sequence_of_its_own_built_by_the_data_stages(params) -> None:
    """The realism drive is the sequence ``realism.sequence``: its input is ``realism.drive``
    (a KITTI raw drive, relative to the project), fused with the real drive's camera truncation;
    every other setting is the training data's, and it is never trained on."""
    from meshedup.core.config import sequence_fusion, sequence_input, training_sequences
    from meshedup.learn.train import fold_stores

    real = params.realism.sequence
    assert real in params.data.sequences and real not in params.folds
    spec = sequence_input(params, real)
    assert (spec.source, spec.drive, spec.first, spec.last, spec.step) == (
        "kitti_raw", params.realism.drive, params.realism.first, params.realism.last, 1)
    f = sequence_fusion(params, real)
    assert f.camera_sdf_trunc == params.realism.camera_sdf_trunc != params.fusion.camera_sdf_trunc
    assert dataclasses.replace(f, camera_sdf_trunc=params.fusion.camera_sdf_trunc) == params.fusion
    assert sequence_fusion(params, params.folds[0]) == params.fusion
    assert training_sequences(params) == [s for s in params.data.sequences if s != real]
    feats, _ = fold_stores(params, params.folds[0], Path("f"), Path("g"))
    assert Path(f"f/{real}.zarr") not in feats and len(feats) == len(params.data.sequences) - 2


def test_a_sequence_input_may_name_its_camera_truncation() -> None:
    from meshedup.core.config import sequence_fusion

    seqs = "data.sequences=[street,'00',real]"
    p = load_params(PARAMS, [seqs, "folds=[street,'00']",
                             "+data.inputs.street={source: synthetic, camera_sdf_trunc: 1.25}"])
    assert sequence_fusion(p, "street").camera_sdf_trunc == 1.25
    assert sequence_fusion(p, "00").camera_sdf_trunc == p.fusion.camera_sdf_trunc
    with pytest.raises(ConfigError, match=r"data\.inputs\.street\.camera_sdf_trunc"):
        load_params(PARAMS, [seqs, "+data.inputs.street={source: synthetic, camera_sdf_trunc: 0}"])


@pytest.mark.parametrize("overrides, key", [
    (["folds=[real,'05']"], "fold 'real' is realism.sequence"),
    (["+data.inputs.real={source: kitti, root: x}"], r"data\.inputs\.real: 'real' is realism\.sequence"),
])
def test_the_real_drive_is_named_in_the_config_errors(overrides: list[str], key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        load_params(PARAMS, overrides)


def test_stage_names_a_missing_model(tmp_path: Path) -> None:
    from pipeline.realism import main as _main  # noqa: F401  (the stage module imports)
    import subprocess
    import sys

    for d in ("features", "gt", "models"):
        (tmp_path / d).mkdir()
    cmd = [sys.executable, "-m", "pipeline.realism", str(tmp_path / "features"),
           str(tmp_path / "gt"), str(tmp_path / "models"), str(tmp_path / "out")]
    res = subprocess.run(cmd, cwd=PARAMS.parent, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "features/00.zarr: not found" in res.stderr
    assert not (tmp_path / "out").exists()
    res = subprocess.run([*cmd, "data.sequences=['00','05','06']"], cwd=PARAMS.parent,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "realism.sequence 'real' is not one of data.sequences" in res.stderr
    assert not (tmp_path / "out").exists()


def test_a_model_trained_on_frames_of_the_realism_drive_is_marked_seen() -> None:
    """Frame arithmetic of the overlap: the realism drive (frames 0..2 of drive 0013) against
    kitti_raw training sequences of the same drive folder (found by name wherever it lies) and
    of another drive; a step that skips every shared frame shares none."""
    seqs = "data.sequences=[13a,13b,'09',odd,real]"
    p = load_params(PARAMS, [seqs, "folds=[13a,13b,'09',odd]",
                             "+data.inputs.odd={source: kitti_raw, "
                             "drive: elsewhere/2011_09_26_drive_0013_sync, first: 1, last: 9, step: 4}"])
    assert realism.seen_in_training(p, "13b", frames=3) == ["13a (frames 0..2)", "odd (frames 1..1)"]
    assert realism.seen_in_training(p, "13a", frames=3) == ["odd (frames 1..1)"]
    assert realism.seen_in_training(p, "13a", frames=1) == []  # frame 0 only: odd takes 1, 5, 9
    assert realism.seen_in_training(p, "odd", frames=100) == ["13a (frames 0..70)", "13b (frames 72..98)"]
    assert all("09" not in s for s in realism.seen_in_training(p, "13b", frames=100))  # another drive


def _scores(rmse: float, d1: float) -> dict:
    return {"rmse": rmse, "delta1": d1, "pixels": 10}


def test_the_transfer_table_marks_a_model_that_abstains() -> None:
    """A model out of its training domain (meshedup.learn.domain) is marked in its row and the
    reason is given once under the table; a model in its domain is not marked."""
    def metrics(abstains):
        res = {k: {"pooled": {"rmse": r, "delta1": d}} for k, r, d in
               (("baseline", 0.05, 0.7), ("inpaint", 0.04, 0.8), ("corrected", 0.03, 0.85))}
        res["sets"] = {k: {"surface": _scores(0.02, 0.9), "holes": _scores(0.05, 0.5)}
                       for k in ("baseline", "inpaint", "corrected")}
        res["strongest_reference"] = "inpaint"
        return {"model": {"abstains": abstains}, "s0.25": res}

    why = "trained on ['synthetic'] data, applied to real data: nothing learnt is applied"
    transfer = {"06": realism.transfer_row(metrics(why), "s0.25"), "13a": realism.transfer_row(metrics(None), "s0.25")}
    assert transfer["06"]["abstains"] == why and transfer["13a"]["abstains"] is None
    hist = {"share": [], "edges_per_m": []}
    result = {"train": {"frames": 4, "delta_histogram": hist}, "real": {"frames": 3, "delta_histogram": hist},
              "spread": [0.1, 0.9], "comparison": [], "scale": 0.25, "train_sequences": ["00"],
              "train_source": "synthetic", "drive": "d", "camera_sdf_trunc": 1.5, "transfer": transfer}
    text = "\n".join(realism.markdown(result))
    assert "| 06 | corrected (abstains) |" in text and "| 13a | corrected |" in text
    assert text.count(why) == 1 and "| – | abstains |" not in text
