"""Resumable training: atomic checkpoints, RNG state, and the fingerprint that decides whether
a checkpoint belongs to this run (config, features, schedule, the stores' metadata, the init
model, the code and the world size). A checkpoint whose fingerprint differs is never resumed."""

from __future__ import annotations

import hashlib
import json
import logging
import random
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from meshedup.core import store
from meshedup.core.config import Params, to_dict
from meshedup.learn.model import FCRN
from meshedup.learn.prior import Prior

log = logging.getLogger("meshedup.learn.train")

CHECKPOINT_NAME = "last.pt"


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state(legacy=False)
    state = {"torch": torch.get_rng_state(), "python": list(random.getstate()[1]),
             "python_version": random.getstate()[0], "python_gauss": random.getstate()[2],
             "numpy": {"key": torch.from_numpy(np_state["state"]["key"].astype(np.int64)),
                       "pos": int(np_state["state"]["pos"]),
                       "has_gauss": int(np_state["has_gauss"]), "gauss": float(np_state["gauss"])}}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate((state["python_version"], tuple(state["python"]), state["python_gauss"]))
    n = state["numpy"]
    np.random.set_state({"bit_generator": "MT19937",
                         "state": {"key": n["key"].numpy().astype(np.uint32), "pos": n["pos"]},
                         "has_gauss": n["has_gauss"], "gauss": n["gauss"]})
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def tree_sha(root: Path, pattern: str, prefix: str = "") -> str:
    """sha256 of ``prefix`` and every file under ``root`` matching ``pattern`` (relative paths
    and contents, in sorted order)."""
    root = Path(root)
    h = hashlib.sha256(prefix.encode())
    for f in sorted(root.rglob(pattern)):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def store_identity(path: Path) -> str:
    """sha256 of a store's metadata documents (attributes carry the inputs' hashes)."""
    return tree_sha(path, "zarr.json")


def code_identity() -> str:
    """sha256 of this package's Python sources and the numeric libraries' versions: what a
    resumed run must share with the run that wrote the checkpoint besides config and data."""
    import meshedup

    return tree_sha(Path(meshedup.__file__).resolve().parent, "*.py",
                     f"torch {torch.__version__} numpy {np.__version__}")


def file_sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save_atomic(obj: Any, path: Path) -> None:
    with store.atomic_file(path) as tmp:
        torch.save(obj, tmp)


def run_fingerprint(params: Params, features: Sequence[str], schedule: tuple[int, int, float],
                    feature_stores: Sequence[Path], gt_stores: Sequence[Path],
                    init_from: Path | None, world: int) -> str:
    """sha256 of what decides a run's result: a checkpoint resumes only a run with the same one."""
    pdict = to_dict(params)
    return hashlib.sha256(json.dumps({
        "model": pdict["model"], "A": params.data.A,
        "references": pdict["references"] if Prior.from_params(params) is not None else None,
        # settings that do not change the result may differ between a run and its resume
        "train": {k: v for k, v in pdict["train"].items() if k not in ("cache_mb", "num_workers", "infer_batch")},
        "features": list(features), "epochs": list(schedule),
        "stores": [[str(f), store_identity(f), str(g), store_identity(g)]
                   for f, g in zip(feature_stores, gt_stores)],
        "init_from": file_sha(Path(init_from)) if init_from else None,
        "code": code_identity(), "world": world}, sort_keys=True).encode()).hexdigest()


def resume(ckpt_path: Path, fingerprint: str, model: FCRN, optim: torch.optim.Optimizer,
           sched: Any, announce: bool = True) -> tuple[int, list[dict[str, float]]]:
    """Load ``ckpt_path`` into model, optimiser, scheduler and the RNGs when it belongs to this
    run (same fingerprint); returns (completed epochs, history), ``(0, [])`` otherwise."""
    if not ckpt_path.is_file():
        return 0, []
    ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    if ck.get("fingerprint") != fingerprint:
        if announce:
            log.info("ignoring %s: it belongs to a different run (config or data changed)", ckpt_path)
        return 0, []
    model.load_state_dict(ck["model"])
    optim.load_state_dict(ck["optimizer"])
    sched.load_state_dict(ck["scheduler"])
    set_rng_state(ck["rng"])
    log.info("resumed from %s after epoch %d", ckpt_path, int(ck["epoch"]))
    return int(ck["epoch"]), list(ck["history"])
