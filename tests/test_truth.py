"""The truth stage: the true scene ray-cast at the render stage's virtual cameras (analytic)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from meshedup.core.config import load_params
from meshedup.io.kitti import KittiFormatError
import render_fixtures as fx
from meshedup.render.camera import pixel_rays, scale_intrinsics
from meshedup.core.store import StoreError
from meshedup.targets.truth import BOX_MARGIN, render_truth

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
W, H = 64, 48
K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])
PLANE_Z = 2.0

# A moving car standing in front of the plane at frame 0 (behind it at frame 1), its frame
# (x forward, y left, z up) turned into the camera's (x right, y down, z forward): car x = cam z,
# car y = -cam x, car z = -cam y; origin on the "road" 0.5 m below the optical axis.
CAR_L, CAR_W, CAR_H = 0.6, 0.8, 1.0
R_CAM_CAR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _car_pose(z_centre: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_CAM_CAR
    T[:3, 3] = [0.0, 0.5, z_centre]
    return T


def _raw(tmp_path: Path, truth: str | None = "plane", cars: list | None = None, n: int = 2) -> Path:
    raw = fx.write_sequence(tmp_path / "raw", np.tile(np.eye(4), (n, 1, 1)), K, W, H)
    if truth == "plane":
        v, f = fx.grid_plane(PLANE_Z, half=50.0, n=2)
        fx.write_mesh(raw / "truth.ply", v, f)
    meta = json.loads((raw / "meta.json").read_text())
    meta["moving_cars"] = cars or []
    (raw / "meta.json").write_text(json.dumps(meta))
    return raw


def _params(*overrides: str):
    return load_params(PARAMS, ["render.scales=[0.25,0.5]", *overrides])


def _open(path: Path):
    import zarr

    return zarr.open_group(str(path), mode="r", zarr_format=3)


@pytest.mark.parametrize("A", [1.0, 2.0])
def test_plane_gives_A_over_two_everywhere(tmp_path: Path, A: float) -> None:
    from pipeline import truth as stage

    raw, out = _raw(tmp_path), tmp_path / "truth.zarr"
    line = stage.main(argparse.Namespace(raw_dir=raw, out=out), _params(f"data.A={A}"))
    assert "2 frames" in line and "s0.25: 100.0% truth surface, 0.00% dynamic" in line
    root = _open(out)
    assert root.attrs["available"] is True and root.attrs["source"] == str(raw)
    assert len(root.attrs["truth_sha256"]) == 64 and root.attrs["A"] == A
    assert sorted(root.group_keys()) == ["s0.25", "s0.5"]
    for name, (w, h) in (("s0.25", (16, 12)), ("s0.5", (32, 24))):
        g = root[name]
        inv, dyn = g["invdepth"], g["dynamic"]
        assert inv.shape == dyn.shape == (2, h, w)
        assert inv.dtype == np.float32 and dyn.dtype == np.uint8
        assert tuple(inv.metadata.dimension_names) == ("frame", "y", "x")
        assert inv.attrs["units"] == "A/m" and inv.attrs["A"] == A and "description" in dyn.attrs
        np.testing.assert_allclose(inv[:], A / PLANE_Z, atol=1e-5)
        assert not dyn[:].any()
        np.testing.assert_allclose(g.attrs["K"], scale_intrinsics(K, W, H, g.attrs["scale"])[0])


def test_moving_car_in_front_of_the_plane_is_dynamic(tmp_path: Path) -> None:
    car = {"size_lwh": [CAR_L, CAR_W, CAR_H],
           "poses_world": [_car_pose(1.5).tolist(), _car_pose(3.0).tolist()]}   # frame 1: behind
    raw, out = _raw(tmp_path, cars=[car]), tmp_path / "truth.zarr"
    s = render_truth(raw, out, _params())
    assert s["moving_cars"] == 1
    g = _open(out)["s0.5"]
    dyn, inv = g["dynamic"][:].astype(bool), g["invdepth"][:]
    Ks = np.asarray(g.attrs["K"])
    h, w = dyn.shape[1:]
    # analytic: rays diverge from the axis, so a ray meets the box iff it meets its front face
    m = BOX_MARGIN
    front = 1.5 - CAR_L / 2 - m
    rays = pixel_rays(Ks, w, h)
    fx_, fy_ = np.abs(rays[..., 0]) * front / (CAR_W / 2 + m), np.abs(rays[..., 1]) * front / (CAR_H / 2 + m)
    expected = (fx_ <= 1) & (fy_ <= 1)
    clear = (np.abs(fx_ - 1) > 0.02) & (np.abs(fy_ - 1) > 0.02)
    assert expected.sum() > 20 and (~expected).sum() > 20
    np.testing.assert_array_equal(dyn[0][clear], expected[clear])
    assert dyn[0, h // 2, w // 2] and not dyn[0, 0, 0] and not dyn[0, h - 1, w - 1]
    assert not dyn[1].any()                                   # car behind the truth surface
    np.testing.assert_allclose(inv, 1.0 / PLANE_Z, atol=1e-5)  # the truth is the static scene
    np.testing.assert_allclose(g.attrs["dynamic_fraction"], [expected.mean(), 0.0], atol=0.02)


def test_car_where_the_truth_has_no_surface_is_dynamic(tmp_path: Path) -> None:
    car = {"size_lwh": [CAR_L, CAR_W, CAR_H], "poses_world": [_car_pose(1.5).tolist()] * 2}
    raw, out = _raw(tmp_path, cars=[car]), tmp_path / "truth.zarr"
    s = render_truth(raw, out, _params("render.zfar=1.9"))   # the plane is beyond zfar
    g = _open(out)["s0.25"]
    assert s["scales"]["s0.25"]["surface"] == 0.0 and not g["invdepth"][:].any()
    h, w = g["dynamic"].shape[1:]
    assert g["dynamic"][0, h // 2, w // 2] == 1 and g["dynamic"][0, 0, 0] == 0


def test_no_truth_ply_gives_an_unavailable_store(tmp_path: Path) -> None:
    from pipeline import truth as stage

    raw, out = _raw(tmp_path, truth=None), tmp_path / "truth.zarr"
    line = stage.main(argparse.Namespace(raw_dir=raw, out=out), _params())
    assert "available: false" in line
    root = _open(out)
    assert root.attrs["available"] is False and "truth.ply" in root.attrs["reason"]
    assert list(root.group_keys()) == []


@pytest.mark.parametrize("content", [b"", b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n",
                                     b"not a mesh at all"])
def test_empty_or_corrupt_truth_ply_names_the_file(tmp_path: Path, content: bytes) -> None:
    raw, out = _raw(tmp_path, truth=None), tmp_path / "truth.zarr"
    (raw / "truth.ply").write_bytes(content)
    with pytest.raises(StoreError, match=str(raw / "truth.ply")):
        render_truth(raw, out, _params())
    assert not out.exists() and not list(tmp_path.glob(".truth.zarr.tmp-*"))


def test_wrong_moving_car_pose_count_names_meta_json(tmp_path: Path) -> None:
    car = {"size_lwh": [CAR_L, CAR_W, CAR_H], "poses_world": [_car_pose(1.5).tolist()] * 3}
    raw, out = _raw(tmp_path, cars=[car]), tmp_path / "truth.zarr"
    with pytest.raises(KittiFormatError, match=r"meta\.json.*3 poses_world.*2 frames"):
        render_truth(raw, out, _params())
    assert not out.exists()


def test_stage_exits_2_with_one_line_on_bad_input(tmp_path: Path, caplog) -> None:
    from pipeline import truth as stage
    from pipeline._stage import run_stage

    raw = _raw(tmp_path, truth=None)
    (raw / "truth.ply").write_bytes(b"")
    with pytest.raises(SystemExit) as exc:
        run_stage("truth", stage._paths, stage.main,
                  ["--params", str(PARAMS), str(raw), str(tmp_path / "t.zarr")])
    assert exc.value.code == 2
    assert any("StoreError" in r.getMessage() and str(raw / "truth.ply") in r.getMessage()
               for r in caplog.records)
