"""Free-space carving (meshedup.recon.carving; fusion.carve_views): analytic views and a TSDF trail."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from meshedup.core.config import ConfigError, load_params
from meshedup.recon import fusion
from meshedup.recon.carving import View, carve, free_space_votes

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
W, H, F = 64, 48, 50.0
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])


def wall(depth: float) -> np.ndarray:
    """A fronto-parallel wall at ``depth`` metres filling the (H, W) image."""
    return np.full((H, W), depth, np.float32)


def test_votes_seen_through_occluded_and_outside() -> None:
    """The camera at the origin sees a wall at 10 m (trunc 0.5): a vertex at 3 m on the axis is
    seen through, one at 9.8 m is seen, one at 15 m (behind the wall) and one outside the image
    get no vote; a pixel with no depth gives none either."""
    verts = np.array([[0, 0, 3.0], [0, 0, 9.8], [0, 0, 15.0], [10.0, 0, 3.0]])
    votes = free_space_votes(verts, [View(wall(10.0), K, np.eye(4))] * 3, 0.5)
    assert votes.through.tolist() == [3, 0, 0, 0]
    assert votes.seen.tolist() == [0, 3, 0, 0]
    empty = free_space_votes(verts, [View(wall(0.0), K, np.eye(4))], 0.5)
    assert empty.through.tolist() == [0] * 4 and empty.seen.tolist() == [0] * 4


def test_votes_use_the_extrinsic_and_the_ray_distance() -> None:
    """A camera 2 m behind the origin (world -> camera: z + 2) measuring 5 m: a vertex at world
    z = 2.4 is at camera depth 4.4 (0.6 in front: seen through at trunc 0.5, seen at trunc 0.7);
    off axis the signed distance is along the ray (|p| / z longer)."""
    E = np.eye(4)
    E[2, 3] = 2.0
    v = np.array([[0, 0, 2.4]])
    assert free_space_votes(v, [View(wall(5.0), K, E)], 0.5).through.tolist() == [1]
    assert free_space_votes(v, [View(wall(5.0), K, E)], 0.7).seen.tolist() == [1]
    # off axis at x / z = 0.6 (u = 32 + 30, inside) the ray distance is 0.6 x sqrt(1.36) = 0.70
    side = np.array([[4.4 * 0.6, 0, 2.4]])
    assert free_space_votes(side, [View(wall(5.0), K, E)], 0.66).through.tolist() == [1]
    assert free_space_votes(side, [View(wall(5.0), K, E)], 0.72).seen.tolist() == [1]


def test_majority_rule_and_minimum_views() -> None:
    """Seen through 3 times and seen 3 times: kept at ratio 1, carved at ratio 0.5; seen through
    once: kept with carve_views 2."""
    import open3d as o3d

    def tri(z: float):  # noqa: ANN202
        m = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(np.array([[0, 0, z], [0.1, 0, z], [0, 0.1, z]])),
            o3d.utility.Vector3iVector(np.array([[0, 1, 2]])))
        return m

    views = [View(wall(10.0), K, np.eye(4))] * 3 + [View(wall(3.0), K, np.eye(4))] * 3
    assert carve(tri(3.0), views, 0.5, 1, 1.0)[1] == 0
    m, n = carve(tri(3.0), views, 0.5, 1, 0.5)
    assert n == 3 and len(m.triangles) == 0
    assert carve(tri(3.0), [View(wall(10.0), K, np.eye(4))], 0.5, 2, 1.0)[1] == 0
    with pytest.raises(ValueError, match="min_views"):
        carve(tri(3.0), views, 0.5, 0, 1.0)


def test_tsdf_keeps_a_vacated_surface_and_carving_removes_it() -> None:
    """A wall at 3 m integrated once, then the same view measuring 10 m three times (the object
    moved away): open3d's TSDF keeps the 3 m wall (the later views update only near 10 m), and
    carving removes it and keeps the 10 m wall."""
    cfg = load_params(PARAMS, ["fusion.voxel_length=0.1", "fusion.sdf_trunc=0.3"]).fusion
    vol = fusion.new_volume(cfg, color=False, stride=1)
    intr = fusion.intrinsic(K, W, H)
    frames = [wall(3.0)] + [wall(10.0)] * 3
    for d in frames:
        vol.integrate(fusion.rgbd(d, None, 50.0), intr, np.eye(4))
    mesh = vol.extract_triangle_mesh()
    z = np.asarray(mesh.vertices)[:, 2]
    assert np.any(np.abs(z - 3.0) < 0.2) and np.any(np.abs(z - 10.0) < 0.2)
    views = [View(d, K, np.eye(4)) for d in frames]
    mesh, n = carve(mesh, views, cfg.sdf_trunc, 2, 1.0)
    z = np.asarray(mesh.vertices)[:, 2]
    assert n > 0 and not np.any(z < 5.0) and np.any(np.abs(z - 10.0) < 0.2)


def test_carve_config_errors() -> None:
    with pytest.raises(ConfigError, match="fusion.carve_views"):
        load_params(PARAMS, ["fusion.carve_views=-1"])
    with pytest.raises(ConfigError, match="carve_ratio"):
        load_params(PARAMS, ["fusion.carve_ratio=-0.5"])


def test_stage_carves_and_reports(tmp_path: Path) -> None:
    """The fuse stage with carving on: report.json counts the removed vertices, and the meshes are
    the uncarved ones less exactly those (a static street: the exact views agree with it)."""
    import recon_fixtures as rf
    from test_fusion import run, write_depth_store

    mesh = rf.street()
    seq = rf.write_scene_raw(tmp_path / "raw", mesh, n=4, lidar_steps=2048)
    write_depth_store(tmp_path / "stereo.zarr", rf.true_depths(seq, mesh))
    run(tmp_path / "raw", tmp_path / "stereo.zarr", tmp_path / "plain")
    run(tmp_path / "raw", tmp_path / "stereo.zarr", tmp_path / "carved", "fusion.carve_views=1")
    plain = json.loads((tmp_path / "plain" / "report.json").read_text())
    carved = json.loads((tmp_path / "carved" / "report.json").read_text())
    for name in ("camera", "laser"):
        assert plain[name]["vertices_carved"] == 0
        n = carved[name]["vertices_carved"]
        assert carved[name]["vertices"] == plain[name]["vertices"] - n
        assert n < 0.01 * plain[name]["vertices"]  # a static scene keeps its surface
