"""Data-parallel training under ``torchrun``: the process group from the environment (``nccl``
on CUDA, ``gloo`` on CPU), and the few collective operations the loop needs (BN buffers from
rank 0, mean of a scalar, an object from rank 0). Without ``WORLD_SIZE > 1`` every function is
a no-op on one process."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    created: bool = False

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_dist(device: torch.device) -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    created = False
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
        created = True
    return Dist(dist.get_rank(), dist.get_world_size(), created)


def broadcast_buffers(model: torch.nn.Module, d: Dist) -> None:
    if d.world > 1:
        for b in model.buffers():
            dist.broadcast(b, src=0)


def reduce_mean(value: float, d: Dist, device: torch.device) -> float:
    if d.world == 1:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return float(t.item()) / d.world


def broadcast_object(obj: Any, d: Dist) -> Any:
    box = [obj if d.main else None]
    dist.broadcast_object_list(box, src=0)
    return box[0]
