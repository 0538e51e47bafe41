"""A throw-away copy of this project (tracked + non-ignored files) with shrunken params.

End-to-end tests run the real ``dvc.yaml`` on it, the way a user would, on a tiny configuration
composed from the real ``params.yaml`` (lightning-hydra-template style: shrink, don't fork).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Mapping, Sequence

from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent

# The whole pipeline on a tiny configuration: two sequences (so two folds) of 4 frames of
# 310x94 (quarter-size KITTI), sparse lidar, a tiny network, one epoch per phase.
TINY: dict[str, object] = {
    "data.sequences": ["00", "06", "real"],   # real: the real drive of realism.sequence
    "folds": ["06", "00"],
    "synth.frames": 4,
    "synth.image_width": 310,
    "synth.image_height": 94,
    "synth.focal": 179.714,
    "synth.cx": 151.798,
    "synth.cy": 46.304,
    "synth.lidar.azimuth_steps": 512,
    "stereo.num_disparities": 48,
    "fusion.laser_pixel_deg_x": 0.7,
    "render.scales": [0.5, 1.0],
    "evaluate.scales": [0.5, 1.0],
    "train.scale": 0.5,
    "train.epochs": 1,
    "train.epochs_low": 1,
    "train.batch_size": 4,
    "train.crop_height": 32,
    "train.crop_width": 64,
    "model.width": 0.125,
    "evaluate.finetune_epochs": 1,
    "render.workers": 1,
    "realism.last": 1,   # 2 of the 3 real frames in tests/data/kitti_raw
}


def env() -> dict[str, str]:
    """The caller's environment with the venv first on PATH (stages run ``python -m ...``)."""
    e = dict(os.environ, CI="1")
    e["PATH"] = f"{VENV_BIN}{os.pathsep}{e.get('PATH', '')}"
    return e


def run(cmd: Sequence[str], cwd: Path, check: bool = True, timeout: float = 1200,
        env_extra: Mapping[str, str] | None = None) -> subprocess.CompletedProcess:
    res = subprocess.run(list(cmd), cwd=cwd, env={**env(), **(env_extra or {})}, capture_output=True,
                         text=True, timeout=timeout)
    if check and res.returncode:
        raise AssertionError(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}")
    return res


def set_params(project: Path, values: Mapping[str, object]) -> None:
    cfg = OmegaConf.load(project / "params.yaml")
    for key, value in values.items():
        OmegaConf.update(cfg, key, value, merge=False, force_add=False)
    OmegaConf.save(cfg, project / "params.yaml")


def make_copy(dest: Path, values: Mapping[str, object] = TINY) -> Path:
    """Copy the project's files to ``dest``, shrink params, and make it a git + DVC repo."""
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                           cwd=ROOT, capture_output=True, text=True, check=True).stdout.split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file() and not rel.startswith("data/"):
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    (dest / "data").mkdir(exist_ok=True)
    set_params(dest, values)
    for cmd in (["git", "init", "-q"], ["git", "config", "user.email", "ci@localhost"],
                ["git", "config", "user.name", "ci"], ["git", "add", "-A"],
                ["git", "commit", "-qm", "copy"]):
        run(cmd, dest)
    return dest


def json_floats(d: object) -> list[float]:
    """Every float in a parsed JSON document (nested dicts and lists), depth first."""
    if isinstance(d, dict):
        return [x for v in d.values() for x in json_floats(v)]
    if isinstance(d, list):
        return [x for v in d for x in json_floats(v)]
    return [d] if isinstance(d, float) else []
