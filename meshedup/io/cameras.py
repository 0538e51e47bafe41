"""Camera trajectories in the formats reconstructions come with: KITTI odometry, Open3D's
``PinholeCameraTrajectory`` JSON and COLMAP's text model; and the checks that a trajectory
looks at its mesh.

Every reader returns a :class:`CameraRig`: one pinhole camera (full-size ``K``, OpenCV
convention: x right, y down, z forward, the centre of the top-left pixel at (0, 0)), its image
size, one camera -> world pose per frame and the colour image of each frame. Conventions of
the formats, converted here once:

- **KITTI odometry** (``calib.txt``, a poses file, ``image_2/NNNNNN.png``): poses are cam0 ->
  world; the colour camera cam2's pose is ``T_w_cam0 @ inv(T_cam2_cam0)``, ``K`` from P2.
- **Open3D** (``o3d.io.write_pinhole_camera_trajectory``): per frame ``extrinsic`` is world ->
  camera, 16 numbers in column-major order, ``intrinsic.intrinsic_matrix`` 9 numbers column-
  major, ``intrinsic.width/height``; pixel centres at integers (as OpenCV). Frames are matched
  to the images of the folder in sorted name order.
- **COLMAP** text model (``cameras.txt``, ``images.txt``): per image a world -> camera rotation
  as a quaternion ``QW QX QY QZ`` and translation ``TX TY TZ``, matched to images by ``NAME``;
  camera models ``SIMPLE_PINHOLE`` (f, cx, cy), ``PINHOLE`` (fx, fy, cx, cy) and ``OPENCV``
  with zero distortion. COLMAP puts the centre of the top-left pixel at (0.5, 0.5): cx and cy
  are shifted by -0.5 into the OpenCV convention. Frames are ordered by image name.

Errors are :class:`CameraFormatError` naming the file and the entry.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from meshedup.core.errors import InputError

FORMATS = ("kitti", "open3d", "colmap")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


class CameraFormatError(InputError):
    """A camera or trajectory file that is missing, malformed or implausible; names the file."""


@dataclass
class CameraRig:
    """One pinhole camera along a trajectory.

    Attributes:
        K: (3, 3) full-size intrinsics, OpenCV pixel convention. width, height: image size (px).
        poses: (N, 4, 4) camera -> world, OpenCV axes (x right, y down, z forward).
        images: the N colour images, in frame order.
        sources: the files it was read from (for the record).
    """

    K: np.ndarray
    width: int
    height: int
    poses: np.ndarray
    images: list[Path]
    sources: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.poses)


def _rigid(T: np.ndarray, what: str) -> np.ndarray:
    """``T`` if it is a finite rigid 4x4 (:func:`meshedup.io.kitti.check_rigid`, plus the last row)."""
    from meshedup.io.kitti import check_rigid

    T = np.asarray(T, dtype=np.float64)
    check_rigid(T, what)
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-4):
        raise CameraFormatError(f"{what}: last row of the transform is not 0 0 0 1")
    return T


def _check_K(K: np.ndarray, width: int, height: int, what: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise CameraFormatError(f"{what}: intrinsics must be a finite 3x3 matrix")
    if not (K[0, 0] > 0 and K[1, 1] > 0) or abs(K[0, 1]) > 1e-9 or not np.allclose(K[2], [0, 0, 1]) \
            or abs(K[1, 0]) > 1e-9:
        raise CameraFormatError(f"{what}: intrinsics must be a pinhole [[fx, 0, cx], [0, fy, cy], "
                                f"[0, 0, 1]] with fx, fy > 0, got {K.tolist()}")
    if not (width > 0 and height > 0):
        raise CameraFormatError(f"{what}: image size must be positive, got {width}x{height}")
    return K


def _image_list(folder: Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise CameraFormatError(f"{folder}: image folder not found")
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _image_size(path: Path) -> tuple[int, int]:
    from meshedup.io.kitti import image_size

    return image_size(path)


def _same_size(images: Sequence[Path], width: int, height: int, what: str) -> None:
    w, h = _image_size(images[0])
    if (w, h) != (width, height):
        raise CameraFormatError(f"{what}: intrinsics are for {width}x{height} images, but "
                                f"{images[0]} is {w}x{h}")


# ----------------------------------------------------------------------------- KITTI
def read_kitti(calib: Path, poses: Path, images: Path) -> CameraRig:
    """KITTI odometry: ``calib.txt`` (P0..P3, Tr), a cam0 -> world poses file and the cam2
    folder of ``NNNNNN.png`` numbered from 0, one per pose."""
    from meshedup.io.kitti import frame_name, read_calib, read_poses

    calib, poses, images = Path(calib), Path(poses), Path(images)
    cal = read_calib(calib)            # KittiFormatError naming the file and the missing key
    T_w_cam0 = read_poses(poses)
    pngs = sorted(p.name for p in _image_list(images) if p.suffix == ".png")
    expected = [frame_name(i, "png") for i in range(len(T_w_cam0))]
    if len(pngs) != len(T_w_cam0):
        raise CameraFormatError(f"{images}: {len(pngs)} images but {len(T_w_cam0)} poses in {poses}")
    if pngs != expected:
        odd = sorted(set(pngs) - set(expected))[:3]
        raise CameraFormatError(f"{images}: images must be named {expected[0]}..{expected[-1]} "
                                f"(one per pose of {poses}); found {odd}")
    paths = [images / n for n in expected]
    width, height = _image_size(paths[0])
    return CameraRig(cal.K(2), width, height, T_w_cam0 @ np.linalg.inv(cal.T_cam_cam0(2)), paths,
                     {"format": "kitti", "calib": str(calib), "poses": str(poses), "images": str(images)})


# ----------------------------------------------------------------------------- Open3D
def _get(d: Any, key: str, what: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise CameraFormatError(f"{what}: missing '{key}'")
    return d[key]


def read_open3d(trajectory: Path, images: Path) -> CameraRig:
    """An Open3D ``PinholeCameraTrajectory`` JSON and the folder of its frames' images (sorted
    by name, one per entry of ``parameters``); every entry must have the same intrinsics."""
    trajectory = Path(trajectory)
    if not trajectory.is_file():
        raise CameraFormatError(f"{trajectory}: trajectory file not found")
    try:
        doc = json.loads(trajectory.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CameraFormatError(f"{trajectory}: not a JSON file ({exc})") from exc
    params = _get(doc, "parameters", str(trajectory))
    if not isinstance(params, list) or not params:
        raise CameraFormatError(f"{trajectory}: 'parameters' must be a non-empty list of cameras")
    K0 = size0 = None
    poses = []
    for i, p in enumerate(params):
        what = f"{trajectory}: parameters[{i}]"
        ext = np.asarray(_get(p, "extrinsic", what), dtype=np.float64)
        intr = _get(p, "intrinsic", what)
        mat = np.asarray(_get(intr, "intrinsic_matrix", f"{what}.intrinsic"), dtype=np.float64)
        size = (int(_get(intr, "width", f"{what}.intrinsic")), int(_get(intr, "height", f"{what}.intrinsic")))
        if ext.size != 16 or mat.size != 9:
            raise CameraFormatError(f"{what}: extrinsic needs 16 numbers and intrinsic_matrix 9, "
                                    f"got {ext.size} and {mat.size}")
        K = _check_K(mat.reshape(3, 3, order="F"), *size, f"{what}.intrinsic")
        if K0 is None:
            K0, size0 = K, size
        elif size != size0 or not np.allclose(K, K0, rtol=0, atol=1e-9):
            raise CameraFormatError(f"{what}: intrinsics differ from parameters[0]'s (one camera expected)")
        T_cam_w = _rigid(ext.reshape(4, 4, order="F"), f"{what}.extrinsic")
        poses.append(np.linalg.inv(T_cam_w))
    imgs = _image_list(images)
    if len(imgs) != len(poses):
        raise CameraFormatError(f"{images}: {len(imgs)} images but {len(poses)} cameras in {trajectory}")
    _same_size(imgs, *size0, str(trajectory))
    return CameraRig(K0, size0[0], size0[1], np.stack(poses), imgs,
                     {"format": "open3d", "trajectory": str(trajectory), "images": str(images)})


def write_open3d(rig: CameraRig, path: Path) -> None:
    """``rig`` as an Open3D ``PinholeCameraTrajectory`` JSON (the layout Open3D writes)."""
    params = [{"class_name": "PinholeCameraParameters", "version_major": 1, "version_minor": 0,
               "extrinsic": np.linalg.inv(T).reshape(-1, order="F").tolist(),
               "intrinsic": {"width": int(rig.width), "height": int(rig.height),
                             "intrinsic_matrix": np.asarray(rig.K).reshape(-1, order="F").tolist()}}
              for T in rig.poses]
    Path(path).write_text(json.dumps({"class_name": "PinholeCameraTrajectory", "parameters": params,
                                      "version_major": 1, "version_minor": 0}, indent=1))


# ----------------------------------------------------------------------------- COLMAP
COLMAP_MODELS = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "OPENCV": 8}
"""Camera models read, with their parameter counts (OPENCV only with zero distortion)."""


def _lines(path: Path) -> list[tuple[int, str]]:
    if not path.is_file():
        raise CameraFormatError(f"{path}: COLMAP file not found")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            out.append((n, s))
    return out


def _quat_to_R(qw: float, qx: float, qy: float, qz: float, what: str) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = np.array([qx, qy, qz, qw], dtype=np.float64)
    norm = np.linalg.norm(q)
    if not np.isfinite(q).all() or abs(norm - 1) > 1e-3:
        raise CameraFormatError(f"{what}: quaternion {qw} {qx} {qy} {qz} is not of unit length")
    return Rotation.from_quat(q / norm).as_matrix()


def read_colmap(model_dir: Path, images: Path) -> CameraRig:
    """A COLMAP text model folder (``cameras.txt``, ``images.txt``) and the image folder its
    ``NAME`` s are relative to; one camera (all images share it)."""
    model_dir, images = Path(model_dir), Path(images)
    cam_file, img_file = model_dir / "cameras.txt", model_dir / "images.txt"
    cams = {}
    for n, s in _lines(cam_file):
        f = s.split()
        what = f"{cam_file}:{n}"
        if len(f) < 4:
            raise CameraFormatError(f"{what}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got '{s}'")
        model = f[1]
        if model not in COLMAP_MODELS:
            raise CameraFormatError(f"{what}: camera model {model} not supported (only "
                                    f"{', '.join(COLMAP_MODELS)} with zero distortion; undistort first)")
        vals = [float(v) for v in f[4:]]
        if len(vals) != COLMAP_MODELS[model]:
            raise CameraFormatError(f"{what}: {model} needs {COLMAP_MODELS[model]} parameters, got {len(vals)}")
        if model == "SIMPLE_PINHOLE":
            fx = fy = vals[0]
            cx, cy = vals[1:3]
        else:
            fx, fy, cx, cy = vals[:4]
            if model == "OPENCV" and any(abs(v) > 1e-12 for v in vals[4:]):
                raise CameraFormatError(f"{what}: OPENCV distortion {vals[4:]} is not zero (undistort the "
                                        "images first, e.g. colmap image_undistorter)")
        w, h = int(f[2]), int(f[3])
        # COLMAP: centre of the top-left pixel at (0.5, 0.5); OpenCV/KITTI: at (0, 0)
        K = _check_K(np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]]), w, h, what)
        cams[f[0]] = (K, w, h)
    if not cams:
        raise CameraFormatError(f"{cam_file}: no camera")
    entries = _lines(img_file)
    frames = []
    # images.txt: two lines per image (the pose line, then its 2D points, possibly empty: an
    # empty points line is dropped with the blank lines, so pose lines are told apart by shape)
    for n, s in entries:
        f = s.split()
        if len(f) != 10:
            continue  # a POINTS2D line (x, y, POINT3D_ID triples)
        what = f"{img_file}:{n}"
        try:
            qw, qx, qy, qz, tx, ty, tz = map(float, f[1:8])
        except ValueError as exc:
            raise CameraFormatError(f"{what}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, "
                                    f"got '{s}'") from exc
        if f[8] not in cams:
            raise CameraFormatError(f"{what}: camera {f[8]} is not in {cam_file}")
        T = np.eye(4)
        T[:3, :3] = _quat_to_R(qw, qx, qy, qz, what)
        T[:3, 3] = [tx, ty, tz]
        frames.append((f[9], f[8], np.linalg.inv(T), what))
    if not frames:
        raise CameraFormatError(f"{img_file}: no image")
    if len({c for _, c, _, _ in frames}) != 1:
        raise CameraFormatError(f"{img_file}: the images use cameras {sorted({c for _, c, _, _ in frames})}; "
                                "one camera expected")
    frames.sort(key=lambda t: t[0])
    K, w, h = cams[frames[0][1]]
    paths = []
    for name, _, _, what in frames:
        p = images / name
        if not p.is_file():
            raise CameraFormatError(f"{what}: image {p} not found")
        paths.append(p)
    _same_size(paths, w, h, str(cam_file))
    return CameraRig(K, w, h, np.stack([T for _, _, T, _ in frames]), paths,
                     {"format": "colmap", "model": str(model_dir), "images": str(images)})


def write_colmap(rig: CameraRig, model_dir: Path) -> None:
    """``rig`` as a COLMAP text model (one PINHOLE camera; image names relative to the rig's
    image folder)."""
    from scipy.spatial.transform import Rotation

    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    K = rig.K
    (model_dir / "cameras.txt").write_text(
        "# CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]\n"
        f"1 PINHOLE {rig.width} {rig.height} {float(K[0, 0])!r} {float(K[1, 1])!r} {float(K[0, 2]) + 0.5!r} "
        f"{float(K[1, 2]) + 0.5!r}\n")
    lines = ["# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", "# POINTS2D[] as (X, Y, POINT3D_ID)"]
    for i, (T, img) in enumerate(zip(rig.poses, rig.images)):
        T_cw = np.linalg.inv(T)
        qx, qy, qz, qw = map(float, Rotation.from_matrix(T_cw[:3, :3]).as_quat())
        t = [float(v) for v in T_cw[:3, 3]]
        lines += [f"{i + 1} {qw!r} {qx!r} {qy!r} {qz!r} {t[0]!r} {t[1]!r} {t[2]!r} 1 {Path(img).name}", ""]
    (model_dir / "images.txt").write_text("\n".join(lines) + "\n")


def read_rig(fmt: str, images: Path, *, calib: Path | None = None, poses: Path | None = None,
             trajectory: Path | None = None, colmap: Path | None = None) -> CameraRig:
    """The reader of ``fmt`` (:data:`FORMATS`) with the files it needs (a named error for a
    missing one)."""
    need = {"kitti": {"calib": calib, "poses": poses}, "open3d": {"trajectory": trajectory},
            "colmap": {"colmap": colmap}}
    if fmt not in need:
        raise CameraFormatError(f"camera format '{fmt}' unknown; one of {', '.join(FORMATS)}")
    missing = [k for k, v in need[fmt].items() if v is None]
    if missing:
        raise CameraFormatError(f"camera format {fmt} needs --{' --'.join(missing)}")
    if fmt == "kitti":
        return read_kitti(calib, poses, images)
    if fmt == "open3d":
        return read_open3d(trajectory, images)
    return read_colmap(colmap, images)


# ----------------------------------------------------------------------------- plausibility
@dataclass
class ViewCheck:
    """How the mesh sits in the views: per frame the share of sampled vertices in front of the
    camera inside the image and within the depth range, and their median depth."""

    in_view: np.ndarray
    behind: np.ndarray
    median_depth: np.ndarray


def view_fractions(vertices: np.ndarray, rig: CameraRig, depth_range: tuple[float, float]) -> ViewCheck:
    """:class:`ViewCheck` of ``vertices`` (M, 3, world) along ``rig``."""
    v = np.asarray(vertices, dtype=np.float64)
    h = np.c_[v, np.ones(len(v))]
    zn, zf = depth_range
    in_view, behind, med = [], [], []
    for T in rig.poses:
        c = (np.linalg.inv(T) @ h.T)[:3]
        z = c[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = rig.K[0, 0] * c[0] / z + rig.K[0, 2]
            w = rig.K[1, 1] * c[1] / z + rig.K[1, 2]
        inside = (z > 0) & (u >= -0.5) & (u < rig.width - 0.5) & (w >= -0.5) & (w < rig.height - 0.5)
        ok = inside & (z >= zn) & (z <= zf)
        in_view.append(ok.mean())
        behind.append((z <= 0).mean())
        med.append(float(np.median(z[inside])) if inside.any() else math.nan)
    return ViewCheck(np.array(in_view), np.array(behind), np.array(med))


OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Camera axes: OpenGL (x right, y up, z backwards) -> OpenCV (x right, y down, z forward)."""


def check_rig(vertices: np.ndarray, rig: CameraRig, depth_range: tuple[float, float],
              min_in_view: float = 0.01, sample: int = 20000, seed: int = 0) -> dict[str, Any]:
    """Check that the trajectory looks at the mesh; :class:`CameraFormatError` naming the check
    (and the likely cause) otherwise. Checks, on a sample of ``sample`` vertices:

    - ``in-view``: in at least half of the frames, at least ``min_in_view`` of the vertices lie
      in front of the camera, inside the image and within ``depth_range``. When they do not,
      the same is tried with the poses inverted (world -> camera given for camera -> world), with
      OpenGL camera axes and with the mesh scaled by 1/1000 and 1/100 (millimetres or
      centimetres) and by 1000; the alternative that passes is named in the error.

    Returns the measured shares (``correct.json``)."""
    v = np.asarray(vertices, dtype=np.float64)
    if len(v) == 0:
        raise CameraFormatError("the mesh has no vertex")
    if len(v) > sample:
        v = v[np.random.default_rng(seed).choice(len(v), sample, replace=False)]

    def passes(vv: np.ndarray, r: CameraRig) -> tuple[bool, ViewCheck]:
        c = view_fractions(vv, r, depth_range)
        return bool(np.mean(c.in_view >= min_in_view) >= 0.5), c

    ok, c = passes(v, rig)
    record = {"in_view_median": float(np.median(c.in_view)), "behind_median": float(np.median(c.behind)),
              "median_depth_m": float(np.nanmedian(c.median_depth)) if np.isfinite(c.median_depth).any() else None,
              "frames_in_view": int(np.sum(c.in_view >= min_in_view)), "frames": len(rig)}
    if ok:
        return record
    alternatives = [
        ("the poses inverted (world -> camera given where camera -> world is expected)",
         v, lambda r: [np.linalg.inv(T) for T in r.poses]),
        ("OpenGL camera axes (y up, z backwards) instead of OpenCV's (y down, z forward)",
         v, lambda r: [T @ OPENGL_TO_OPENCV for T in r.poses]),
        ("the mesh in millimetres (scaled by 1/1000)", v / 1000.0, lambda r: list(r.poses)),
        ("the mesh in centimetres (scaled by 1/100)", v / 100.0, lambda r: list(r.poses)),
        ("the mesh in kilometres (scaled by 1000)", v * 1000.0, lambda r: list(r.poses)),
    ]
    hint = ""
    for text, vv, poses in alternatives:
        alt = CameraRig(rig.K, rig.width, rig.height, np.stack(poses(rig)), rig.images)
        if passes(vv, alt)[0]:
            hint = f"; it would with {text}"
            break
    why = (f"{record['behind_median']:.0%} of the mesh behind the camera" if record["behind_median"] > 0.5
           else f"median depth of the vertices in the image {record['median_depth_m']:.4g} m, depth range "
                f"{depth_range[0]:g}..{depth_range[1]:g} m" if record["median_depth_m"] is not None
           else "no vertex inside the image")
    raise CameraFormatError(
        f"check in-view failed: the mesh is in view (>= {min_in_view:.0%} of its vertices in front, inside the "
        f"image, within the depth range) in only {record['frames_in_view']} of {len(rig)} frames "
        f"(in the median frame: {why}){hint}. Check the pose convention, the camera axes and the mesh's units")


def motion_warning(rig: CameraRig, min_step: float = 0.05, share: float = 0.8) -> str | None:
    """The ``motion`` check, a warning (one line, or None): over the steps where the camera moves
    more than ``min_step`` (the poses' units), the share that go backwards along the camera's own
    optical axis (displacement in the camera frame with z < -|xy|). Where more than ``share``
    do, the poses are likely inverted: a world -> camera pose read as camera -> world turns a
    forward drive with little rotation into a backward one, which the in-view check cannot see."""
    c = rig.poses[:, :3, 3]
    steps = []
    for a, b, T in zip(c[:-1], c[1:], rig.poses[:-1]):
        d = T[:3, :3].T @ (b - a)
        if np.linalg.norm(d) > min_step:
            steps.append(d[2] < -np.linalg.norm(d[:2]))
    if len(steps) < 2 or np.mean(steps) <= share:
        return None
    return (f"check motion: the camera moves backwards along its optical axis in {np.mean(steps):.0%} of "
            f"{len(steps)} steps: are the poses inverted (world -> camera given where camera -> world "
            "is expected)?")
