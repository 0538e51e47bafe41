"""Feature rasters: analytic values, backend cross-check, the render stage and its failures."""

from __future__ import annotations

import argparse
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from meshedup.core.config import load_params
from meshedup.io.kitti import KittiFormatError
import render_fixtures as fx
from meshedup.render import gl
from meshedup.render.backends import BackendUnavailable, open_backend
from meshedup.render.camera import Camera, pixel_rays, scale_intrinsics
from meshedup.core.channels import CHANNELS, ID_CHANNELS
from meshedup.render.sequence import open_inputs, render_frame, render_sequence
from meshedup.render.triangles import MeshError, load_mesh, mesh_from_arrays, surface_features

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
BACKENDS = ("pyrender", "raycast")
W, H = 64, 48
K = np.array([[52.0, 0.0, 30.3], [0.0, 50.0, 25.1], [0.0, 0.0, 1.0]])   # off-centre principal point


def _pose(yaw_deg: float = 0.0, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    a = np.deg2rad(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = t
    return T


def _transform(T: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v @ T[:3, :3].T + T[:3, 3]


@pytest.fixture(scope="module", params=BACKENDS)
def backend_name(request: pytest.FixtureRequest) -> str:
    return request.param


def _channel(feats: np.ndarray, name: str) -> np.ndarray:
    return feats[CHANNELS.index(name)]


# ----------------------------------------------------------------------------- analytic
def test_plane_at_two_metres_has_inverse_depth_half(backend_name: str) -> None:
    """A plane 2 m in front of a rotated, translated camera: A/d = 0.5 at every pixel."""
    T = _pose(25.0, (3.0, -1.0, 7.0))
    v, f = fx.grid_plane(2.0, half=6.0, n=7)
    mesh = mesh_from_arrays(_transform(T, v), f, name="plane")
    cam = Camera(K, W, H, T)
    be = open_backend(backend_name, {"camera": mesh, "laser": mesh}, 0.1, 200.0)
    feats, ids = render_frame(be, {"camera": mesh, "laser": mesh}, cam,
                              np.zeros((H, W, 3), np.uint8), A=1.0)
    inv = _channel(feats, "invdepth")
    assert (ids[0] >= 0).all() and (_channel(feats, "valid") == 1).all()
    np.testing.assert_allclose(inv, 0.5, rtol=1e-4)
    np.testing.assert_allclose(_channel(feats, "normal.Z"), 1.0, atol=1e-6)   # winding: +z
    be.close()


def test_mesh_rgb_interpolates_vertex_colours(backend_name: str) -> None:
    """Colours linear in x and y on the vertices stay linear across every triangle."""
    v, f = fx.grid_plane(2.0, half=6.0, n=5)
    colours = np.stack([(v[:, 0] + 6) / 12, (v[:, 1] + 6) / 12, np.full(len(v), 0.25)], axis=1)
    mesh = mesh_from_arrays(v, f, colours)
    cam = Camera(K, W, H, np.eye(4))
    be = open_backend(backend_name, {"m": mesh}, 0.1, 200.0)
    feats, _ = surface_features(mesh, be.ids("m", cam), cam, A=1.0)
    x = 2.0 * pixel_rays(K, W, H)
    np.testing.assert_allclose(feats["mesh_rgb.R"], (x[..., 0] + 6) / 12, atol=1e-6)
    np.testing.assert_allclose(feats["mesh_rgb.G"], (x[..., 1] + 6) / 12, atol=1e-6)
    np.testing.assert_allclose(feats["mesh_rgb.B"], 0.25, atol=1e-7)


def test_inverse_depth_scales_with_A(backend_name: str) -> None:
    v, f = fx.grid_plane(4.0, half=9.0, n=3)
    mesh = mesh_from_arrays(v, f)
    be = open_backend(backend_name, {"camera": mesh}, 0.1, 200.0)
    cam = Camera(K, W, H, np.eye(4))
    feats, _ = surface_features(mesh, be.ids("camera", cam), cam, A=10.0)
    np.testing.assert_allclose(feats["invdepth"], 2.5, rtol=1e-4)


def _known_triangles() -> tuple[np.ndarray, np.ndarray]:
    """Three separated triangles of different shapes and tilts in front of the camera."""
    v = np.array([
        [-1.6, -0.9, 3.0], [-0.6, -0.9, 3.0], [-1.6, 0.4, 3.0],        # right angle, facing -z? (see winding)
        [0.2, -0.8, 4.0], [1.8, -0.6, 5.0], [0.4, 0.9, 4.5],            # tilted
        [-0.9, 0.9, 2.5], [0.6, 1.1, 2.2], [-0.2, 1.3, 3.5],            # tilted the other way
    ])
    return v, np.arange(9).reshape(3, 3)


def test_known_triangles_exact_features(backend_name: str) -> None:
    T = _pose(-10.0, (0.5, 0.2, -1.0))
    v, f = _known_triangles()
    v = _transform(T, v)
    mesh = mesh_from_arrays(v, f)
    cam = Camera(K, W, H, T)
    be = open_backend(backend_name, {"camera": mesh}, 0.1, 200.0)
    feats, ids = surface_features(mesh, be.ids("camera", cam), cam, A=1.0)
    R, c = T[:3, :3], T[:3, 3]
    for k in range(3):
        a, b, cc = v[f[k]]
        cross = np.cross(b - a, cc - a)
        n = cross / np.linalg.norm(cross)
        edges = [np.linalg.norm(b - a), np.linalg.norm(cc - b), np.linalg.norm(a - cc)]
        to_cam = c - (a + b + cc) / 3
        expect = {
            "area": 0.5 * np.linalg.norm(cross),
            "edge_ratio": max(edges) / min(edges),
            "view_angle": np.arccos(np.dot(n, to_cam) / np.linalg.norm(to_cam)),
            "normal.X": (R.T @ n)[0], "normal.Y": (R.T @ n)[1], "normal.Z": (R.T @ n)[2],
        }
        hit = ids == k
        assert hit.sum() > 20, f"triangle {k} covers only {hit.sum()} pixels"
        for name, value in expect.items():
            np.testing.assert_allclose(feats[name][hit], np.float32(value), rtol=3e-7, atol=1e-7,
                                       err_msg=f"triangle {k} {name}")
        # its centroid's pixel sees it
        p = K @ (R.T @ ((a + b + cc) / 3 - c))
        u, vv = np.rint(p[:2] / p[2]).astype(int)
        assert ids[vv, u] == k
    empty = ids < 0
    assert empty.sum() > 100
    for name, img in feats.items():
        assert (img[empty] == 0).all(), name


def test_no_surface_is_zero_everywhere(backend_name: str) -> None:
    v, f = _known_triangles()
    mesh = mesh_from_arrays(v[:3], f[:1])
    cam = Camera(K, W, H, np.eye(4))
    be = open_backend(backend_name, {"camera": mesh, "laser": mesh}, 0.1, 200.0)
    image = np.full((H * 2, W * 2, 3), 200, np.uint8)
    feats, ids = render_frame(be, {"camera": mesh, "laser": mesh}, cam, image, A=1.0)
    none = ids[0] < 0
    assert 0 < none.mean() < 1
    mesh_channels = [i for i, c in enumerate(CHANNELS) if not c.startswith("rgb.")]
    assert (feats[mesh_channels][:, none] == 0).all()
    assert (ids[:, none] == -1).all()
    assert (_channel(feats, "valid")[~none] == 1).all()
    # rgb is the real camera image: defined with or without a mesh surface
    np.testing.assert_allclose(_channel(feats, "rgb.G"), 200 / 255, rtol=1e-6)


def test_camera_and_laser_renders_of_one_mesh_agree_exactly(backend_name: str) -> None:
    v, f, c = _meshes()[0]
    mesh = mesh_from_arrays(v, f, c)
    be = open_backend(backend_name, {"camera": mesh, "laser": mesh}, 0.1, 200.0)
    feats, ids = render_frame(be, {"camera": mesh, "laser": mesh}, Camera(K, W, H, _pose(3.0)),
                              np.zeros((H, W, 3), np.uint8), A=1.0)
    np.testing.assert_array_equal(ids[0], ids[1])
    np.testing.assert_array_equal(_channel(feats, "invdepth"), _channel(feats, "laser_invdepth"))
    np.testing.assert_array_equal(_channel(feats, "valid"), _channel(feats, "laser_valid"))


def test_near_and_far_planes_clip(backend_name: str) -> None:
    v, f = fx.grid_plane(5.0, half=20.0, n=2)
    mesh = mesh_from_arrays(v, f)
    cam = Camera(K, W, H, np.eye(4))
    assert (open_backend(backend_name, {"m": mesh}, 0.1, 4.0).ids("m", cam) == -1).all()
    assert (open_backend(backend_name, {"m": mesh}, 6.0, 10.0).ids("m", cam) == -1).all()
    assert (open_backend(backend_name, {"m": mesh}, 0.1, 6.0).ids("m", cam) >= 0).all()


def test_near_planes_per_mesh(backend_name: str) -> None:
    """A plane at 2 m in front of one at 4 m: with the camera mesh's near plane at 3 m the camera
    raster sees the 4 m plane (A/d = 0.25), the laser raster of the same mesh still the 2 m one."""
    v1, f1 = fx.grid_plane(2.0, half=6.0, n=3)
    v2, f2 = fx.grid_plane(4.0, half=12.0, n=3)
    mesh = mesh_from_arrays(np.concatenate([v1, v2]), np.concatenate([f1, f2 + len(v1)]))
    meshes = {"camera": mesh, "laser": mesh}
    near = {"camera": 3.0, "laser": 0.1}
    be = open_backend(backend_name, meshes, near, 200.0)
    feats, _ = render_frame(be, meshes, Camera(K, W, H, np.eye(4)), np.zeros((H, W, 3), np.uint8),
                            A=1.0, depth_ranges={k: (z, 200.0) for k, z in near.items()})
    np.testing.assert_allclose(_channel(feats, "invdepth"), 0.25, rtol=1e-4)
    np.testing.assert_allclose(_channel(feats, "laser_invdepth"), 0.5, rtol=1e-4)
    be.close()


def test_near_planes_must_name_every_mesh_and_lie_before_zfar() -> None:
    from meshedup.render.backends import near_planes

    assert near_planes(["camera", "laser"], 0.5, 10.0) == {"camera": 0.5, "laser": 0.5}
    with pytest.raises(ValueError, match=r"\['laser'\]"):
        near_planes(["camera", "laser"], {"camera": 3.0}, 10.0)
    with pytest.raises(ValueError, match="mesh 'camera'"):
        near_planes(["camera", "laser"], {"camera": 12.0, "laser": 0.1}, 10.0)


def test_camera_near_plane_is_the_stereo_range_less_a_voxel() -> None:
    """stereo_range: focal x baseline / num_disparities (KITTI: 721.5 px x 0.532 m / 128 = 3.0 m),
    less fusion.voxel_length; stereo.min_depth if that is farther; never nearer than znear."""
    from meshedup.render.sequence import camera_znear

    def znear(*overrides: str) -> float:
        return camera_znear(load_params(PARAMS, ["stereo.num_disparities=128", "fusion.voxel_length=0.2",
                                                 "stereo.min_depth=1.0", "render.znear=0.1",
                                                 *overrides]), 721.5377, 0.5327)

    assert znear() == 0.1   # none: the camera mesh as every other
    assert znear("render.camera_near=stereo_range") == pytest.approx(721.5377 * 0.5327 / 128 - 0.2)
    assert znear("render.camera_near=stereo_range", "stereo.min_depth=5.0") == pytest.approx(4.8)
    assert znear("render.camera_near=stereo_range", "render.znear=3.5") == 3.5
    from meshedup.core.errors import InputError

    with pytest.raises(InputError, match=r"baseline \(0.0 m\)"):   # a calibration without a stereo pair
        camera_znear(load_params(PARAMS, ["render.camera_near=stereo_range"]), 721.5377, 0.0)


def test_unknown_camera_near_rule_names_the_key() -> None:
    from meshedup.core.config import ConfigError

    with pytest.raises(ConfigError, match="render.camera_near.*'disparity'"):
        load_params(PARAMS, ["render.camera_near=disparity"])


# ----------------------------------------------------------------------------- cross-check
def test_pyrender_and_raycast_agree_on_a_fused_mesh() -> None:
    """A TSDF mesh whose triangles are 1-3 pixels wide (denser than the pipeline's meshes).

    Raw ids differ where a pixel centre lies within ~1/256 pixel of an edge (OpenGL snaps
    vertices to its sub-pixel grid; the ray caster rounds in float32); the exact float64
    refinement (:func:`refine_ids`, applied to both, as stored) removes those differences.
    """
    v, f, c = fx.fused_like_mesh(voxel=0.08)
    mesh = mesh_from_arrays(v, f, c)
    gl_be = open_backend("pyrender", {"m": mesh}, 0.1, 200.0)
    rc_be = open_backend("raycast", {"m": mesh}, 0.1, 200.0)
    agree = agree_raw = covered = 0
    rel = []
    for scale, pose in ((1.0, _pose(0.0)), (2.0, _pose(6.0, (0.3, -0.2, 0.4))), (3.0, _pose(-4.0))):
        Ks, w, h = scale_intrinsics(K, W, H, scale)
        cam = Camera(Ks, w, h, pose)
        a0, b0 = gl_be.ids("m", cam), rc_be.ids("m", cam)
        fa, a = surface_features(mesh, a0, cam, 1.0)
        fb, b = surface_features(mesh, b0, cam, 1.0)
        both = (a >= 0) & (b >= 0)
        assert ((a >= 0) != (b >= 0)).mean() < 0.002       # coverage agrees too
        agree += int((a[both] == b[both]).sum())
        agree_raw += int((a0[both] == b0[both]).sum())
        covered += int(both.sum())
        rel.append(np.abs(fa["invdepth"][both] / fb["invdepth"][both] - 1))
        # the OpenGL depth buffer agrees with the exact ray-plane depth
        depth = gl_be.render("m", cam)[1]
        np.testing.assert_allclose(depth[a0 >= 0], 1 / fa["invdepth"][a0 >= 0], rtol=1e-3)
    assert covered > 10000
    assert agree_raw / covered >= 0.99
    assert agree / covered >= 0.999, f"ids agree on {100 * agree / covered:.3f}% of pixels"
    assert np.median(np.concatenate(rel)) < 1e-3


def test_provoking_layout_gives_each_face_its_own_last_vertex() -> None:
    """The id upload: every face ends at a vertex no other face ends at; the first face ending at
    a shared vertex keeps it, later ones get bit-exact copies; order and the other two corners
    are untouched; the colours at those vertices decode to the face index."""
    from meshedup.render.pyrender_backend import decode_ids, id_colours, provoking_layout

    faces = np.array([[0, 1, 2], [2, 1, 3], [3, 0, 2], [1, 3, 0], [4, 1, 3]])
    out, source = provoking_layout(faces, 5)
    np.testing.assert_array_equal(out[:, :2], faces[:, :2])
    np.testing.assert_array_equal(out[:, 2], [2, 3, 5, 0, 6])   # faces 2 and 4 got copies
    np.testing.assert_array_equal(source, [0, 1, 2, 3, 4, 2, 3])
    np.testing.assert_array_equal(source[out], faces)           # same corners, same order
    assert len(np.unique(out[:, 2])) == len(faces)
    c = id_colours(out, len(source))
    rgba = np.round(c[out[:, 2]] * 255).astype(np.uint8)
    np.testing.assert_array_equal(decode_ids(rgba), np.arange(len(faces)))
    big = provoking_layout(np.full((70000, 3), 7), 8)[0]       # ids beyond one byte
    rgba = np.round(id_colours(big, 8 + 69999)[big[:, 2]] * 255).astype(np.uint8)
    np.testing.assert_array_equal(decode_ids(rgba[None])[0], np.arange(70000))


def test_id_pass_beyond_pyrender_index_precision_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """pyrender stores indices as float32 (exact below 2**24); a mesh whose id layout needs more
    vertices is refused with its name, not drawn with rounded indices (the limit is lowered
    here so a small mesh reaches it)."""
    from meshedup.render import pyrender_backend as pb

    v, f = fx.grid_plane(2.0, half=1.0, n=4)
    mesh = mesh_from_arrays(v, f, name="big.ply")
    monkeypatch.setattr(pb, "MAX_GL_VERTICES", len(v))        # the copies go beyond it
    with pytest.raises(MeshError, match="big.ply.*float32"):
        open_backend("pyrender", {"camera": mesh}, 0.1, 200.0)


def test_refinement_fixes_ids_off_by_an_edge() -> None:
    """Ids moved across an edge, or lost at a silhouette, are put back by the exact test."""
    v, f = fx.grid_plane(3.0, half=2.0, n=6)
    mesh = mesh_from_arrays(v, f)
    cam = Camera(K, W, H, np.eye(4))
    truth = open_backend("raycast", {"m": mesh}, 0.1, 200.0).ids("m", cam)
    edge = np.zeros_like(truth, dtype=bool)                   # pixels beside another triangle
    edge[:, 1:] |= truth[:, 1:] != truth[:, :-1]
    wrong = truth.copy()
    wrong[:, 1:][edge[:, 1:]] = truth[:, :-1][edge[:, 1:]]    # take the left neighbour's id
    assert (wrong != truth).sum() > 50
    from meshedup.render.triangles import refine_ids

    np.testing.assert_array_equal(refine_ids(mesh, wrong, cam), truth)


def test_scaled_intrinsics_keep_pixel_centres() -> None:
    """A point seen at a full-size pixel centre lands where area resampling puts that pixel."""
    Ks, w, h = scale_intrinsics(K, 1241, 376, 0.25)
    assert (w, h) == (310, 94)
    sx, sy = w / 1241, h / 376
    X = np.array([0.7, -0.3, 5.0])
    p, q = K @ X, Ks @ X
    np.testing.assert_allclose(q[:2] / q[2], (p[:2] / p[2] + 0.5) * [sx, sy] - 0.5)
    rays = pixel_rays(Ks, w, h)
    np.testing.assert_allclose(rays[0, 0], np.linalg.solve(Ks, [0, 0, 1]))


# ----------------------------------------------------------------------------- bad input
def test_bad_meshes_name_the_file(tmp_path: Path) -> None:
    v, f = fx.grid_plane(2.0)
    with pytest.raises(MeshError, match="empty mesh"):
        mesh_from_arrays(v, f[:0], name="cam.ply")
    bad = v.copy()
    bad[3] = np.nan
    with pytest.raises(MeshError, match=r"nan.ply: 1 vertices are NaN"):
        mesh_from_arrays(bad, f, name="nan.ply")
    with pytest.raises(MeshError, match="out of range"):
        mesh_from_arrays(v, f + 1000, name="idx.ply")
    with pytest.raises(MeshError, match="not found"):
        load_mesh(tmp_path / "missing.ply")
    empty = tmp_path / "empty.ply"
    empty.write_text("ply\nformat ascii 1.0\nelement vertex 0\nelement face 0\n"
                     "property list uchar int vertex_indices\nend_header\n")
    with pytest.raises(MeshError, match=str(empty)):
        load_mesh(empty)
    nan_ply = tmp_path / "nanv.ply"
    nan_ply.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                       "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
                       "end_header\n0 0 1\nnan 1 1\n1 0 1\n3 0 1 2\n")
    with pytest.raises(MeshError, match=f"{nan_ply}.*NaN"):
        load_mesh(nan_ply)


def test_unavailable_backend_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    v, f = fx.grid_plane(2.0)
    mesh = mesh_from_arrays(v, f)
    with pytest.raises(BackendUnavailable, match="'vulkan' is unknown"):
        open_backend("vulkan", {"m": mesh}, 0.1, 10.0)
    from meshedup.render import gl

    def no_gl(platform: str = "egl") -> None:
        raise gl.RendererUnavailable("no headless OpenGL platform works (tried ['egl', 'osmesa'])")

    monkeypatch.setattr(gl, "import_pyrender", no_gl)
    with pytest.raises(BackendUnavailable, match="'pyrender' is unavailable.*render.backend=raycast"):
        open_backend("pyrender", {"m": mesh}, 0.1, 10.0)


def test_backends_import_the_shared_base_not_the_registry() -> None:
    """No import cycle: each backend imports :mod:`meshedup.render.base`, never the registry
    :mod:`meshedup.render.backends` that imports the backends (own process: a clean
    ``sys.modules``)."""
    import subprocess
    import sys

    script = ("import sys, meshedup.render.pyrender_backend, meshedup.render.raycast_backend; "
              "print('meshedup.render.base' in sys.modules, 'meshedup.render.backends' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split() == ["True", "False"]


def test_cv_to_gl_is_one_axis_flip_shared_by_every_gl_user() -> None:
    """``T_world_cam @ CV_TO_GL`` is the same camera with OpenGL axes: it looks along its -z
    (OpenCV's +z) with its +y up (OpenCV's -y); the synthetic cameras and the previews use
    the same matrix as the feature renderer."""
    from meshedup.recon import preview
    from meshedup.render import gl, pyrender_backend
    from meshedup.synth import camera as synth_camera

    T = _pose(30.0, (1.0, 2.0, 3.0))
    T_gl = T @ gl.CV_TO_GL
    np.testing.assert_array_equal(T_gl @ [0.0, 0.0, -1.0, 0.0], T @ [0.0, 0.0, 1.0, 0.0])
    np.testing.assert_array_equal(T_gl @ [0.0, 1.0, 0.0, 0.0], T @ [0.0, -1.0, 0.0, 0.0])
    np.testing.assert_array_equal(T_gl @ [1.0, 0.0, 0.0, 0.0], T @ [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(T_gl[:, 3], T[:, 3])   # same centre
    assert preview.CV_TO_GL is gl.CV_TO_GL and synth_camera.CV_TO_GL is gl.CV_TO_GL
    assert pyrender_backend.gl is gl and not hasattr(pyrender_backend, "CV_TO_GL")


# ----------------------------------------------------------------------------- the stage
@lru_cache(maxsize=None)
def _meshes() -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """A noisy 'camera' TSDF mesh and a noise-free 'laser' one of the same scene."""
    return fx.fused_like_mesh(voxel=0.1), fx.fused_like_mesh(seed=1, voxel=0.1, noise=0.0)


def _sequence(tmp_path: Path, n: int = 3, w: int = 128, h: int = 96) -> tuple[Path, Path]:
    (v, f, c), (v2, f2, _) = _meshes()
    fused = tmp_path / "fused"
    fx.write_mesh(fused / "camera.ply", v, f, c)
    fx.write_mesh(fused / "laser.ply", v2, f2)
    Kf = np.array([[100.0, 0, 63.7], [0, 100.0, 47.2], [0, 0, 1]])
    poses = np.stack([_pose(2.0 * i, (0.1 * i, 0, 0.2 * i)) for i in range(n)])
    raw = fx.write_sequence(tmp_path / "raw", poses, Kf, w, h)
    return raw, fused


def _run_stage(raw: Path, fused: Path, out: Path, exr: Path, *overrides: str) -> str:
    from pipeline import render as stage

    params = load_params(PARAMS, ["render.scales=[0.25,0.5]", "render.shard_frames=2", *overrides])
    args = argparse.Namespace(raw_dir=raw, fused_dir=fused, out=out, exr_dir=exr)
    return stage.main(args, params)


def test_stage_writes_readable_store_and_exr(tmp_path: Path) -> None:
    import xarray as xr
    import zarr

    from meshedup.io.exr import frame_path, read_frame

    raw, fused = _sequence(tmp_path)
    out, exr = tmp_path / "features.zarr", tmp_path / "features" / "exr"
    summary = _run_stage(raw, fused, out, exr)
    assert "3 frames x 2 scales" in summary
    root = zarr.open_group(str(out), mode="r")
    inputs = open_inputs(raw, fused)
    for scale, (w, h) in ((0.25, (32, 24)), (0.5, (64, 48))):
        g = root[f"s{scale:g}"]
        feats, ids = g["features"], g["ids"]
        assert feats.shape == (3, len(CHANNELS), h, w) and feats.dtype == np.float32
        assert ids.shape == (3, 2, h, w) and ids.dtype == np.int32
        assert list(feats.attrs["channels"]) == list(CHANNELS)
        assert list(ids.attrs["channels"]) == list(ID_CHANNELS)
        assert g.attrs["width"] == w and g.attrs["height"] == h and g.attrs["scale"] == scale
        np.testing.assert_allclose(g.attrs["K"], scale_intrinsics(inputs.K, 128, 96, scale)[0])
        np.testing.assert_allclose(g.attrs["poses"], inputs.poses)
        # no machine description in the cached store (the renderer string is logged instead)
        assert "gl_renderer" not in g.attrs and "gl_renderer" not in root.attrs
        assert g.attrs["backend"] == "pyrender"
        assert set(g.attrs["mesh_sha256"]) == {"camera", "laser"}
        assert g.attrs["params"]["render"]["shard_frames"] == 2
        data = np.asarray(feats[:])
        assert np.isfinite(data).all()
        valid = data[:, CHANNELS.index("valid")]
        assert 0.2 < valid.mean() < 0.95
        ds = xr.open_zarr(str(out), group=f"s{scale:g}", consolidated=False)
        assert ds["features"].dims == ("frame", "channel", "y", "x")
        np.testing.assert_array_equal(ds["features"].values, data)
        for i in range(3):
            chans, header = read_frame(frame_path(exr, scale, i))
            assert sorted(chans) == sorted(CHANNELS)
            for k, name in enumerate(CHANNELS):
                assert chans[name].dtype == np.float32
                np.testing.assert_array_equal(chans[name], data[i, k])  # bit-exact
            np.testing.assert_array_equal(header["pose"], inputs.poses[i])
            np.testing.assert_allclose(header["K"], g.attrs["K"])


def test_stage_clips_the_camera_mesh_at_the_stereo_range(tmp_path: Path) -> None:
    """The fixture's ground is seen from 2.05 m; with 16 disparities (100 px x 0.54 m / 16 =
    3.375 m, less a 0.2 m voxel) no camera surface is nearer than 3.175 m, the laser keeps it."""
    import zarr

    raw, fused = _sequence(tmp_path)
    rule = ("render.camera_near=stereo_range", "stereo.num_disparities=16", "fusion.voxel_length=0.2")
    got = {}
    for name, overrides in (("none", ()), ("stereo_range", rule)):
        out = tmp_path / name / "features.zarr"
        summary = _run_stage(raw, fused, out, tmp_path / name / "exr", *overrides)
        g = zarr.open_group(str(out), mode="r")["s0.5"]
        got[name] = (summary, dict(g.attrs["near_planes"]), np.asarray(g["features"][:]))
    zc = 100.0 * 0.54 / 16 - 0.2
    (s0, near0, f0), (s1, near1, f1) = got["none"], got["stereo_range"]
    assert near0 == {"camera": 0.1, "laser": 0.1} and "clipped" not in s0
    assert near1["camera"] == pytest.approx(zc) and near1["laser"] == 0.1
    assert f"camera mesh clipped nearer than {zc:.2f} m (stereo_range)" in s1
    inv = CHANNELS.index("invdepth")
    assert f0[:, inv].max() > 1.0 / 2.2           # near ground without the rule
    assert f1[:, inv].max() <= 1.0 / zc + 1e-5    # none nearer than the plane with it
    las = CHANNELS.index("laser_invdepth")
    np.testing.assert_array_equal(f0[:, las], f1[:, las])


@pytest.mark.slow
def test_stage_is_deterministic_across_workers_and_backends_match(tmp_path: Path) -> None:
    import zarr

    raw, fused = _sequence(tmp_path, n=2)
    outs = {}
    for name, overrides in (("a", ("render.workers=1",)), ("b", ("render.workers=2",)),
                            ("rc", ("render.backend=raycast", "render.write_exr=false"))):
        out = tmp_path / f"{name}.zarr"
        _run_stage(raw, fused, out, tmp_path / f"{name}_exr", *overrides)
        outs[name] = zarr.open_group(str(out), mode="r")["s0.5"]
    assert not any((tmp_path / "rc_exr").iterdir())          # created, empty
    np.testing.assert_array_equal(outs["a"]["features"][:], outs["b"]["features"][:])
    np.testing.assert_array_equal(outs["a"]["ids"][:], outs["b"]["ids"][:])
    a, b = np.asarray(outs["a"]["ids"][:]), np.asarray(outs["rc"]["ids"][:])
    both = (a >= 0) & (b >= 0)
    assert (a[both] == b[both]).mean() > 0.999


def test_pose_count_mismatch_names_the_file(tmp_path: Path) -> None:
    raw, fused = _sequence(tmp_path, n=3)
    poses = raw / "dataset" / "poses" / "00.txt"
    poses.write_text("".join(poses.read_text().splitlines(keepends=True)[:2]))
    with pytest.raises(KittiFormatError, match=f"{poses}: 2 poses but 3 frames"):
        _run_stage(raw, fused, tmp_path / "o.zarr", tmp_path / "exr")
    assert not (tmp_path / "o.zarr").exists()
    raw, fused = _sequence(tmp_path / "b", n=3)
    (raw / "dataset" / "sequences" / "00" / "image_2" / "000002.png").unlink()
    with pytest.raises(KittiFormatError, match="image_2: 2 images but 3 frames"):
        open_inputs(raw, fused)


def test_missing_or_empty_mesh_names_the_file(tmp_path: Path) -> None:
    raw, fused = _sequence(tmp_path, n=1)
    (fused / "laser.ply").unlink()
    with pytest.raises(FileNotFoundError, match="laser.ply"):
        _run_stage(raw, fused, tmp_path / "o.zarr", tmp_path / "exr")
    (fused / "laser.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nelement face 0\n"
                                     "property list uchar int vertex_indices\nend_header\n")
    with pytest.raises(MeshError, match="laser.ply: empty"):
        _run_stage(raw, fused, tmp_path / "o.zarr", tmp_path / "exr")
    assert not (tmp_path / "o.zarr").exists() and not (tmp_path / "exr").exists()


@pytest.mark.slow
def test_interrupted_render_leaves_no_complete_looking_output(tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch,
                                                              caplog: pytest.LogCaptureFixture) -> None:
    from pipeline import render as stage

    raw, fused = _sequence(tmp_path, n=3)
    out, exr = tmp_path / "f.zarr", tmp_path / "exr"

    def killed(*args, **kwargs):
        def on_frame(scale: float, i: int) -> None:
            if scale == 0.5 and i == 1:
                raise KeyboardInterrupt("killed")
        return render_sequence(*args, **kwargs, on_frame=on_frame)

    monkeypatch.setattr(stage, "render_sequence", killed)
    with pytest.raises(KeyboardInterrupt):
        _run_stage(raw, fused, out, exr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fused", "raw"]
    # through the command-line entry point: exit status 130 and one line, not a traceback
    from pipeline._stage import run_stage

    with pytest.raises(SystemExit) as exit_info:
        run_stage("render", stage._paths, stage.main,
                  ["--params", str(PARAMS), str(raw), str(fused), str(out), str(exr),
                   "render.scales=[0.25,0.5]"])
    assert exit_info.value.code == 130
    assert [r.getMessage() for r in caplog.records if r.levelname == "ERROR"] == [
        "interrupted: nothing published (outputs appear only when a stage completes)"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fused", "raw"]


@pytest.mark.slow
def test_sigkill_leaves_only_a_temporary(tmp_path: Path) -> None:
    """A hard kill mid-run leaves a hidden ``.f.zarr.tmp-<pid>`` only; the next run cleans it."""
    import os
    import signal
    import subprocess
    import sys
    import time

    raw, fused = _sequence(tmp_path, n=10, w=256, h=192)
    out, exr = tmp_path / "f.zarr", tmp_path / "exr"
    cmd = [sys.executable, "-m", "pipeline.render", "--params", str(PARAMS), str(raw), str(fused),
           str(out), str(exr), "render.backend=raycast", "render.scales=[1.0]"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob(".exr.tmp-*/s1/000000.exr")):
        time.sleep(0.005)
    workers = [int(c) for t in Path(f"/proc/{proc.pid}/task").iterdir()
               for c in (t / "children").read_text().split()]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    # the frame pool (render.workers = 2 by default) dies with the stage: no orphan keeps
    # writing into the temporary
    time.sleep(1.0)
    alive = [w for w in workers if Path(f"/proc/{w}").exists()
             and Path(f"/proc/{w}/stat").read_text().split()[2] != "Z"]
    assert workers and not alive, (workers, alive)
    assert not out.exists() and not exr.exists()
    assert list(tmp_path.glob(".f.zarr.tmp-*"))
    _run_stage(raw, fused, out, exr, "render.scales=[0.25]")
    assert out.exists() and exr.exists()
    assert not list(tmp_path.glob(".*.tmp-*"))


_OSMESA_SCRIPT = """
import numpy as np
import render_fixtures as fx
from meshedup.render.backends import open_backend
from meshedup.render.camera import Camera
from meshedup.render.triangles import mesh_from_arrays
v, f, c = fx.fused_like_mesh(voxel=0.15)
m = mesh_from_arrays(v, f, c)
K = np.array([[156.0, 0, 91.4], [0, 150.0, 75.8], [0, 0, 1]])
cam = Camera(K, 192, 144, np.eye(4))
gl_be = open_backend("pyrender", {"m": m}, 0.1, 200.0, platform="osmesa")
a, b = gl_be.ids("m", cam), open_backend("raycast", {"m": m}, 0.1, 200.0).ids("m", cam)
both = (a >= 0) & (b >= 0)
import os
print(os.environ["PYOPENGL_PLATFORM"], both.sum(), (a[both] == b[both]).mean())
"""


@pytest.mark.slow
def test_osmesa_platform_gives_the_same_ids() -> None:
    """The OSMesa fallback rasterises ids as exactly as EGL (own process: the platform is
    chosen once per process)."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _OSMESA_SCRIPT], capture_output=True, text=True,
                         timeout=300, cwd=Path(__file__).resolve().parent)
    assert res.returncode == 0, res.stderr[-2000:]
    platform, covered, agree = res.stdout.split()
    # one view of ~10k pixels: sub-pixel snapping (see the EGL cross-check) moves a few edges
    assert platform == "osmesa" and int(covered) > 5000 and float(agree) >= 0.998


def test_pyrender_draws_with_the_exact_camera_pose_from_the_first_frame() -> None:
    """pyrender's Node(matrix=...) rebuilds the matrix from a quaternion, a few ulps off; the
    backend must draw every frame, the first included, with the pose as given, or a frame
    rendered first (a pool worker's first) differs on edge pixels from the same frame rendered
    later (seen on a real KITTI frame: one pixel's triangle)."""
    v, f = fx.grid_plane(2.0, half=6.0, n=7)
    mesh = mesh_from_arrays(v, f, name="plane")
    be = open_backend("pyrender", {"camera": mesh, "laser": mesh}, 0.1, 200.0)
    try:
        for yaw, t in ((17.3, (0.31, -0.2, 0.7)), (-41.9, (1.3, 0.1, -0.4))):
            T = _pose(yaw, t)
            be.render("camera", Camera(K, W, H, T))
            node = be._cam_node
            want = T.copy()
            want[:3, 3] -= be.origin
            np.testing.assert_array_equal(be.scene.get_pose(node), want @ gl.CV_TO_GL)
    finally:
        be.close()
