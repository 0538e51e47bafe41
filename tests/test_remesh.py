"""Re-fusion (meshedup.eval.remesh): an exact depth image of a plane re-fuses to that plane; which
pixels are integrated; the named input errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from meshedup.eval import mesh_metrics as mm
from meshedup.eval import remesh
from meshedup.core.config import load_params
from meshedup.recon.quality import scene_of

ROOT = Path(__file__).resolve().parents[1]
W, H, F = 160, 120, 100.0
"""Small pinhole views: size and focal length (pixels)."""
WALL = 10.0
"""Fronto-parallel wall at world z = WALL metres."""


@pytest.fixture(scope="module")
def params():
    return load_params(ROOT / "params.yaml")


def views(n: int, step: float) -> remesh.Views:
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    poses = np.repeat(np.eye(4)[None], n, 0)
    poses[:, 0, 3] = np.arange(n) * step  # sideways along x, looking along +z
    return remesh.Views(K=K, width=W, height=H, poses=poses)


def test_exact_depth_of_a_plane_refuses_to_that_plane(params) -> None:
    import open3d as o3d

    v = views(4, 0.5)
    depth = np.full((H, W), WALL, np.float32)
    mesh, stats = remesh.fuse_depths(v, [depth] * len(v.poses), params, "wall")
    assert stats.frames_integrated == 4
    z = np.asarray(mesh.vertices)[:, 2]
    voxel = params.fusion.voxel_length
    # faces of a TSDF are exact to a fraction of a voxel (edges are chamfered, not flat faces)
    assert np.median(np.abs(z - WALL)) < 0.05 * voxel
    assert np.percentile(np.abs(z - WALL), 99) < 0.25 * voxel
    # and the plane is there: the wall as seen, within one voxel, F-score 1 at a voxel
    half_w = WALL * (W / 2) / F
    x0, x1 = -half_w, v.poses[-1, 0, 3] + half_w
    y0, y1 = -WALL * (H / 2) / F, WALL * (H / 2) / F
    corners = np.array([[x0, y0, WALL], [x1, y0, WALL], [x1, y1, WALL], [x0, y1, WALL]])
    truth = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(corners),
                                      o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]])))
    inner = mm.sample_surface(truth, 0.1, 0)
    inner = inner[(inner[:, 0] > x0 + voxel) & (inner[:, 0] < x1 - voxel)
                  & (inner[:, 1] > y0 + voxel) & (inner[:, 1] < y1 - voxel)]
    m, _, _ = mm.compare(mesh, scene_of(truth), inner, [voxel], voxel, 0.05, 0)
    assert m["fscore"][mm.tau_key(voxel)]["f"] == pytest.approx(1.0, abs=0.01)
    assert m["accuracy_median"] < 0.05 * voxel


def test_depth_beyond_depth_max_is_not_integrated(params) -> None:
    from meshedup.recon.fusion import FusionError

    far = np.full((H, W), params.fusion.depth_max * 2, np.float32)
    with pytest.raises(FusionError, match="no frame has valid depth"):
        remesh.fuse_depths(views(2, 0.5), [far, far], params, "far")


def test_integrable_keeps_surface_and_enclosed_fills_within_the_radius_only() -> None:
    inv_c = np.zeros((21, 21), np.float32)
    inv_c[5, 5:16] = inv_c[15, 5:16] = inv_c[5:16, 5] = inv_c[5:16, 15] = 0.1  # a square ring of surface
    ring = inv_c > 0
    filled = np.full_like(inv_c, 0.1)
    yy, xx = np.mgrid[:21, :21]
    inside = (yy > 5) & (yy < 15) & (xx > 5) & (xx < 15)
    dist = np.minimum.reduce([yy - 5, 15 - yy, xx - 5, 15 - xx])  # to the ring, inside it
    keep = remesh.integrable(inv_c, filled, 2.0)
    np.testing.assert_array_equal(keep, ring | (inside & (dist <= 2)))
    # outside the ring the hole reaches the top row: open sky, dropped however near the surface
    assert not keep[~ring & ~inside].any() and not remesh.integrable(inv_c, filled, 10.0)[~ring & ~inside].any()
    assert remesh.integrable(inv_c, filled, 10.0)[inside].all()
    filled[10, 7] = 0.0  # the filler claims no surface there: not integrated
    assert not remesh.integrable(inv_c, filled, 2.0)[10, 7]
    np.testing.assert_array_equal(remesh.integrable(inv_c, filled, 0.0), ring)  # radius 0: the surface only
    assert not remesh.integrable(np.zeros_like(inv_c), filled, 5.0).any()  # nothing to grow from
    with pytest.raises(remesh.RemeshError, match="same"):
        remesh.integrable(inv_c, filled[:5], 1.0)


def test_depth_image_inverts_only_kept_pixels() -> None:
    inv = np.array([[0.5, 0.25], [0.0, 0.1]], np.float32)
    keep = np.array([[True, False], [True, True]])
    np.testing.assert_allclose(remesh.depth_image(inv, keep, 2.0), [[4.0, 0.0], [0.0, 20.0]], rtol=1e-6)


def test_strongest_filler_errors_name_the_file(tmp_path: Path) -> None:
    p = tmp_path / "details.json"
    with pytest.raises(remesh.RemeshError, match=f"{p}: not found"):
        remesh.strongest_filler(p, 0.25)
    p.write_text("{")
    with pytest.raises(remesh.RemeshError, match=f"{p}: not valid JSON"):
        remesh.strongest_filler(p, 0.25)
    p.write_text(json.dumps({"s0.5": {"strongest_filler": "inpaint"}}))
    with pytest.raises(remesh.RemeshError, match="s0.25.strongest_filler"):
        remesh.strongest_filler(p, 0.25)
    assert remesh.strongest_filler(p, 0.5) == "inpaint"


def test_views_of_names_missing_attributes(tmp_path: Path) -> None:
    from meshedup.core import store

    path = tmp_path / "f.zarr"
    store.create_group(path, {"poses": np.eye(4)[None]})
    store.create_group(path, {"K": np.eye(3), "width": 4}, group="s0.25")
    with pytest.raises(remesh.RemeshError, match=r"f.zarr/s0.25: attributes \['height'\] missing"):
        remesh.views_of(path, 0.25)


def test_load_mesh_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(remesh.RemeshError, match=f"{tmp_path / 'camera.ply'}: mesh not found"):
        remesh.load_mesh(tmp_path / "camera.ply")


def _plane_mesh(x0: float, x1: float, y0: float, y1: float, z: float):
    import open3d as o3d

    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v),
                                     o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]])))


SKY_ROWS = 30
"""Rows at the top of each view without a true surface (sky) in :func:`_fold_inputs` with ``sky``."""


def _fold_inputs(root: Path, params, n: int = 3, sky: bool = False) -> remesh.Inputs:
    """A wall at z = WALL seen by ``n`` views at the training scale. The camera sees it with a
    hole (a 20 x 20 pixel block); the corrector fills the hole exactly. With ``sky``: the top
    SKY_ROWS rows have no camera surface and no true surface (a truth store says so), and the
    corrector fills them with the wall's inverse depth, as a nearest filler does."""
    import open3d as o3d

    from meshedup.core import store

    scale = params.train.scale
    v = views(n, 0.5)
    inv = np.full((H, W), 1.0 / WALL, np.float32)
    inv_c = inv.copy()
    inv_c[50:70, 70:90] = 0.0
    if sky:
        inv_c[:SKY_ROWS] = 0.0
    feats = root / "features.zarr"
    store.create_group(feats, {"poses": v.poses})
    g = store.create_group(feats, {"K": v.K, "width": W, "height": H, "scale": scale},
                           group=store.scale_group(scale))
    w = store.FrameWriter(g, "features", n, (2, H, W), 4, {"channels": ["area", "invdepth"]})
    for _ in range(n):
        w.append(np.stack([np.ones_like(inv), inv_c]))
    w.close()
    pred = root / "eval" / "pred.zarr"
    store.create_group(pred, {"model_scale": scale})
    w = store.FrameWriter(store.create_group(pred, {}, group=store.scale_group(scale)), "invdepth", n, (H, W), 4)
    for _ in range(n):
        w.append(inv)
    w.close()
    (root / "eval" / "details.json").write_text(json.dumps({store.scale_group(scale): {"strongest_filler": "nearest"}}))
    (root / "fused").mkdir()
    (root / "raw").mkdir()
    wall = _plane_mesh(-30, 30, -30, 30, WALL)
    for p in (root / "fused" / "camera.ply", root / "fused" / "laser.ply", root / "raw" / "truth.ply"):
        o3d.io.write_triangle_mesh(str(p), wall)
    truth = None
    if sky:
        truth = root / "truth.zarr"
        store.create_group(truth, {"available": True})
        g = store.create_group(truth, {}, group=store.scale_group(scale))
        t = inv.copy()
        t[:SKY_ROWS] = 0.0
        wi = store.FrameWriter(g, "invdepth", n, (H, W), 4)
        wd = store.FrameWriter(g, "dynamic", n, (H, W), 4, dtype="uint8")
        for _ in range(n):
            wi.append(t)
            wd.append(np.zeros((H, W), np.uint8))
        wi.close()
        wd.close()
    return remesh.Inputs(features=feats, pred=pred, details=root / "eval" / "details.json",
                         fused=root / "fused", raw=root / "raw", truth_store=truth)


def test_run_writes_meshes_and_scores_a_filled_hole(tmp_path: Path, params) -> None:
    inp = _fold_inputs(tmp_path, params)
    out = tmp_path / "out"
    out.mkdir()
    m = remesh.run(inp, out, params, "06")
    for name in ("control", "reference", "corrected"):
        assert (out / f"{name}.ply").is_file() and (out / "errors" / f"{name}.ply").is_file()
    assert (out / "errors.png").stat().st_size > 0
    assert json.loads((out / "metrics.json").read_text())["meshes"].keys() == set(remesh.MESHES)
    rows = m["meshes"]
    assert m["reference_surface"] == "truth" and rows["reference"]["filler"] == "nearest"
    # of the 20 x 20 hole pixels per frame the control integrates none, the corrector all but the
    # central 4 x 4, farther than fill_max_px = 8 from the surface (rows/columns 58..61)
    assert params.remesh.fill_max_px == 8.0
    assert rows["control"]["hole_pixels_integrated"] == 0
    assert rows["corrected"]["hole_pixels"] == 3 * 400
    assert rows["corrected"]["hole_pixels_integrated"] == 3 * (400 - 16)
    assert rows["corrected"]["hole_pixels_integrated_no_true_surface"] is None  # no truth store
    # the filled wall is complete where the control has a hole, and as accurate
    assert rows["corrected"]["completeness"] > rows["control"]["completeness"]
    assert rows["corrected"]["accuracy_median"] < 0.05 * params.fusion.voxel_length


def test_run_errors_name_the_input(tmp_path: Path, params) -> None:
    inp = _fold_inputs(tmp_path, params)
    (inp.fused / "camera.ply").unlink()
    with pytest.raises(remesh.RemeshError, match="camera.ply: mesh not found"):
        remesh.run(inp, tmp_path, params, "06")
    bad = remesh.Inputs(**{**inp.__dict__, "pred": tmp_path / "nope.zarr"})
    with pytest.raises(Exception, match="nope.zarr"):
        remesh.run(bad, tmp_path, params, "06")


def test_open_sky_fills_are_never_integrated(tmp_path: Path, params) -> None:
    """The corrector fills the 30 sky rows above the wall too; that hole region reaches the
    image's top row (open sky), so none of it is integrated: the corrected mesh grows no
    geometry into the sky and ends where the control does."""
    inp = _fold_inputs(tmp_path, params, sky=True)
    out = tmp_path / "out"
    out.mkdir()
    rows = remesh.run(inp, out, params, "06")["meshes"]
    n = 3
    c = rows["corrected"]
    assert c["hole_pixels"] == n * (400 + SKY_ROWS * W)
    assert c["hole_pixels_integrated"] == n * (400 - 16)    # the enclosed hole, as without sky
    assert c["hole_pixels_integrated_no_true_surface"] == 0
    assert rows["control"]["hole_pixels_integrated_no_true_surface"] == 0
    import open3d as o3d

    top = {k: np.asarray(o3d.io.read_triangle_mesh(str(out / f"{k}.ply")).vertices)[:, 1].min()
           for k in ("control", "corrected")}
    cy, voxel = (H - 1) / 2, params.fusion.voxel_length
    assert top["control"] == pytest.approx((SKY_ROWS - cy) * WALL / F, abs=voxel)
    assert top["corrected"] == pytest.approx(top["control"], abs=voxel)


def test_stage_exits_2_naming_a_missing_input(tmp_path: Path) -> None:
    import subprocess
    import sys

    missing = tmp_path / "features" / "06.zarr"
    res = subprocess.run([sys.executable, "-m", "pipeline.remesh", "06", str(missing), str(tmp_path / "eval"),
                          str(tmp_path / "fused"), str(tmp_path / "raw"), str(tmp_path / "out")],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert str(missing) in res.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "out").exists()  # nothing published


def test_without_truth_scores_against_the_laser_mesh(tmp_path: Path, params) -> None:
    """Real data: no truth.ply; the reference surface is the laser mesh, labelled so, and the
    laser's own row is left out."""
    inp = _fold_inputs(tmp_path, params)
    (inp.raw / "truth.ply").unlink()
    out = tmp_path / "out"
    out.mkdir()
    m = remesh.run(inp, out, params, "13b")
    assert m["reference_surface"] == "laser"
    assert set(m["meshes"]) == set(remesh.MESHES) - {"laser"}
    assert not (out / "errors" / "laser.ply").exists()
