"""Synthetic street sequences in the KITTI odometry layout (stand-ins for KITTI 00, 05, 06).

Modules, one job each:

- :mod:`~meshedup.synth.textures`   procedural tileable texture images (rich and weak)
- :mod:`~meshedup.synth.primitives` boxes, quads, cylinders, blobs with normals and metric UVs
- :mod:`~meshedup.synth.trajectory` road centreline (straights and arcs), ego camera poses
- :mod:`~meshedup.synth.scene`      the street: road, curbs, sidewalks, facades, cars, fences,
  poles, trees, bushes, moving cars, lighting
- :mod:`~meshedup.synth.camera`     KITTI-like stereo calibration, pyrender rendering, noise
- :mod:`~meshedup.synth.lidar`      spinning-lidar ray-cast scans, the velodyne mount and Tr
- :mod:`~meshedup.synth.generate`   :func:`generate_sequence` writes one sequence

Everything comes from ``params.synth`` and the sequence's seed (``synth.seeds[seq]``, else
``synth.seed_base + int(seq)``; :func:`~meshedup.synth.generate.seed_of`).
"""

from meshedup.synth.generate import generate_sequence, plan_sequence

__all__ = ["generate_sequence", "plan_sequence"]
