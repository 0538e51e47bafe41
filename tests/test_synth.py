"""Synthetic KITTI-layout generator: layout, geometry, lidar, determinism, kitti mode."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from meshedup.io import kitti
from meshedup.core.config import load_params
from meshedup.core.errors import InputError
from meshedup.synth import primitives as prim
from meshedup.synth import textures as tx
from meshedup.synth.camera import CameraRig
from meshedup.synth.generate import check_seeds, generate_sequence, plan_sequence, seed_of, stereo_yaw
from meshedup.synth.lidar import true_T_cam0_velo, written_T_cam0_velo
from pipeline import synthesize

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
F = 718.856 / 4
# A quarter-size camera, few frames, a sparse lidar: the real config, shrunk.
TINY = ["synth.frames=3", "synth.image_width=310", "synth.image_height=94", f"synth.focal={F}",
        f"synth.cx={607.1928 / 4}", f"synth.cy={185.2157 / 4}", "synth.lidar.azimuth_steps=360",
        "synth.lidar.rings=16", "synth.scene.margin_ahead=50.0"]
EXACT = TINY + ["synth.moving_cars=0", "synth.calib_error_deg=0.0", "synth.stereo_yaw_deg=0.0"]


def _generate(out: Path, overrides: list[str], seq: str = "00") -> dict:
    out.mkdir(parents=True)
    return generate_sequence(load_params(PARAMS, overrides), seq, out)


@pytest.fixture(scope="module")
def exact_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny sequence without moving cars and with the true Tr written."""
    out = tmp_path_factory.mktemp("synth") / "raw00"
    _generate(out, EXACT)
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _truth(raw: Path) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(raw / "truth.ply"))
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


# ----------------------------------------------------------------------------- layout
def test_layout_is_kitti_devkit_and_pykitti(exact_raw: Path) -> None:
    from PIL import Image

    root = exact_raw / "dataset"
    sd = root / "sequences" / "00"
    names = [kitti.frame_name(i, "png") for i in range(3)]
    assert names == ["000000.png", "000001.png", "000002.png"]
    for cam, mode in zip(kitti.CAMERAS, ("L", "L", "RGB", "RGB")):
        assert sorted(p.name for p in (sd / cam).iterdir()) == names
        with Image.open(sd / cam / names[0]) as im:
            assert (im.mode, im.size) == (mode, (310, 94))
    assert sorted(p.name for p in (sd / "velodyne").iterdir()) == [n.replace("png", "bin") for n in names]
    for p in (sd / "velodyne").iterdir():
        assert p.stat().st_size % 16 == 0 and p.stat().st_size > 0
        pts = np.fromfile(p, dtype=np.float32).reshape(-1, 4)
        assert np.all(np.isfinite(pts)) and np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
    calib_lines = (sd / "calib.txt").read_text().splitlines()
    assert [ln.split(":")[0] for ln in calib_lines] == ["P0", "P1", "P2", "P3", "Tr"]
    assert all(len(ln.split(":")[1].split()) == 12 for ln in calib_lines)
    pose_rows = (root / "poses" / "00.txt").read_text().splitlines()
    assert len(pose_rows) == 3 and all(len(r.split()) == 12 for r in pose_rows)
    assert np.allclose(np.array(pose_rows[0].split(), float).reshape(3, 4), np.eye(4)[:3], atol=1e-9)
    times = np.loadtxt(sd / "times.txt")
    assert np.allclose(times, np.arange(3) / 10.0)
    seq = kitti.open_raw(exact_raw).validate(cameras=(0, 1, 2, 3))
    assert len(seq) == 3 and seq.image_size == (310, 94)
    meta = json.loads((exact_raw / "meta.json").read_text())
    assert (meta["source"], meta["seq"], meta["synthetic"], meta["seed"]) == ("synthetic", "00", True, 0)
    assert meta["params"]["synth"]["frames"] == 3
    assert (exact_raw / "truth.ply").stat().st_size > 0


def test_calibration_is_kitti_like(exact_raw: Path) -> None:
    calib = kitti.open_raw(exact_raw).calib
    assert calib.baseline == pytest.approx(0.54, abs=1e-9)
    assert calib.baseline_grey == pytest.approx(0.537, abs=1e-9)
    assert calib.T_cam2_cam0[0, 3] == pytest.approx(0.06)      # P2[0,3] / fx, as KITTI's +45.4/718.9
    assert calib.P[1][0, 3] == pytest.approx(-F * 0.537)        # cam1 right of cam0
    assert np.allclose(calib.T_cam0_velo, true_T_cam0_velo(load_params(PARAMS, EXACT).synth))


# ----------------------------------------------------------------------------- geometry
def test_truth_points_have_stereo_disparity_f_b_over_z(exact_raw: Path) -> None:
    seq = kitti.open_raw(exact_raw)
    v, _ = _truth(exact_raw)
    X0 = (np.linalg.inv(seq.poses[0]) @ np.c_[v, np.ones(len(v))].T)      # world -> cam0, (4, N)
    P2, P3 = seq.calib.P[2], seq.calib.P[3]
    x2, x3 = P2 @ X0, P3 @ X0
    front = x2[2] > 2.0
    x2, x3 = x2[:, front], x3[:, front]
    X0 = X0[:, front]
    u2, v2, u3 = x2[0] / x2[2], x2[1] / x2[2], x3[0] / x3[2]
    vis = (u2 >= 0) & (u2 < 310) & (v2 >= 0) & (v2 < 94)
    assert vis.sum() > 100
    z2 = (seq.calib.T_cam2_cam0 @ X0)[2]                                  # depth in cam2
    np.testing.assert_allclose((u2 - u3)[vis], F * 0.54 / z2[vis], rtol=1e-9)
    np.testing.assert_allclose(v2[vis], (x3[1] / x3[2])[vis], atol=1e-9)  # rectified: same row


def _cast_depth(rs: object, K: np.ndarray, pose: np.ndarray, w: int, h: int, du: float, dv: float) -> np.ndarray:
    """(h, w) depth along the optical axis of rays through pixel (u + du, v + dv), integer centres."""
    import open3d as o3d

    u, v = np.meshgrid(np.arange(w) + du, np.arange(h) + dv)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((h, w))], -1) @ pose[:3, :3].T
    rays = np.concatenate([np.broadcast_to(pose[:3, 3], d.shape), d], -1).astype(np.float32)
    return rs.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()  # ray z-component is 1: t = depth


def _cam2_depth(params, seq: kitti.KittiSequence) -> np.ndarray:
    """The generator's own cam2 depth render of frame 0 (metres, 0 = sky)."""
    plan = plan_sequence(params.synth, "00")
    rig = CameraRig(plan.scene, params.synth, params.render.platform)
    try:
        return rig.render(plan.trajectory.T_G_cam0[0] @ np.linalg.inv(seq.calib.T_cam_cam0(2)))[1]
    finally:
        rig.close()


def _stereo_warp_error(seq: kitti.KittiSequence, depth: np.ndarray, margin: float):
    """``err(shift)``: median over textured pixels of the max-over-RGB difference between
    image_2 and image_3 sampled at ``u - f b / z + shift`` (frame 0), and how many pixels count."""
    import cv2

    left, right = (seq.image(c, 0).astype(np.float32) for c in (2, 3))
    vv, uu = np.mgrid[0:94, 0:310].astype(np.float32)
    disp = np.where(depth > 0, F * 0.54 / np.maximum(depth, 1e-6), 0).astype(np.float32)
    grad = np.abs(cv2.Sobel(left.mean(axis=2), cv2.CV_32F, 1, 0))
    ok = (depth > 0) & (uu - disp > margin) & (grad > 20)

    def err(shift: float) -> float:
        warped = cv2.remap(right, uu - disp + shift, vv, cv2.INTER_LINEAR)
        return float(np.median(np.abs(warped - left).max(axis=2)[ok]))

    return err, int(ok.sum())


def test_rendered_depth_matches_calibration_and_truth(exact_raw: Path) -> None:
    """cam2's rendered depth at frame 0 agrees with a ray cast of truth.ply through K and P2.

    pyrender reads depth from one multisample position, up to half a pixel off the centre, so
    each pixel's depth must lie within the depths cast through its four corners (KITTI pixel
    centres at integers): a calibration or principal-point error of a pixel fails on the road.
    """
    import open3d as o3d

    params = load_params(PARAMS, EXACT)
    seq = kitti.open_raw(exact_raw)
    depth = _cam2_depth(params, seq)
    assert depth.shape == (94, 310)
    v, f = _truth(exact_raw)
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    K, pose2 = seq.calib.K(2), seq.poses_cam(2)[0]
    z = np.stack([_cast_depth(rs, K, pose2, 310, 94, du, dv) for du in (-0.5, 0.5) for dv in (-0.5, 0.5)])
    hit = np.all(np.isfinite(z), axis=0) & (depth > 0)
    lo, hi = z.min(axis=0)[hit], z.max(axis=0)[hit]
    assert hit.mean() > 0.5
    inside = (depth[hit] >= lo * 0.999 - 1e-3) & (depth[hit] <= hi * 1.001 + 1e-3)
    assert inside.mean() > 0.97
    # Pixels whose whole footprint sees no surface are sky in the render too (a few see a
    # sub-pixel pole between the corner rays).
    sky = np.all(~np.isfinite(z), axis=0)
    assert sky.sum() > 100 and (depth[sky] == 0).mean() > 0.99

    # The written stereo pair obeys P2/P3: image_3 sampled at u - f b / z reproduces image_2.
    err, n_ok = _stereo_warp_error(seq, depth, margin=2)
    assert n_ok > 200
    # Aligned to sensor noise (max over RGB of |N(0, 2 sqrt 2)| has median ~4.3 grey levels);
    # a one-pixel disparity error doubles it.
    noise = params.synth.image_noise
    assert err(0.0) < 2.5 * noise
    assert err(0.0) < 0.6 * min(err(-1.0), err(1.0))


def test_rectification_error_shifts_the_stereo_pair_by_focal_tan_yaw(tmp_path: Path) -> None:
    """With ``synth.stereo_yaw_deg`` = atan(1 / f), image_3 is one pixel right of where P2/P3
    put it at the image centre (a yaw moves pixel u by f (1 + (u / f)^2) yaw, so up to 1.7 px at
    the sides): sampling it at u - f b / z + 1 matches image_2 best, the calibrated u - f b / z
    does not."""
    yaw = float(np.degrees(np.arctan(1.0 / F)))
    over = [o for o in EXACT if not o.startswith("synth.stereo_yaw_deg")] + [f"synth.stereo_yaw_deg={yaw}"]
    raw = tmp_path / "raw00"
    _generate(raw, over)
    seq = kitti.open_raw(raw)
    err, n_ok = _stereo_warp_error(seq, _cam2_depth(load_params(PARAMS, over), seq), margin=3)
    assert n_ok > 200
    assert err(1.0) < 0.6 * err(0.0) and err(1.0) < err(2.0)


def test_stereo_yaw_spread_draws_one_yaw_per_sequence_within_the_range() -> None:
    """Domain randomisation: spread 0 gives every seed ``stereo_yaw_deg`` exactly; a spread s
    draws from [yaw - s, yaw + s], the same for the same seed, different between seeds; a
    negative spread is refused by name."""
    cfg = load_params(PARAMS, TINY + ["synth.stereo_yaw_deg=0.02"]).synth
    assert {stereo_yaw(cfg, s) for s in range(20)} == {0.02}
    cfg = dataclasses.replace(cfg, stereo_yaw_spread_deg=0.05)
    yaws = [stereo_yaw(cfg, s) for s in range(200)]
    assert all(-0.03 <= y <= 0.07 for y in yaws)
    assert min(yaws) < -0.02 and max(yaws) > 0.06          # the draws cover the range
    assert len(set(yaws)) == 200 and stereo_yaw(cfg, 7) == yaws[7]
    with pytest.raises(InputError, match="stereo_yaw_spread_deg"):
        stereo_yaw(dataclasses.replace(cfg, stereo_yaw_spread_deg=-0.01), 0)


def test_stereo_yaw_spread_moves_only_the_right_camera(tmp_path: Path, exact_raw: Path) -> None:
    """The drawn yaw turns image_3 only: image_2, the scans and the poses are byte for byte
    those of the same sequence without a spread, and meta.json records the yaw drawn."""
    over = EXACT + ["synth.stereo_yaw_spread_deg=0.5"]
    meta = _generate(tmp_path / "dr", over)
    assert meta["stereo_yaw_deg"] == stereo_yaw(load_params(PARAMS, over).synth, meta["seed"]) != 0.0
    a, b = _files(tmp_path / "dr"), _files(exact_raw)
    assert sorted(a) == sorted(b)
    differ = {Path(k).parts[-2] if "sequences" in k else Path(k).name for k in a if a[k] != b[k]}
    assert differ == {"image_3", kitti.META_FILE}


def test_lidar_points_land_on_truth_mesh(exact_raw: Path) -> None:
    import open3d as o3d

    seq = kitti.open_raw(exact_raw)
    v, f = _truth(exact_raw)
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    noise = load_params(PARAMS, EXACT).synth.lidar.range_noise
    for i in range(len(seq)):
        pts = seq.velodyne(i)
        assert len(pts) > 1000
        w = (seq.poses_velo()[i] @ np.c_[pts[:, :3], np.ones(len(pts))].T)[:3].T
        dist = rs.compute_distance(o3d.core.Tensor(w.astype(np.float32))).numpy()
        assert np.median(dist) < noise                                     # |N(0, s)| median 0.67 s
        assert np.percentile(dist, 95) < 4 * noise


def test_calibration_error_rotates_tr_by_the_configured_angle() -> None:
    cfg = load_params(PARAMS, TINY + ["synth.calib_error_deg=0.5"]).synth
    T_true, T_w = true_T_cam0_velo(cfg), written_T_cam0_velo(cfg, np.random.default_rng(3))
    R = T_w[:3, :3] @ T_true[:3, :3].T
    assert np.rad2deg(np.arccos((np.trace(R) - 1) / 2)) == pytest.approx(0.5, abs=1e-6)


# ----------------------------------------------------------------------------- determinism
def test_same_seed_gives_byte_identical_files(tmp_path: Path, exact_raw: Path) -> None:
    _generate(tmp_path / "a", EXACT)
    a, b = _files(tmp_path / "a"), _files(exact_raw)
    assert sorted(a) == sorted(b)
    assert [k for k in a if a[k] != b[k]] == []


def test_different_sequences_differ() -> None:
    cfg = load_params(PARAMS, TINY).synth
    a, b = plan_sequence(cfg, "00"), plan_sequence(cfg, "05")
    assert not np.allclose(a.trajectory.T_G_cam0[-1], b.trajectory.T_G_cam0[-1])
    assert a.scene.layout != b.scene.layout or a.scene.lighting.ambient != b.scene.lighting.ambient


def test_trajectory_steps_and_rigid_poses() -> None:
    cfg = load_params(PARAMS, TINY + ["synth.frames=20"]).synth
    traj = plan_sequence(cfg, "06").trajectory
    poses = traj.poses_world()
    kitti.check_rigid(poses, "synthetic poses")
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.mean() == pytest.approx(cfg.step, rel=0.1)
    assert np.allclose(poses[0], np.eye(4), atol=1e-12)
    # Camera y axis (down) points at the road: cam0 is cam0_height above it.
    assert np.allclose(traj.T_G_cam0[:, 2, 3], cfg.vehicle.cam0_height)


# ----------------------------------------------------------------------------- stage
def test_stage_unknown_sequence_names_it(tmp_path: Path) -> None:
    args = synthesize.argparse.Namespace(seq="x1", out=tmp_path / "raw")
    with pytest.raises(InputError, match=r"'x1'.*synth\.seed_base"):
        synthesize.main(args, load_params(PARAMS, TINY))
    assert not (tmp_path / "raw").exists()


def test_unlisted_numeric_sequence_seeds_from_seed_base() -> None:
    cfg = load_params(PARAMS, TINY + ["synth.seed_base=70"]).synth
    assert seed_of(cfg, "07") == 70 + 7 and seed_of(cfg, "12") == 70 + 12
    assert all(seed_of(cfg, s) == seed for s, seed in cfg.seeds.items())   # listed seeds win
    # the same street as listing that seed under synth.seeds
    listed = dataclasses.replace(cfg, seeds={**cfg.seeds, "07": 77}, seed_base=0)
    a, b = plan_sequence(cfg, "07"), plan_sequence(listed, "07")
    assert a.seed == b.seed == 77 and np.array_equal(a.trajectory.T_G_cam0, b.trajectory.T_G_cam0)
    assert a.scene.layout == b.scene.layout


def test_two_sequences_with_one_seed_are_refused(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = load_params(PARAMS, TINY).synth
    clash = cfg.seeds["05"] - 7   # 07 then gets the seed of 05
    msg = f"sequences 05, 07 share seed {cfg.seeds['05']}"
    with pytest.raises(InputError, match=rf"{msg} .*synth\.seed_base {clash}\)"):
        check_seeds(dataclasses.replace(cfg, seed_base=clash), ["00", "05", "06", "07"])
    assert check_seeds(cfg, ["00", "05", "06", "07"])["07"] == cfg.seed_base + 7
    out = tmp_path / "raw07"
    with pytest.raises(SystemExit) as exc:
        synthesize.run_stage("synthesize", synthesize._paths, synthesize.main,
                             ["--params", str(PARAMS), "07", str(out), *TINY, f"synth.seed_base={clash}",
                              'data.sequences=["00","05","06","07"]'])
    assert exc.value.code == 2 and msg in caplog.text
    assert not out.exists() and not list(tmp_path.glob(".raw07*"))


def test_sequence_added_on_the_command_line(tmp_path: Path) -> None:
    """The README's forms: stage overrides (Hydra grammar) and ``dvc exp run -S`` (DVC applies
    the same grammar to params.yaml)."""
    from dvc.utils.hydra import apply_overrides

    added = ['data.sequences=["00","05","06","07"]', "synth.seed_base=70"]
    out = tmp_path / "raw07"
    synthesize.run_stage("synthesize", synthesize._paths, synthesize.main,
                         ["--params", str(PARAMS), "07", str(out), *TINY, *added])
    meta = json.loads((out / "meta.json").read_text())
    assert (meta["seq"], meta["seed"]) == ("07", 77)
    assert len(kitti.open_raw(out).validate()) == 3
    edited = tmp_path / "params.yaml"
    shutil.copy(PARAMS, edited)
    apply_overrides(str(edited), added)
    p = load_params(edited)
    assert p.data.sequences == ["00", "05", "06", "07"] and seed_of(p.synth, "07") == 77


def test_stage_kitti_mode_validates_and_writes_meta_only(tmp_path: Path, exact_raw: Path) -> None:
    root = tmp_path / "kitti"
    shutil.copytree(exact_raw / "dataset", root)
    out = tmp_path / "raw"
    synthesize.run_stage("synthesize", synthesize._paths, synthesize.main,
                         ["--params", str(PARAMS), "00", str(out), "data.source=kitti",
                          f"data.kitti_root={root}"])
    assert [p.name for p in out.iterdir()] == ["meta.json"]
    meta = json.loads((out / "meta.json").read_text())
    assert meta == {"source": "kitti", "root": str(root.resolve()), "seq": "00", "frames": 3}
    assert len(kitti.open_raw(out).validate()) == 3


def test_stage_kitti_mode_missing_tr_names_calib(tmp_path: Path, exact_raw: Path,
                                                  caplog: pytest.LogCaptureFixture) -> None:
    root = tmp_path / "kitti"
    shutil.copytree(exact_raw / "dataset", root)
    calib = root / "sequences" / "00" / "calib.txt"
    calib.write_text("".join(ln + "\n" for ln in calib.read_text().splitlines() if not ln.startswith("Tr")))
    args = synthesize.argparse.Namespace(seq="00", out=tmp_path / "raw")
    params = load_params(PARAMS, ["data.source=kitti", f"data.kitti_root={root}"])
    with pytest.raises(kitti.KittiFormatError, match=r"calib\.txt.*'Tr'"):
        synthesize.main(args, params)
    assert not (tmp_path / "raw").exists()
    with pytest.raises(SystemExit) as exc:
        synthesize.run_stage("synthesize", synthesize._paths, synthesize.main,
                             ["--params", str(PARAMS), "00", str(tmp_path / "raw"), "data.source=kitti",
                              f"data.kitti_root={root}"])
    assert exc.value.code == 2 and not (tmp_path / "raw").exists()
    assert f"{calib}" in caplog.text and "'Tr'" in caplog.text


# ----------------------------------------------------------------------------- building blocks
def test_box_normals_point_outwards_and_faces_wind_with_them() -> None:
    R = prim.frame_from_x(np.array([1.0, 1.0, 0.0]))
    b = prim.box(np.array([1.0, 2.0, 0.0]), R, (2.0, 1.0, 3.0), "concrete", bottom=True)
    centre = np.array([1.0, 2.0, 0.0]) + R @ np.array([1.0, 0.5, 1.5])
    assert len(b.faces) == 12
    tri = b.vertices[b.faces]
    n_geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outward = tri.mean(axis=1) - centre
    assert np.all(np.einsum("ij,ij->i", n_geo, outward) > 0)
    assert np.all(np.einsum("ij,ij->i", n_geo, b.normals[b.faces[:, 0]]) > 0)
    area = 0.5 * np.linalg.norm(n_geo, axis=1).sum()
    assert area == pytest.approx(2 * (2 * 1 + 2 * 3 + 1 * 3))


def test_textures_tile_and_strength_scales_contrast() -> None:
    n = tx.fbm(np.random.default_rng(0), (64, 64), 2.0)
    assert n.shape == (64, 64) and abs(n.mean()) < 1e-9 and n.std() == pytest.approx(1.0)
    # Periodic: the wrap-around step is no larger than typical neighbour steps.
    assert np.abs(n[0] - n[-1]).mean() < 2 * np.abs(np.diff(n, axis=0)).mean()
    strong = tx.brick(np.random.default_rng(1), 64, 1.0, 3.0).astype(float)
    flat = tx.brick(np.random.default_rng(1), 64, 0.0, 3.0).astype(float)
    assert strong.std() > 10 and flat.std(axis=(0, 1)).max() < 0.6


def test_moving_cars_move_and_are_not_in_truth(exact_raw: Path) -> None:
    params = load_params(PARAMS, TINY + ["synth.moving_cars=2"])
    plan = plan_sequence(params.synth, "00")
    assert len(plan.scene.moving) == 2 and plan.scene.layout["moving_cars"] == 2
    for car in plan.scene.moving:
        travel = np.linalg.norm(car.poses[1:, :3, 3] - car.poses[:-1, :3, 3], axis=1)
        lo, hi = params.synth.scene.moving_car_speed
        assert np.all((travel > 0.9 * lo) & (travel < 1.1 * hi))
    static = load_params(PARAMS, EXACT)
    n_static = sum(len(p.faces) for p in plan_sequence(static.synth, "00").scene.static)
    assert sum(len(p.faces) for p in plan.scene.static) == n_static  # moving cars not in the static set


@pytest.mark.parametrize("override, key", [("synth.frames=0", "synth.frames"),
                                           ("synth.scene.lanes=1", "synth.scene.lanes"),
                                           ("synth.lidar.offset=[0.0,1.0]", "synth.lidar.offset")])
def test_bad_synth_params_fail_naming_the_key(tmp_path: Path, override: str, key: str) -> None:
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        _generate(tmp_path / "raw", TINY + [override])
