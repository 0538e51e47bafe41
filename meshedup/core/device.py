"""Which torch device a stage runs on: ``train.device`` (``auto``, ``cpu`` or ``cuda``) and, on
CPU, ``train.threads`` intra-op threads. One place for training, evaluation and fine-tuning."""

from __future__ import annotations

import os

import torch

from meshedup.core.config import ConfigError


def select_device(name: str, threads: int) -> torch.device:
    """``auto`` is CUDA when available, else CPU. Under ``torchrun`` the CUDA device is
    ``LOCAL_RANK``'s. On CPU, sets torch's intra-op threads to ``threads`` (at least 1).

    Raises:
        ConfigError: an unknown name, or ``cuda`` on a machine without a CUDA device.
    """
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name not in ("cpu", "cuda"):
        raise ConfigError(f"train.device must be auto, cpu or cuda, got '{name}'")
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("train.device=cuda but no CUDA device is available")
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    torch.set_num_threads(max(1, int(threads)))
    return torch.device("cpu")
