"""Ground truth: the camera mesh's inverse-depth error against the laser mesh (paper eq. 1).

``Δgt = A/d_c - A/d_l`` per pixel of the virtual camera, where ``A/d_c`` is the feature store's
``invdepth`` channel (camera mesh) and ``A/d_l`` its ``laser_invdepth`` channel (laser mesh),
both already scaled by the store's ``A``.

Mask: as the paper (and design §4), where the laser mesh has a surface (``laser_valid``); with
``data.laser_support: nearest_return`` not where that surface is nearer than any return the
laser measured in the image (:func:`nearest_return`): the TSDF fusion builds such surfaces (a car
that drove ahead smeared over the road, surfaces closed across a gap) without a measurement.
Where the camera mesh has a hole there, its inverse depth is 0 by convention ("no surface"), so
Δgt = ``-A/d_l``: the correction ``A/d_c - Δ*`` can fill the hole, and an uncorrected hole
counts as an error in the metrics, as it does for a user of the mesh. The fraction of pixels
that are such holes is recorded per frame (``camera_hole_fraction``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from meshedup.core import store
from meshedup.io.kitti import KittiFormatError, KittiSequence

GT_ARRAYS = ("delta", "mask")
"""Arrays of each scale group of a ground-truth store."""

_NEEDED = ("invdepth", "laser_invdepth", "valid", "laser_valid")


def nearest_return(seq: KittiSequence, min_range: float) -> tuple[float, int]:
    """The nearest laser return that lands in image_2, over every frame of ``seq``.

    Returns with range ``>= min_range`` (``fusion.laser_min_depth``: those the laser mesh is
    fused from) are taken into the rectified camera frame (calib ``Tr``, then ``P2``); of those
    in front of the camera and inside the image, the smallest depth (camera z, metres) and the
    frame it is in. KittiFormatError naming the velodyne folder if no return lands in the image.
    """
    P2, T = seq.calib.P[2], seq.calib.T_cam0_velo  # P2 projects rectified cam0 coordinates
    w, h = seq.image_size
    best = (np.inf, -1)
    for i in range(len(seq)):
        pts = np.asarray(seq.velodyne(i)[:, :3], np.float64)
        pts = pts[np.einsum("ij,ij->i", pts, pts) >= min_range ** 2]
        cam = pts @ T[:3, :3].T + T[:3, 3]
        uvw = cam @ P2[:, :3].T + P2[:, 3]
        front = uvw[:, 2] > 1e-6
        u, v = uvw[front, 0] / uvw[front, 2], uvw[front, 1] / uvw[front, 2]
        z = cam[front, 2][(u >= 0) & (u < w) & (v >= 0) & (v < h)]
        if z.size and float(z.min()) < best[0]:
            best = (float(z.min()), i)
    if best[1] < 0:
        raise KittiFormatError(f"{seq.velodyne_path(0).parent}: no laser return with range >= "
                               f"{min_range} m lands in image_2 in any frame")
    return best


def delta_gt(invdepth: np.ndarray, laser_invdepth: np.ndarray, valid: np.ndarray,
             laser_valid: np.ndarray, max_laser_invdepth: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Δgt and mask of frames.

    Args:
        invdepth: ``(..., H, W)`` camera-mesh inverse depth A/d_c, A/m (0 = no surface).
        laser_invdepth: same shape, laser-mesh inverse depth A/d_l, A/m.
        valid, laser_valid: same shape, 1 where the camera / laser mesh has a surface.
        max_laser_invdepth: laser surfaces of larger inverse depth (nearer) are not targets.
    Returns:
        ``delta`` float32 (A/m; 0 outside the mask) and ``mask`` uint8 (1 = a laser surface
        that is a target).
    """
    shapes = {a.shape for a in (invdepth, laser_invdepth, valid, laser_valid)}
    if len(shapes) != 1:
        raise ValueError(f"delta_gt: inputs differ in shape: {sorted(shapes)}")
    mask = (np.asarray(laser_valid) > 0.5) & ~(np.asarray(laser_invdepth) > max_laser_invdepth)
    invdepth = np.where(np.asarray(valid) > 0.5, invdepth, 0.0)  # "no surface" is 0, exactly
    for name, a in (("invdepth", invdepth), ("laser_invdepth", laser_invdepth)):
        if not np.isfinite(a[mask]).all():
            raise ValueError(f"delta_gt: non-finite {name} on valid pixels")
    delta = np.where(mask, invdepth.astype(np.float64) - laser_invdepth, 0.0).astype(np.float32)
    return delta, mask.astype(np.uint8)


def build_groundtruth(features_path: Path, out_path: Path, A: float,
                      shard_frames: int | None = None,
                      min_laser_depth: float = 0.0) -> dict[str, Any]:
    """Write the ground-truth store ``out_path`` for every scale group of ``features_path``.

    Checks that the feature store's ``A`` equals ``A`` (params ``data.A``). Reads and writes a
    shard of frames at a time; ``shard_frames`` defaults to the feature store's shard size.
    Laser surfaces nearer than ``min_laser_depth`` metres (0: none) are left out of the mask;
    each scale group records their share of the laser surface (``near_laser_fraction``).
    Published atomically (nothing at ``out_path`` on error).

    Returns:
        summary: scales and mean valid fraction per scale.
    """
    max_linv = A / min_laser_depth if min_laser_depth > 0 else np.inf
    mask_rule = (f"laser_valid and laser depth >= {min_laser_depth:.4g} m (data.laser_support)"
                 if min_laser_depth > 0 else "laser_valid (the laser mesh has a surface)")
    features_path, out_path = Path(features_path), Path(out_path)
    root = store.open_group(features_path)
    scales = sorted(k for k in root.group_keys() if k.startswith("s"))
    if not scales:
        raise store.StoreError(f"{features_path}: no scale groups (s<scale>)")
    summary: dict[str, Any] = {}
    with store.atomic_dir(out_path) as tmp:
        store.create_group(tmp, {"source": str(features_path), "A": A,
                                 "arrays": list(GT_ARRAYS), "stage": "groundtruth"})
        for name in scales:
            g = root[name]
            if "features" not in g:
                raise store.StoreError(f"{features_path}/{name}: no 'features' array")
            arr = g["features"]
            store_A = g.attrs.get("A")
            if store_A is None:
                raise store.StoreError(f"{features_path}/{name}: attribute 'A' missing")
            if not np.isclose(float(store_A), A, rtol=1e-6):
                raise store.StoreError(
                    f"{features_path}/{name}: rendered with A={store_A}, params data.A={A}; "
                    "rerun the render stage")
            if arr.ndim != 4:
                raise store.StoreError(f"{features_path}/{name}/features: expected (frame, channel, y, x), "
                                       f"got shape {arr.shape}")
            idx = store.channel_index(arr, _NEEDED, features_path)
            n, _, h, w = arr.shape
            shard = int(shard_frames or (arr.shards[0] if arr.shards else 1))
            out_attrs = {"A": A, "scale": g.attrs.get("scale"), "width": w, "height": h,
                         "source": f"{features_path}/{name}/features",
                         "mask": mask_rule, "min_laser_depth": float(min_laser_depth),
                         "units": {"delta": "A/m (A/d_c - A/d_l)", "mask": "1"}}
            gg = store.create_group(tmp, out_attrs, group=name)
            wd = store.FrameWriter(gg, "delta", n, (h, w), shard, {"units": "A/m"})
            wm = store.FrameWriter(gg, "mask", n, (h, w), shard, {"units": "1"}, dtype="uint8")
            valid_fraction: list[float] = []
            hole_fraction: list[float] = []
            near, laser = 0, 0
            for start in range(0, n, shard):
                sl = slice(start, min(n, start + shard))
                block = store.read_frames(arr, (sl, idx), features_path)
                inv, linv, val, lval = (block[:, i] for i in range(4))
                delta, mask = delta_gt(inv, linv, val, lval, max_linv)
                laser += int(np.count_nonzero(lval > 0.5))
                near += int(np.count_nonzero((lval > 0.5) & ~mask.astype(bool)))
                for f in range(block.shape[0]):
                    wd.append(delta[f])
                    wm.append(mask[f])
                    valid_fraction.append(float(mask[f].mean()))
                    hole_fraction.append(float(((lval[f] > 0.5) & ~(val[f] > 0.5)).mean()))
            wd.close()
            wm.close()
            gg.attrs.update({"valid_fraction": valid_fraction,
                             "camera_hole_fraction": hole_fraction,
                             "near_laser_fraction": near / max(laser, 1)})
            summary[name] = float(np.mean(valid_fraction)) if valid_fraction else 0.0
    return summary
