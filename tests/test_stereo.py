"""Stereo matching (meshedup.recon.stereo, stage pipeline.stereo): analytic planes, schema, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import recon_fixtures as rf
from meshedup.recon import stereo
from meshedup.core.config import load_params
from meshedup.core.store import open_group
from pipeline import stereo as stage

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def cfg(*overrides: str):  # noqa: ANN201
    return load_params(PARAMS, ["stereo.num_disparities=64", *overrides]).stereo


@pytest.mark.parametrize("z", [8.0, 12.0, 20.0])
def test_fronto_parallel_plane_depth(z: float) -> None:
    """A texture shifted by f*b/z pixels is a plane at z m. Tolerance, in disparity (depth error
    grows as z^2): median error <= 0.3 px, 95th percentile <= 0.5 px (at z = 12 m: 0.9%, 1.4%);
    every pixel whose match exists (x >= disparity) valid, every pixel without one rejected."""
    f, b = 718.856, 0.54
    disp = f * b / z
    left, right = rf.shifted_pair(disp, size=(400, 120), seed=int(z))
    depth = stereo.stereo_depth(left, right, f, b, cfg())
    assert depth.shape == (120, 400) and depth.dtype == np.float32
    assert np.isfinite(depth).all()
    x0 = int(np.ceil(disp))
    inner = depth[8:-8, x0 + 2:-8]
    assert (inner > 0).mean() > 0.99
    assert not (depth[:, : x0 - 1] > 0).any()  # their match lies outside the right image
    err = np.abs(f * b / inner[inner > 0] - disp)
    assert np.median(err) <= 0.3
    assert np.percentile(err, 95) <= 0.5


def test_depth_from_disparity_analytic() -> None:
    disp = np.array([[10.0, 0.0, -1.0, 100.0, 0.5]], dtype=np.float32)
    d = stereo.depth_from_disparity(disp, focal=100.0, baseline=0.5, min_depth=1.0, max_depth=60.0)
    # 100 * 0.5 / 10 = 5 m; invalid disparities -> 0; 0.5 m < min -> 0; 100 m > max -> 0.
    np.testing.assert_array_equal(d, np.array([[5.0, 0.0, 0.0, 0.0, 0.0]], dtype=np.float32))


def test_lr_consistency_rejects_disagreeing_pixels() -> None:
    h, w = 4, 40
    dl = np.full((h, w), 10.0, np.float32)
    dr = np.full((h, w), 10.0, np.float32)
    dr[:, 20] = 14.0  # right pixel 20 disagrees -> left pixel 30 (= 20 + 10) rejected
    dr[:, 21] = 10.5  # within 1 px -> left pixel 31 kept
    keep = stereo.lr_consistent(dl, dr, max_diff=1.0)
    assert not keep[:, :10].any()  # their matches fall outside the right image
    assert not keep[:, 30].any() and keep[:, 31].all()
    assert keep[:, 10:30].all() and keep[:, 32:].all()


def test_lr_check_removes_wrong_matches_at_occlusions() -> None:
    """A textured square at disparity 30 in front of a plane at disparity 10: the left image's
    background strip next to the square is hidden in the right image. The explicit left-right
    check removes at least 40% of the wrong (> 1 px) matches there and keeps the rest valid."""
    bl, br = rf.shifted_pair(10.0, size=(300, 100), seed=1)
    fl, _ = rf.shifted_pair(30.0, size=(300, 100), seed=2)
    left, right = bl.copy(), br.copy()
    left[:, 100:160] = fl[:, 100:160]
    right[:, 70:130] = fl[:, 100:160]
    true = np.full(left.shape[:2], 10.0)
    true[:, 100:160] = 30.0

    def wrong(*overrides: str) -> tuple[int, float]:
        d = stereo.disparity(left, right, cfg("stereo.speckle_window_size=0", *overrides))
        bad = (d > 0) & (np.abs(d - true) > 1.0)
        return int(bad[:, 12:].sum()), float((d > 0).mean())

    on, valid_on = wrong()
    off, _ = wrong("stereo.lr_check=false", "stereo.disp12_max_diff=-1")
    assert on <= 0.6 * off
    assert valid_on > 0.85


def test_bad_pair_and_config() -> None:
    a = np.zeros((10, 20, 3), np.uint8)
    with pytest.raises(ValueError, match="shapes differ"):
        stereo.disparity(a, a[:, :10], cfg())
    with pytest.raises(ValueError, match="uint8"):
        stereo.disparity(a.astype(np.float32), a.astype(np.float32), cfg())
    with pytest.raises(ValueError, match="stereo.num_disparities"):
        stereo.make_matcher(cfg("stereo.num_disparities=50"), 3)
    with pytest.raises(ValueError, match="stereo.block_size"):
        stereo.make_matcher(cfg("stereo.block_size=4"), 3)


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    raw_dir = tmp_path_factory.mktemp("stereo") / "raw"
    rf.write_scene_raw(raw_dir, n=3)
    return raw_dir


def run(raw_dir: Path, out: Path, *overrides: str) -> None:
    from pipeline._stage import run_stage

    run_stage("stereo", stage._paths, stage.main,
              ["--params", str(PARAMS), str(raw_dir), str(out), "stereo.num_disparities=48", *overrides])


def test_stage_writes_self_describing_store(raw: Path, tmp_path: Path) -> None:
    import xarray as xr

    out = tmp_path / "00.zarr"
    run(raw, out)
    g = open_group(out)
    a = g["depth"]
    assert a.shape == (3, rf.HEIGHT, rf.WIDTH) and a.dtype == np.float32
    assert tuple(a.metadata.dimension_names) == ("frame", "y", "x")
    attrs = dict(a.attrs)
    assert attrs["units"] == "m"
    np.testing.assert_allclose(attrs["K"], rf.calib().K(2))
    assert attrs["baseline"] == pytest.approx(rf.BASELINE)
    assert attrs["params"]["num_disparities"] == 48
    assert attrs["source"]["seq"] == "00"
    d = np.asarray(a[:])
    assert np.isfinite(d).all() and (d >= 0).all()
    valid = d[d > 0]
    assert valid.size > 0.3 * d.size and valid.min() >= 1.0 and valid.max() <= 60.0
    ds = xr.open_zarr(out, consolidated=False)
    assert ds["depth"].dims == ("frame", "y", "x")


def test_workers_give_identical_results(raw: Path, tmp_path: Path) -> None:
    run(raw, tmp_path / "one.zarr")
    run(raw, tmp_path / "two.zarr", "stereo.workers=2")
    a = np.asarray(open_group(tmp_path / "one.zarr")["depth"][:])
    b = np.asarray(open_group(tmp_path / "two.zarr")["depth"][:])
    np.testing.assert_array_equal(a, b)


def no_output(out: Path) -> bool:
    return not out.exists() and not list(out.parent.glob(f".{out.name}.tmp-*"))


def test_missing_image_is_named_and_leaves_no_output(raw: Path, tmp_path: Path,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    import shutil

    broken = tmp_path / "raw"
    shutil.copytree(raw, broken)
    victim = broken / "dataset/sequences/00/image_3/000001.png"
    victim.unlink()
    out = tmp_path / "00.zarr"
    with pytest.raises(SystemExit) as e:
        run(broken, out)
    assert e.value.code == 2 and f"{victim.parent}: " in caplog.text   # names the image folder
    assert no_output(out)


def test_failure_mid_sequence_leaves_no_output(raw: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    real = stereo.stereo_depth

    def dies_on_second_frame(*a, **k):  # noqa: ANN002, ANN003, ANN202
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("killed")
        return real(*a, **k)

    monkeypatch.setattr(stereo, "stereo_depth", dies_on_second_frame)
    out = tmp_path / "00.zarr"
    # a RuntimeError is a bug, not bad input: it propagates with its traceback (not exit 2)
    with pytest.raises(RuntimeError, match="killed"):
        run(raw, out)
    assert len(calls) == 2
    assert no_output(out)
