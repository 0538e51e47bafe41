"""``meshedup correct`` (meshedup.apps.correct) on a tiny synthetic sequence the model never saw: the
outputs, corrected = camera inverse depth - Δ* (clamped), the corrected mesh, the normalisation
warning, and the input errors (one line naming the file, exit 2, no output left)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fixtures_learning import TINY_OVERRIDES
from meshedup.io import kitti
from meshedup.core import store
from meshedup.apps.cli import main
from meshedup.core.config import load_params
from render_fixtures import fused_like_mesh, write_mesh, write_sequence

ROOT = Path(__file__).resolve().parents[1]
W, H, FOCAL = 192, 144, 140.0
"""Full-size cam2 images; the model's scale 0.25 gives 48 x 36 views."""
K = np.array([[FOCAL, 0, (W - 1) / 2], [0, FOCAL, (H - 1) / 2], [0, 0, 1]])
N = 5
OVERRIDES = ["render.backend=raycast", "render.scales=[0.25]", "render.workers=1",
             "render.write_exr=false", *TINY_OVERRIDES]
CLI_SET = [a for o in ("render.backend=raycast", "train.device=cpu", "train.threads=1") for a in ("-S", o)]


def _poses(n: int, x0: float, z0: float) -> np.ndarray:
    """cam2 -> world: sideways from x0 at depth offset z0, looking along +z at the scene."""
    T = np.repeat(np.eye(4)[None], n, 0)
    T[:, 0, 3] = x0 + np.linspace(0.0, 0.6, n)
    T[:, 2, 3] = z0
    return T


def _sequence(root: Path, seq: str, seed: int, poses: np.ndarray, scale: float = 1.0) -> dict[str, Path]:
    """Raw KITTI-layout folder and a camera (noisy) + laser (clean) TSDF mesh of the scene."""
    raw = write_sequence(root / "raw" / seq, poses, K, W, H, seq=seq, seed=seed)
    v, f, c = fused_like_mesh(seed=seed, noise=0.03)
    cam = write_mesh(root / "fused" / seq / "camera.ply", v * scale, f, c)
    v, f, c = fused_like_mesh(seed=seed + 100, noise=0.0)
    write_mesh(root / "fused" / seq / "laser.ply", v, f, c)
    sd = raw / "dataset" / "sequences" / seq
    return {"mesh": cam, "calib": sd / "calib.txt", "poses": raw / "dataset" / "poses" / f"{seq}.txt",
            "images": sd / "image_2"}


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A model trained (tiny) on rendered sequences 00 and 05; sequence 06 is held out."""
    from meshedup.targets.groundtruth import build_groundtruth
    from meshedup.render.sequence import open_inputs, render_sequence
    from meshedup.learn.train import train_model

    root = tmp_path_factory.mktemp("correct")
    params = load_params(ROOT / "params.yaml", OVERRIDES)
    feats, gts = [], []
    for k, seq in enumerate(("00", "05")):
        _sequence(root, seq, k, _poses(N + 1, -0.5 + 0.2 * k, -0.5 * k))
        f, g = root / "features" / f"{seq}.zarr", root / "gt" / f"{seq}.zarr"
        render_sequence(open_inputs(root / "raw" / seq, root / "fused" / seq), params, f)
        build_groundtruth(f, g, params.data.A)
        feats.append(f)
        gts.append(g)
    train_model(params, feats, gts, root / "models" / "06")
    test = _sequence(root, "06", 7, _poses(N, -0.3, -0.8))
    return {"root": root, "model": root / "models" / "06" / "model.pt", "params": params, **test}


def _argv(p: dict, out: Path, **changed: Path) -> list[str]:
    a = {**{k: p[k] for k in ("mesh", "calib", "poses", "images")}, **changed}
    return ["correct", str(changed.get("model", p["model"])), "--mesh", str(a["mesh"]),
            "--calib", str(a["calib"]), "--poses", str(a["poses"]), "--images", str(a["images"]),
            "--out", str(out), "--params", str(ROOT / "params.yaml"), "--domain", "synthetic", *CLI_SET]


def test_correct_writes_corrected_depth_and_mesh(project: dict, tmp_path: Path, capsys) -> None:
    import open3d as o3d

    from meshedup.io.exr import frame_path, read_frame
    from meshedup.depth.metrics import correct
    from meshedup.learn.predict import Predictor
    from meshedup.render.camera import Camera, pixel_rays, scale_intrinsics
    from meshedup.render.backends import open_backend
    from meshedup.core.channels import CHANNELS
    from meshedup.render.sequence import render_frame
    from meshedup.render.triangles import load_mesh

    out = tmp_path / "out"
    assert main(_argv(project, out)) == 0
    err = capsys.readouterr().err
    assert "warning" not in err  # an unseen sequence of the same kind of scene
    p = Predictor.load(project["model"])
    assert "06" not in [Path(str(s)).stem for s in p.meta["train_sequences"]]
    g = store.open_group(out / "pred.zarr", "s0.25")
    arrays = {k: np.asarray(g[k]) for k in ("invdepth", "delta", "camera_invdepth", "confidence", "applied")}
    for a in arrays.values():
        assert a.shape == (N, 36, 48) and a.dtype == np.float32
    assert (arrays["camera_invdepth"] > 0).mean() > 0.15
    # the mesh's own inverse depth and Δ* as the render stage's renderer and the predictor give them
    params = project["params"]
    A, min_inv = float(p.meta["A"]), float(p.meta["A"]) / params.render.zfar
    Ks, w, h = scale_intrinsics(K, W, H, 0.25)
    np.testing.assert_allclose(g.attrs["K"], Ks)
    mesh = load_mesh(project["mesh"])
    be = open_backend("raycast", {"camera": mesh, "laser": mesh}, params.render.znear, params.render.zfar)
    poses = kitti.read_poses(project["poses"]) @ np.linalg.inv(kitti.read_calib(project["calib"]).T_cam_cam0(2))
    for i in (0, N - 1):
        image = kitti.read_image(project["images"] / kitti.frame_name(i, "png"))
        feats, _ = render_frame(be, {"camera": mesh, "laser": mesh}, Camera(Ks, w, h, poses[i]), image, A,
                                pixel_rays(Ks, w, h), {"camera": (params.render.znear, params.render.zfar)})
        feats[[CHANNELS.index("laser_invdepth"), CHANNELS.index("laser_valid")]] = 0.0  # no laser
        inv_c = feats[CHANNELS.index("invdepth")]
        np.testing.assert_allclose(arrays["camera_invdepth"][i], inv_c, atol=1e-6)
        pr = p.predict_all(feats[None], CHANNELS)
        np.testing.assert_allclose(arrays["delta"][i], pr.raw[0], atol=1e-5)
        np.testing.assert_allclose(arrays["confidence"][i], pr.scale[0], rtol=1e-4, atol=1e-7)
        applied = arrays["applied"][i] > 0
        np.testing.assert_array_equal(applied, pr.applied[0])
        corr, clamped = correct(inv_c, arrays["delta"][i], min_inv)
        np.testing.assert_allclose(arrays["invdepth"][i][applied], np.where(clamped, 0.0, corr)[applied], atol=1e-6)
        # where the gate abstains nothing changes: the surface as it was, holes still holes
        np.testing.assert_array_equal(arrays["invdepth"][i][~applied], inv_c[~applied])
        ys, xs = np.nonzero((inv_c > 0) & applied)
        for y, x in list(zip(ys, xs))[:: max(1, len(ys) // 5)]:  # a few surface pixels, by hand
            expect = inv_c[y, x] - arrays["delta"][i][y, x]
            assert arrays["invdepth"][i][y, x] == pytest.approx(expect if expect >= min_inv else 0.0, abs=1e-6)
        chans, header = read_frame(frame_path(out / "exr", 0.25, i))
        for k, a in arrays.items():
            np.testing.assert_array_equal(chans[k], a[i])
        np.testing.assert_allclose(header["pose"], poses[i])
    assert len(list((out / "exr" / "s0.25").glob("*.exr"))) == N
    m = o3d.io.read_triangle_mesh(str(out / "corrected.ply"))
    assert len(m.triangles) > 100
    import json

    summary = json.loads((out / "correct.json").read_text())
    assert summary["frames"] == N and summary["warning"] is None
    assert summary["mesh"]["triangles"] == len(m.triangles)
    # the model card: what it was trained on, at which scale, with which gate
    assert summary["model"]["train_sequences"] == ["00", "05"] and summary["model"]["scale"] == 0.25
    assert summary["model"]["gate_k"] == p.gate_k and "val/rmse" in summary["model"]["validation"]
    assert summary["scale"] == 0.25 and summary["model"]["gate_k_applied"] == p.gate_at(0.25)
    assert summary["view_check"]["frames_in_view"] == N
    # per-vertex confidence in the PLY, beside the geometry open3d reads
    from meshedup.apps.correct import read_vertex_attributes

    attrs = read_vertex_attributes(out / "corrected.ply")
    err_m = attrs["expected_error_m"]
    assert 0 <= np.nanmin(attrs["corrected"]) and np.nanmax(attrs["corrected"]) <= 1
    assert len(err_m) == len(m.vertices) and np.isfinite(err_m).mean() > 0.5 and np.nanmin(err_m) > 0
    assert summary["mesh"]["vertices_with_confidence"] == int(np.isfinite(err_m).sum())


def test_warns_when_features_lie_outside_the_training_normalisation(project: dict, tmp_path: Path, capsys) -> None:
    v, f, c = fused_like_mesh(seed=7, noise=0.03)
    big = write_mesh(tmp_path / "big.ply", v * 3.0, f, c)  # in other units: triangle areas x 9
    out = tmp_path / "out"
    assert main(_argv(project, out, mesh=big)) == 0
    err = capsys.readouterr().err
    assert "meshedup correct: warning:" in err and "area" in err and "training normalisation" in err
    assert (out / "corrected.ply").is_file()


def _drop_line(src: Path, dst: Path, prefix: str) -> Path:
    dst.write_text("".join(l + "\n" for l in src.read_text().splitlines() if not l.startswith(prefix)))
    return dst


def test_on_another_calibration_the_learnt_offset_is_withheld(project: dict, tmp_path: Path, capsys) -> None:
    """The same held-out scene seen by a rig of 10 % longer focal length: the model's offset is
    that of its training sequences' calibration, so it is not applied, and correct.json says so."""
    import json

    K2 = K.copy()
    K2[0, 0] = K2[1, 1] = 1.1 * FOCAL
    raw = write_sequence(tmp_path / "raw" / "06", _poses(N, -0.3, -0.8), K2, W, H, seq="06", seed=7)
    sd = raw / "dataset" / "sequences" / "06"
    argv = _argv(project, tmp_path / "out", calib=sd / "calib.txt", poses=raw / "dataset" / "poses" / "06.txt",
                 images=sd / "image_2")
    assert main(argv) == 0
    assert "offset is withheld" in capsys.readouterr().err
    card = json.loads((tmp_path / "out" / "correct.json").read_text())["model"]
    # focal lengths at the model's scale 0.25: 35 px learnt, 38.5 px here
    assert "35" in card["offset_withheld"] and "38.5" in card["offset_withheld"] and not card["abstains"]
    assert main(_argv(project, tmp_path / "own")) == 0  # ... and its own rig: the offset applies
    assert json.loads((tmp_path / "own" / "correct.json").read_text())["model"]["offset_withheld"] is None


@pytest.mark.parametrize("case", ["model", "mesh", "poses", "calib"])
def test_input_errors_name_the_file_and_leave_nothing(project: dict, tmp_path: Path, capsys, case: str) -> None:
    changed: dict[str, Path] = {}
    if case == "model":
        changed["model"] = named = tmp_path / "missing" / "model.pt"
    elif case == "mesh":
        changed["mesh"] = named = tmp_path / "nope.ply"
    elif case == "poses":  # one pose fewer than images
        rows = project["poses"].read_text().splitlines()
        changed["poses"] = tmp_path / "poses.txt"
        changed["poses"].write_text("\n".join(rows[:-1]) + "\n")
        named = changed["poses"]
    else:
        changed["calib"] = named = _drop_line(project["calib"], tmp_path / "calib.txt", "P2:")
    out = tmp_path / "out"
    assert main(_argv(project, out, **changed)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("meshedup correct: ") and str(named) in err[0]
    if case == "calib":
        assert "P2" in err[0]
    if case == "poses":
        assert f"{N} images but {N - 1} poses" in err[0]
    assert not out.exists() and not list(tmp_path.glob(".out.tmp-*"))


def test_existing_output_is_refused(project: dict, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert main(_argv(project, out)) == 2
    assert "already exists" in capsys.readouterr().err and (out / "keep.txt").is_file()


def test_a_mesh_out_of_view_is_an_error(project: dict, tmp_path: Path, capsys) -> None:
    poses = kitti.read_poses(project["poses"])
    poses[:, 0, 3] += 1000.0  # the trajectory moved far away from the mesh
    kitti.write_poses(tmp_path / "poses.txt", poses)
    out = tmp_path / "out"
    assert main(_argv(project, out, poses=tmp_path / "poses.txt")) == 2
    err = capsys.readouterr().err
    assert "check in-view failed" in err and "in only 0 of 5 frames" in err and str(project["mesh"]) in err
    assert not out.exists() and not list(tmp_path.glob(".out.tmp-*"))


REAL_DRIVE = ROOT / "tests" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0013_sync"


@pytest.fixture(scope="module")
def real_snippet(project: dict, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The in-repo real KITTI frames as KITTI odometry, an Open3D trajectory JSON and a COLMAP
    text model, with the camera mesh that stereo and fusion make of them."""
    from meshedup.io import cameras as cm
    from meshedup.io.kitti_raw import read_drive, write_raw_dir
    from meshedup.recon import fusion, stereo

    root = tmp_path_factory.mktemp("real")
    params = load_params(ROOT / "params.yaml", ["fusion.camera_sdf_trunc=1.5", "stereo.workers=1"])
    raw = root / "raw"
    write_raw_dir(read_drive(REAL_DRIVE), raw, "13")
    stereo.run(raw, root / "stereo.zarr", params)
    seq = kitti.KittiSequence(raw / "dataset", "13")
    mesh, _ = fusion.fuse_camera(seq, root / "stereo.zarr", params.fusion)
    fusion.write_mesh(root / "camera.ply", mesh)
    files = {"mesh": root / "camera.ply", "calib": seq.seq_dir / "calib.txt", "poses": seq.poses_path,
             "images": seq.seq_dir / "image_2"}
    rig = cm.read_kitti(files["calib"], files["poses"], files["images"])
    cm.write_open3d(rig, root / "trajectory.json")
    cm.write_colmap(rig, root / "colmap")
    return {**files, "trajectory": root / "trajectory.json", "colmap": root / "colmap", "rig": rig}


def _run_format(project: dict, real: dict, out: Path, fmt: str) -> int:
    cams = {"kitti": ["--calib", str(real["calib"]), "--poses", str(real["poses"])],
            "open3d": ["--trajectory", str(real["trajectory"])], "colmap": ["--colmap", str(real["colmap"])]}[fmt]
    return main(["correct", str(project["model"]), "--mesh", str(real["mesh"]), *cams,
                 "--images", str(real["images"]), "--out", str(out), "--params", str(ROOT / "params.yaml"),
                 *CLI_SET])


@pytest.mark.slow
def test_real_frames_in_every_camera_format_give_the_same_correction(project: dict, real_snippet: dict,
                                                                      tmp_path: Path) -> None:
    import json

    import open3d as o3d

    outs = {}
    for fmt in ("kitti", "open3d", "colmap"):
        assert _run_format(project, real_snippet, tmp_path / fmt, fmt) == 0
        g = store.open_group(tmp_path / fmt / "pred.zarr", "s0.25")
        outs[fmt] = {k: np.asarray(g[k]) for k in ("invdepth", "delta", "camera_invdepth", "applied")}
    ref = outs["kitti"]
    assert ref["invdepth"].shape == (3, 94, 310) and (ref["camera_invdepth"] > 0).mean() > 0.3
    # a model trained on synthetic streets, given real images (--domain real, the default),
    # abstains: the mesh's depth as it was, and correct.json says why
    assert not ref["applied"].any() and np.array_equal(ref["invdepth"], ref["camera_invdepth"])
    card = json.loads((tmp_path / "kitti" / "correct.json").read_text())["model"]
    assert card["domain"] == "real" and "synthetic" in card["abstains"]
    assert card["offset_withheld"]  # KITTI's rectified intrinsics are not the fixture rig's
    for fmt in ("open3d", "colmap"):
        for k, a in outs[fmt].items():
            assert np.abs(a - ref[k]).max() <= 1e-5, (fmt, k)
    meshes = {f: o3d.io.read_triangle_mesh(str(tmp_path / f / "corrected.ply")) for f in outs}
    for fmt in ("open3d", "colmap"):
        assert len(meshes[fmt].triangles) == len(meshes["kitti"].triangles)
        np.testing.assert_allclose(np.asarray(meshes[fmt].vertices), np.asarray(meshes["kitti"].vertices), atol=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("mistake", ["inverted", "millimetres", "missing_intrinsics"])
def test_camera_mistakes_give_one_named_error_and_write_nothing(project: dict, real_snippet: dict,
                                                                tmp_path: Path, capsys, mistake: str) -> None:
    import json

    from meshedup.io import cameras as cm

    real = dict(real_snippet)
    if mistake == "inverted":  # world -> camera where camera -> world is expected
        rig = real["rig"]
        cm.write_open3d(cm.CameraRig(rig.K, rig.width, rig.height, np.stack([np.linalg.inv(T) for T in rig.poses]),
                                     rig.images), tmp_path / "t.json")
        assert np.allclose(np.reshape(json.loads((tmp_path / "t.json").read_text())["parameters"][1]["extrinsic"],
                                      (4, 4), order="F"), rig.poses[1])  # extrinsic = camera -> world
        real["trajectory"], fmt, expect = tmp_path / "t.json", "open3d", "check motion"
    elif mistake == "millimetres":
        import open3d as o3d

        m = o3d.io.read_triangle_mesh(str(real["mesh"]))
        m.scale(1000.0, center=np.zeros(3))
        o3d.io.write_triangle_mesh(str(tmp_path / "mm.ply"), m)
        real["mesh"], fmt, expect = tmp_path / "mm.ply", "kitti", "millimetres"
    else:
        (tmp_path / "c").mkdir()
        (tmp_path / "c" / "cameras.txt").write_text("1 PINHOLE 1242 375 721.5 721.5 609.6\n")
        (tmp_path / "c" / "images.txt").write_text((real["colmap"] / "images.txt").read_text())
        real["colmap"], fmt, expect = tmp_path / "c", "colmap", "PINHOLE needs 4 parameters, got 3"
    out = tmp_path / "out"
    if mistake == "inverted":
        # near-identity rotations: the mesh stays in view, so it is a warning (a car can reverse)
        assert _run_format(project, real, out, fmt) == 0
        err = [line for line in capsys.readouterr().err.splitlines() if expect in line]
        assert len(err) == 1 and "inverted" in err[0], err
        return
    assert _run_format(project, real, out, fmt) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0], err
    assert not out.exists() and not list(tmp_path.glob(".out.tmp-*"))


def test_at_another_scale_the_network_runs_at_its_own(project: dict, tmp_path: Path) -> None:
    """``--scale 0.5`` with a model trained at 0.25: each view is rendered at both scales, the
    network runs on the 0.25 one and its output is resized to 0.5 (Predictor with ``coarse``)."""
    from meshedup.learn.predict import Predictor
    from meshedup.render.camera import Camera, pixel_rays, scale_intrinsics
    from meshedup.render.backends import open_backend
    from meshedup.core.channels import CHANNELS
    from meshedup.render.sequence import render_frame
    from meshedup.render.triangles import load_mesh

    out = tmp_path / "out"
    assert main(_argv(project, out) + ["--scale", "0.5"]) == 0
    delta = np.asarray(store.open_group(out / "pred.zarr", "s0.5")["delta"])
    assert delta.shape == (N, 72, 96)
    p, params = Predictor.load(project["model"]), project["params"]
    A = float(p.meta["A"])
    mesh = load_mesh(project["mesh"])
    be = open_backend("raycast", {"camera": mesh, "laser": mesh}, params.render.znear, params.render.zfar)
    pose = (kitti.read_poses(project["poses"]) @ np.linalg.inv(kitti.read_calib(project["calib"]).T_cam_cam0(2)))[0]
    image = kitti.read_image(project["images"] / kitti.frame_name(0, "png"))
    views = []
    for s in (0.5, 0.25):
        Ks, w, h = scale_intrinsics(K, W, H, s)
        f, _ = render_frame(be, {"camera": mesh, "laser": mesh}, Camera(Ks, w, h, pose), image, A,
                            pixel_rays(Ks, w, h), {"camera": (params.render.znear, params.render.zfar)})
        f[[CHANNELS.index("laser_invdepth"), CHANNELS.index("laser_valid")]] = 0.0
        views.append(f[None])
    expect = p.predict_all(views[0], CHANNELS, scale=0.5, coarse=views[1]).raw[0]
    np.testing.assert_allclose(delta[0], expect, atol=1e-5)
    assert not np.allclose(delta[0], p.predict_all(views[0], CHANNELS).raw[0], atol=1e-5)  # not run at 0.5
