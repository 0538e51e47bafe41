"""TSDF fusion (meshedup.recon.fusion, meshedup.recon.quality, stage pipeline.fuse): analytic scenes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import recon_fixtures as rf
from meshedup.recon import fusion
from meshedup.recon import quality
from meshedup.core.config import load_params
from meshedup.core.store import FrameWriter, StoreError, create_group
from pipeline import fuse as stage

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
VOXEL = 0.2


def params(*overrides: str):  # noqa: ANN201
    return load_params(PARAMS, list(overrides))


def legacy_mesh(verts: np.ndarray, tris: np.ndarray):  # noqa: ANN201
    import open3d as o3d

    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tris))


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera -> world 4x4 (x right, y down, z towards ``target``), world y down."""
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, centre
    return T


# ----------------------------------------------------------------------------- analytic volumes
def test_box_mesh_lies_on_the_box_faces() -> None:
    """Exact depth images of a 3 x 2.2 x 3.4 m box from 24 views all round: every vertex of the
    fused mesh more than one voxel from a box edge lies within half a voxel of a face; the rest
    (marching cubes chamfers edges) within one voxel. Truncation 1.5 voxels: a wider band bulges
    convex edges outwards (voxels beyond an edge lie behind the other face; see meshedup.recon.fusion)."""
    p = params(f"fusion.voxel_length={VOXEL}", "fusion.sdf_trunc=0.3", "fusion.camera_stride=1")
    size, ctr = np.array([3.0, 2.2, 3.4]), np.array([0.05, 0.03, 0.07])
    verts, tris = rf.box(ctr, size)
    scene = rf._scene(verts, tris)
    K = rf.calib().K(2)
    vol = fusion.new_volume(p.fusion, color=True, stride=1)
    w, h = rf.WIDTH, rf.HEIGHT
    for el in (-0.5, 0.5):
        for k in range(12):
            a = 2 * np.pi * k / 12
            c = ctr + 7 * np.array([np.sin(a) * np.cos(el), np.sin(el), -np.cos(a) * np.cos(el)])
            T = look_at(c, ctr)
            img, d = rf.camera_image(scene, K, T, (w, h))
            vol.integrate(fusion.rgbd(d, img, 40.0), fusion.intrinsic(K, w, h), fusion.extrinsic(T))
    stats = fusion.VolumeStats(frames=24, frames_integrated=24)
    mesh = fusion.extract_mesh(vol, "box", stats)
    v = np.asarray(mesh.vertices)
    assert len(v) > 500
    dist = quality.distances(quality.scene_of(legacy_mesh(verts, tris)), v)
    gap = size / 2 - np.abs(v - ctr)  # distance inside each slab
    near_edge = (np.sort(np.abs(gap), axis=1)[:, 1] < VOXEL)  # two faces within one voxel
    assert near_edge.mean() < 0.4  # the exception covers a minority
    assert dist[~near_edge].max() <= VOXEL / 2
    assert dist.max() <= VOXEL
    # Bounds of the mesh match the box (extremes are edge vertices: one voxel).
    np.testing.assert_allclose(v.min(0), ctr - size / 2, atol=VOXEL)
    np.testing.assert_allclose(v.max(0), ctr + size / 2, atol=VOXEL)


def _road_cover(cfg, trunc: float) -> float:  # noqa: ANN001
    """Share of 0.5 m cells of a flat road 10-30 m ahead (|x| < 2 m) that hold a vertex of the
    mesh fused from one exact depth image, camera 1.65 m above the road (KITTI's height)."""
    w, h, f = 320, 120, 300.0
    K = np.array([[f, 0, w / 2], [0, f, 20.0], [0, 0, 1]])
    ray_y = (np.arange(h)[:, None] + 0.5 - K[1, 2]) / f * np.ones((1, w))
    d = np.where(ray_y > 1e-6, 1.65 / np.maximum(ray_y, 1e-6), 0.0).astype(np.float32)
    d[d > 40] = 0
    vol = fusion.new_volume(cfg, color=False, stride=1, sdf_trunc=trunc)
    assert vol.sdf_trunc == pytest.approx(trunc)
    vol.integrate(fusion.rgbd(d, None, 50.0), fusion.intrinsic(K, w, h), fusion.extrinsic(np.eye(4)))
    stats = fusion.VolumeStats(frames=1, frames_integrated=1)
    v = np.asarray(fusion.extract_mesh(vol, "road", stats).vertices)
    v = v[(v[:, 2] > 10) & (v[:, 2] < 30) & (np.abs(v[:, 0]) < 2)]
    return len({(int(np.floor(x / 0.5)), int(np.floor(z / 0.5))) for x, _, z in v}) / (8 * 40)


def test_camera_truncation_covers_a_grazing_road() -> None:
    """The camera volume's own truncation (fusion.camera_sdf_trunc): a road seen at a grazing
    angle is updated behind its surface only in a band trunc * sin(angle) thick (0.6 m at 20 m:
    5 cm, a quarter voxel), so with the laser's 0.6 m most of it has no zero crossing even from
    exact depth; 1.5 m (the real-data setting, README "Camera-mesh completeness") covers it.
    The laser volume keeps fusion.sdf_trunc."""
    cfg = params("fusion.camera_sdf_trunc=1.5").fusion
    assert fusion.new_volume(cfg, color=False, stride=1).sdf_trunc == pytest.approx(cfg.sdf_trunc)
    assert _road_cover(cfg, 0.6) < 0.3
    assert _road_cover(cfg, cfg.camera_sdf_trunc) > 0.9
    with pytest.raises(fusion.FusionError, match="camera_sdf_trunc"):
        fusion.new_volume(cfg, color=True, stride=1, sdf_trunc=0.0)


def test_extrinsic_is_world_to_camera() -> None:
    T = look_at(np.array([1.0, -2.0, 3.0]), np.zeros(3))
    E = fusion.extrinsic(T)
    np.testing.assert_allclose(E @ np.array([1.0, -2.0, 3.0, 1.0]), [0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose((E @ np.array([0.0, 0, 0, 1]))[:3], [0, 0, np.sqrt(14)], atol=1e-12)


def test_laser_views_tile_the_azimuth_and_project_analytically() -> None:
    cfg = params().fusion
    views = fusion.laser_views(cfg)
    assert len(views) == cfg.laser_views
    # Every lidar direction of the elevation range falls into exactly one view's image.
    el = np.radians(np.linspace(cfg.laser_fov_down_deg, cfg.laser_fov_up_deg, 9))
    az = np.radians(np.arange(0, 360, 0.5))
    E, A = np.meshgrid(el, az)
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    hits = np.zeros(len(dirs), int)
    for v in views:
        p = (dirs - v.T_velo_view[:3, 3]) @ v.T_velo_view[:3, :3]
        u = v.K[0, 0] * p[:, 0] / p[:, 2] + v.K[0, 2]
        r = v.K[1, 1] * p[:, 1] / p[:, 2] + v.K[1, 2]
        hits += (p[:, 2] > 0) & (u >= 0) & (u < v.width) & (r >= 0) & (r < v.height)
    assert hits.min() >= 1 and (hits == 1).mean() > 0.98
    # A point 10 m ahead at the sensor's height lands at the centre view's principal point with
    # depth 10; one 10 m to the left (velodyne +y) at 90 degrees lands at depth 10 in that view.
    centre = views[(len(views) - 1) // 2] if len(views) % 2 else None
    if centre is not None:
        d = fusion.project_points(np.array([[10.0, 0, 0]]), centre, 2.0, 80.0)
        assert d.max() == pytest.approx(10.0)
        r, c = np.unravel_index(d.argmax(), d.shape)
        assert abs(c - centre.K[0, 2]) <= 1 and abs(r - centre.K[1, 2]) <= 1
    depths = [fusion.project_points(np.array([[0.0, 10.0, -1.0]]), v, 2.0, 80.0).max() for v in views]
    assert max(depths) == pytest.approx(10.0, rel=0.05)
    # Range limits: returns closer than laser_min_depth or beyond laser_depth_max are dropped.
    near_far = np.array([[1.0, 0, 0], [100.0, 0, 0]])
    assert all(fusion.project_points(near_far, v, 2.0, 80.0).max() == 0 for v in views)


def test_nearest_return_wins_a_pixel() -> None:
    v = fusion.laser_views(params().fusion)[0]
    ray = v.T_velo_view[:3, :3] @ np.array([0.0, 0.0, 1.0])
    d = fusion.project_points(np.stack([ray * 30, ray * 12, ray * 50]), v, 2.0, 80.0)
    assert np.count_nonzero(d) == 1 and d.max() == pytest.approx(12.0)


def test_volume_without_triangles_is_an_error() -> None:
    cfg = params().fusion
    vol = fusion.new_volume(cfg, color=False, stride=1)
    d = np.zeros((rf.HEIGHT, rf.WIDTH), np.float32)
    d[40, 150] = 10.0  # one return: a few voxels, no complete marching cube
    vol.integrate(fusion.rgbd(d, None, 40.0), fusion.intrinsic(rf.calib().K(2), rf.WIDTH, rf.HEIGHT),
                  np.eye(4))
    with pytest.raises(fusion.FusionError, match="no triangles"):
        fusion.extract_mesh(vol, "single pixel", fusion.VolumeStats(frames=1, frames_integrated=1))


# ----------------------------------------------------------------------------- the stage
def write_depth_store(path: Path, depth: np.ndarray) -> Path:
    """A stereo-stage store holding the given (N, H, W) depth."""
    g = create_group(path, attributes={"units": "m"})
    w = FrameWriter(g, "depth", len(depth), depth.shape[1:], 16, attributes={"units": "m"})
    for d in depth:
        w.append(d)
    w.close()
    return path


@pytest.fixture(scope="module")
def street(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Street scene, exact cam2 depth as 'stereo', fused by the stage once."""
    base = tmp_path_factory.mktemp("fuse")
    mesh = rf.street()
    seq = rf.write_scene_raw(base / "raw", mesh, n=4, lidar_steps=2048)
    depth = rf.true_depths(seq, mesh)
    write_depth_store(base / "stereo.zarr", depth)
    out = base / "fused"
    run(base / "raw", base / "stereo.zarr", out)
    return {"base": base, "raw": base / "raw", "stereo": base / "stereo.zarr", "out": out}


def run(raw: Path, stereo: Path, out: Path, *overrides: str) -> None:
    from pipeline._stage import run_stage

    run_stage("fuse", stage._paths, stage.main,
              ["--params", str(PARAMS), "00", str(raw), str(stereo), str(out),
               "fusion.preview_width=160", "fusion.preview_height=90", "fusion.preview_focal=90",
               *overrides])


def test_stage_outputs_and_report(street: dict[str, Path]) -> None:
    import open3d as o3d

    from meshedup.io.kitti import read_image

    out = street["out"]
    assert sorted(p.name for p in out.iterdir()) == [
        "camera.ply", "camera.png", "laser.ply", "laser.png", "report.json"]
    cam = o3d.io.read_triangle_mesh(str(out / "camera.ply"))
    las = o3d.io.read_triangle_mesh(str(out / "laser.ply"))
    assert cam.has_vertex_colors() and len(cam.triangles) > 1000 and len(las.triangles) > 1000
    r = json.loads((out / "report.json").read_text())
    for name, m in (("camera", cam), ("laser", las)):
        assert r[name]["frames_integrated"] == 4
        assert r[name]["triangles"] == len(m.triangles)
        assert not any(k.startswith("seconds") for k in r[name])  # timings live apart
    assert r["laser"]["depth_images"] > 4  # several virtual views per scan
    for png in ("camera.png", "laser.png"):
        img = read_image(out / png)
        assert img.shape == (90, 160, 3) and img.std() > 5  # a picture, not a blank
    q = r["quality"]
    assert set(q["stereo"]) >= {"valid_fraction", "median_abs_error", "ratio_outlier_fraction"}
    # Exact depth as "stereo": every pixel with truth in range is valid and exact.
    assert q["stereo"]["valid_fraction"] > 0.99 and q["stereo"]["median_abs_error"] < 1e-3
    assert q["stereo"]["ratio_outlier_fraction"] == 0.0


def test_camera_and_laser_meshes_coincide(street: dict[str, Path]) -> None:
    """Exact camera depth (cam2 poses, image_2) and exact lidar (cam0 poses, Tr, virtual views) of
    one street: both meshes lie on the true surface and on each other within 5 cm (median), so
    the cam2 and velodyne transforms agree."""
    import open3d as o3d

    out = street["out"]
    cam = o3d.io.read_triangle_mesh(str(out / "camera.ply"))
    las = o3d.io.read_triangle_mesh(str(out / "laser.ply"))
    d = quality.distances(quality.scene_of(las), np.asarray(cam.vertices))
    # The laser sees less high up (its +2 degree upper elevation): compare where it has surface.
    overlap = d < 1.0
    assert overlap.mean() > 0.5
    assert np.median(d[overlap]) < 0.05
    q = json.loads((out / "report.json").read_text())["quality"]
    assert q["camera"]["accuracy_median"] < 0.05
    assert q["laser"]["accuracy_median"] < 0.05
    assert q["camera"]["completeness"] > 0.9


def test_real_data_skips_quality(street: dict[str, Path], tmp_path: Path) -> None:
    from meshedup.io.kitti import open_raw

    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "meta.json").write_text((street["raw"] / "meta.json").read_text())
    (raw / "dataset").symlink_to(street["raw"] / "dataset")
    q = fusion.truth_quality(raw, open_raw(raw), street["stereo"], None, None, params())
    assert "truth.ply" in q["skipped"]


def test_rerun_is_identical(street: dict[str, Path], tmp_path: Path) -> None:
    """Same inputs and params: byte-identical meshes, previews and report (its timings are
    written to a separate file)."""
    out = tmp_path / "again"
    run(street["raw"], street["stereo"], out, "--timing", str(tmp_path / "again.timing.json"))
    for name in ("camera.ply", "laser.ply", "camera.png", "laser.png", "report.json"):
        assert (out / name).read_bytes() == (street["out"] / name).read_bytes(), name
    timing = json.loads((tmp_path / "again.timing.json").read_text())
    assert timing["camera"]["seconds_per_frame"] > 0 and timing["laser"]["seconds_per_frame"] > 0


def no_output(out: Path) -> bool:
    return not out.exists() and not list(out.parent.glob(f".{out.name}.tmp-*"))


@pytest.mark.parametrize("fill,match", [
    (0.0, "no frame has valid depth"),        # all-invalid depth sequence
    (100.0, "no frame has valid depth"),      # every depth beyond fusion.depth_max (40 m)
    (np.nan, "NaN"),
])
def test_bad_camera_depth_is_a_clear_error(street: dict[str, Path], tmp_path: Path,
                                           fill: float, match: str,
                                           caplog: pytest.LogCaptureFixture) -> None:
    from meshedup.io.kitti import open_raw

    seq = open_raw(street["raw"])
    bad = write_depth_store(tmp_path / "bad.zarr",
                            np.full((len(seq), rf.HEIGHT, rf.WIDTH), fill, np.float32))
    with pytest.raises(fusion.FusionError, match=match):
        fusion.fuse_camera(seq, bad, params().fusion)
    out = tmp_path / "fused"
    with pytest.raises(SystemExit) as e:
        run(street["raw"], bad, out)
    assert e.value.code == 2 and match in caplog.text and no_output(out)


def test_camera_and_laser_truncations_are_separate(street: dict[str, Path],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The camera volume is built with fusion.camera_sdf_trunc, the laser's with sdf_trunc."""
    from meshedup.io.kitti import open_raw

    seen, real = [], fusion.new_volume

    def spy(cfg, color, stride, sdf_trunc=None):  # noqa: ANN001, ANN202
        vol = real(cfg, color, stride, sdf_trunc)
        seen.append((color, round(vol.sdf_trunc, 6)))
        return vol

    monkeypatch.setattr(fusion, "new_volume", spy)
    cfg = params("fusion.camera_sdf_trunc=1.1", "fusion.sdf_trunc=0.5").fusion
    seq = open_raw(street["raw"])
    fusion.fuse_camera(seq, street["stereo"], cfg)
    fusion.fuse_laser(seq, cfg)
    assert seen == [(True, 1.1), (False, 0.5)]


def test_laser_out_of_range_is_a_clear_error(street: dict[str, Path]) -> None:
    from meshedup.io.kitti import open_raw

    # Nearest ground return is ~4 m away: a 2-2.5 m window holds no return in any frame.
    with pytest.raises(fusion.FusionError, match="laser volume.*no frame has valid depth"):
        fusion.fuse_laser(open_raw(street["raw"]), params("fusion.laser_depth_max=2.5").fusion)


def test_wrong_store_shape_names_the_store(street: dict[str, Path], tmp_path: Path) -> None:
    from meshedup.io.kitti import open_raw

    bad = write_depth_store(tmp_path / "short.zarr", np.ones((2, rf.HEIGHT, rf.WIDTH), np.float32))
    with pytest.raises(StoreError, match="short.zarr"):
        fusion.fuse_camera(open_raw(street["raw"]), bad, params().fusion)


def test_failed_stage_leaves_no_output(street: dict[str, Path], tmp_path: Path,
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    import meshedup.recon.preview

    platforms = []

    def broken(path, mesh, pose, cfg, platform):  # noqa: ANN001, ANN202
        platforms.append(platform)
        raise RuntimeError("renderer died")

    monkeypatch.setattr(meshedup.recon.preview, "write_preview", broken)
    out = tmp_path / "fused"
    # a RuntimeError is a bug, not bad input: it propagates with its traceback (not exit 2)
    with pytest.raises(RuntimeError, match="renderer died"):
        run(street["raw"], street["stereo"], out, "render.platform=osmesa")
    assert platforms == ["osmesa"]   # the previews render on render.platform, the one GL setting
    assert no_output(out)


def test_scan_goes_to_exactly_one_view_each() -> None:
    cfg = params().fusion
    views = fusion.laser_views(cfg)
    rng = np.random.default_rng(0)
    az = rng.uniform(-np.pi, np.pi, 5000)
    el = np.radians(rng.uniform(cfg.laser_fov_down_deg + 0.5, cfg.laser_fov_up_deg - 0.5, 5000))
    r = rng.uniform(5, 40, 5000)
    pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], -1)
    imgs = fusion.scan_depth_images(pts, views, cfg)
    assert [i.shape for i in imgs] == [(v.height, v.width) for v in views]
    filled = sum(int(np.count_nonzero(i)) for i in imgs)
    # Random points rarely share a pixel: nearly all land, none twice.
    assert 0.97 * len(pts) <= filled <= len(pts)
    # Depth along each view's axis is range * cos(angle to the axis) <= range.
    assert max(i.max() for i in imgs) <= 40.0


# ----------------------------------------------------------------------------- quality
def test_true_depth_of_a_plane_and_back_projection() -> None:
    verts, tris = rf.quad([[-50, -50, 5], [50, -50, 5], [50, 50, 5], [-50, 50, 5]])
    scene = quality.scene_of(legacy_mesh(verts, tris))
    K = rf.calib().K(2)
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 1.0]  # camera 1 m along z: the plane is 4 m in front
    d = quality.true_depth(scene, K, T, rf.WIDTH, rf.HEIGHT, stride=2)
    assert d.shape == ((rf.HEIGHT + 1) // 2, (rf.WIDTH + 1) // 2)
    np.testing.assert_allclose(d, 4.0, rtol=1e-5)
    p = quality.backproject(d, K, T, stride=2)
    np.testing.assert_allclose(p[:, 2], 5.0, atol=1e-5)


def test_stereo_quality_counts() -> None:
    truth = [np.full((2, 4), 10.0, np.float32)]
    truth[0][1, 3] = 0.0  # no surface (sky)
    est = np.array([[10.0, 10.5, 13.0, 0.0], [10.0, 0.0, 7.0, 20.0]], np.float32)
    q = quality.stereo_quality([est], truth, 1.0, 60.0, stride=1, ratio_threshold=1.25)
    # 7 pixels with truth; 5 of them valid; |err| = 0, .5, 3, 0, 3 -> median 0.5;
    # ratios 1, 1.05, 1.3, 1, 1.43 -> 2 of 5 above 1.25; the sky pixel's 20 m is spurious (1/6).
    assert q["valid_fraction"] == pytest.approx(5 / 7)
    assert q["median_abs_error"] == pytest.approx(0.5)
    assert q["ratio_outlier_fraction"] == pytest.approx(2 / 5)
    assert q["spurious_fraction"] == pytest.approx(1 / 6)


def test_sensor_fov_band() -> None:
    T = np.eye(4)[None]
    pts = np.array([[10.0, 0, 0], [10.0, 0, 1.0], [10.0, 0, -3.0], [1.0, 0, 0], [0, 70.0, 0]])
    # elevations 0, 5.7, -16.7 degrees; ranges 10, 10, 10.4, 1, 70
    seen = quality.in_sensor_fov(pts, T, -24.9, 2.0, 2.0, 50.0)
    np.testing.assert_array_equal(seen, [True, False, True, False, False])


def test_prefetch_keeps_order_and_raises_producer_errors() -> None:
    assert list(fusion.prefetch(iter(range(50)), 2)) == list(range(50))
    assert list(fusion.prefetch(iter(range(5)), 0)) == list(range(5))

    def broken():  # noqa: ANN202
        yield 1
        raise fusion.FusionError("frame 1 is bad")

    got = []
    with pytest.raises(fusion.FusionError, match="frame 1 is bad"):
        for x in fusion.prefetch(broken(), 2):
            got.append(x)
    assert got == [1]


def test_prefetch_consumer_leaving_early_ends_the_producer() -> None:
    """The consumer stops while the producer waits on a full queue (here: to hand over its end
    marker): leaving returns at once and the producer thread ends, no 5 s join timeout."""
    import threading
    import time

    frames = fusion.prefetch(iter(range(3)), 2)
    assert next(frames) == 0
    time.sleep(0.3)                        # the producer fills the queue: 1, 2, then blocks
    t0 = time.perf_counter()
    frames.close()
    assert time.perf_counter() - t0 < 1.0
    assert not [t for t in threading.enumerate() if t.name == "fusion-prefetch"]
