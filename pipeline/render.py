"""Stage ``render@<seq>``:
``python -m pipeline.render <raw_dir> <fused_dir> <out.zarr> <exr_dir> [overrides]``.

Feature rasters of the camera and laser meshes along the cam2 trajectory (meshedup.render),
one group per scale; the store and the EXR folder are published atomically (the EXR folder is
created empty when ``render.write_exr`` is false, since DVC declares it).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshedup.core.config import Params
from meshedup.render.sequence import open_inputs, render_sequence
from meshedup.core.store import atomic_dir
from pipeline._stage import run_stage


def _paths(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("raw_dir", type=Path, help="output of the synthesize stage (data/raw/<seq>)")
    ap.add_argument("fused_dir", type=Path, help="output of the fuse stage (data/fused/<seq>)")
    ap.add_argument("out", type=Path, help="zarr store to write (data/features/<seq>.zarr)")
    ap.add_argument("exr_dir", type=Path, help="EXR folder to write (data/features/<seq>/exr)")


def main(args: argparse.Namespace, params: Params) -> str:
    inputs = open_inputs(args.raw_dir, args.fused_dir)
    with atomic_dir(args.out) as tmp_store, atomic_dir(args.exr_dir) as tmp_exr:
        s = render_sequence(inputs, params, tmp_store, tmp_exr if params.render.write_exr else None)
    fps = ", ".join(f"{k} {v:.1f} frames/s" for k, v in s["fps"].items())
    near = s["near_planes"]
    clip = "" if params.render.camera_near == "none" else \
        f"; camera mesh clipped nearer than {near['camera']:.2f} m ({params.render.camera_near})"
    return (f"{args.out}: {s['frames']} frames x {len(s['scales'])} scales, {s['backend']} "
            f"({s['gl_renderer']}): {fps}{clip}")


if __name__ == "__main__":
    run_stage("render", _paths, main)
