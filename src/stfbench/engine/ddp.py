"""Data-parallel training across processes: ``torchrun --nproc-per-node N -m stfbench run ...``.

Each rank takes its share of every global batch, the very scans a single process would train on at
those positions (every rank draws the whole batch's augmentations and keeps its own, so no rank repeats
another's draws); the step's torch seed and the method's generator are the rank's own. After the
backward pass the gradients of the backbone and of the method's modules are averaged with one
all-reduce each (gloo on CPU, nccl on GPUs) - what ``DistributedDataParallel`` does, done by hand
because methods call the backbone several times per step (DDP's reducer expects one forward per
backward). Evaluation shards the target scans and merges the per-scan confusion matrices; rank 0
writes the record.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def shard(self, items: list) -> list:
        return items[self.rank :: self.size]

    def average_gradients(self, params) -> None:
        if self.size == 1:
            return
        for p in params:
            if p.grad is not None:
                dist.all_reduce(p.grad)
                p.grad /= self.size

    def any(self, flag: bool) -> bool:
        """Whether ``flag`` is true on any rank (so that all ranks take the same branch)."""
        return flag if self.size == 1 else any(self.gather(bool(flag)))  # object collective: gloo and nccl

    def gather(self, obj: Any) -> list[Any]:
        if self.size == 1:
            return [obj]
        out: list[Any] = [None] * self.size
        dist.all_gather_object(out, obj)
        return out


SOLO = World()  #: the world of a single process


def init_world(device: str) -> World:
    """Join the process group torchrun set up (``WORLD_SIZE`` > 1), or a world of one."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size == 1:
        return SOLO
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    if device.startswith("cuda"):
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    return World(dist.get_rank(), dist.get_world_size())
