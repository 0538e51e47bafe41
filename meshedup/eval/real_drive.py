"""A real KITTI raw drive through the pipeline's own stages, for the ``realism`` stage.

:func:`build_real` converts the drive (:mod:`meshedup.io.kitti_raw`) and runs stereo, fusion,
rendering at the models' training scale and ground truth on it with :func:`real_params` (the training
data's settings but the real drive's camera truncation); :func:`relocate_attributes` makes the
stores built in a temporary folder name the published one.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from meshedup.core.config import Params

REAL_SEQ = "real"
"""Sequence name of the real drive inside the realism stage (never a training sequence)."""


def real_params(params: Params, scale: float) -> Params:
    """The training data's params with the real drive's camera truncation, rendering only
    ``scale`` (the models' training scale, from their checkpoints) and no EXR files."""
    return dataclasses.replace(
        params,
        fusion=dataclasses.replace(params.fusion, camera_sdf_trunc=params.realism.camera_sdf_trunc),
        render=dataclasses.replace(params.render, scales=[float(scale)], write_exr=False))


def build_real(params: Params, out: Path, work: Path) -> tuple[Path, Path, int]:
    """Drive → stereo → fusion → features → ground truth; meshes and stores under ``out``,
    the odometry copy and the stereo store under ``work``. Returns the stores and the frames."""
    from meshedup.recon import fusion
    from meshedup.io import kitti_raw
    from meshedup.recon import stereo
    from meshedup.targets.groundtruth import build_groundtruth
    from meshedup.render.sequence import open_inputs, render_sequence

    r = params.realism
    drive = kitti_raw.read_drive(Path(r.drive), Path(r.calib_dir) if r.calib_dir else None, r.first, r.last)
    raw, depth = work / "raw", work / "stereo.zarr"
    kitti_raw.write_raw_dir(drive, raw, REAL_SEQ)
    stereo.run(raw, depth, params)
    fused, features, gt = out / "fused", out / "features.zarr", out / "gt.zarr"
    fused.mkdir(parents=True)
    fusion.run(raw, depth, fused, params)
    render_sequence(open_inputs(raw, fused), params, features, None)
    build_groundtruth(features, gt, params.data.A)
    return features, gt, len(drive)


def relocate_attributes(zarr_store: Path, old: str, new: str) -> None:
    """Replace the prefix ``old`` by ``new`` in every string attribute of a store's groups (the
    stages record their input paths; built in a temporary folder, the stores would name it, and
    the published bytes would differ from run to run)."""
    import zarr

    def fix(v: object) -> object:
        if isinstance(v, str):
            return v.replace(old, new)
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        if isinstance(v, list):
            return [fix(x) for x in v]
        return v

    root = zarr.open_group(str(zarr_store), mode="r+", zarr_format=3)
    for g in (root, *(g for _, g in root.groups())):
        attrs = dict(g.attrs)
        fixed = fix(attrs)
        if fixed != attrs:
            g.attrs.update(fixed)
