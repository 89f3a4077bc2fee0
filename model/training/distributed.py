"""Data-parallel training under torchrun: process group, the per-rank sampler, agreement on stopping.

`starnet fit` needs no flag for it: launched by torchrun (WORLD_SIZE > 1 in the environment) it
joins the process group (gloo on CPU, nccl on CUDA, one GPU per local rank), wraps the model in
DistributedDataParallel, gives every rank a disjoint shard of each epoch's permutation, and lets
only rank 0 write the run folder.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.utils.data import BatchSampler, Dataset, DistributedSampler


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    device: str = "cpu"

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1


def join(device: str) -> World:
    """The process group of a torchrun launch (or a world of one)."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return World(device=device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    if device.startswith("cuda"):
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = f"cuda:{local}"
    return World(dist.get_rank(), dist.get_world_size(), device)


def leave(world: World) -> None:
    if world.distributed and dist.is_initialized():
        dist.destroy_process_group()


def epoch_batches(ds: Dataset, batch_size: int, seed: int, epoch: int, world: World) -> BatchSampler:
    """This rank's batches of an epoch: a seeded permutation (DistributedSampler with set_epoch)
    cut into world.size disjoint shards of equal length."""
    sampler = DistributedSampler(ds, num_replicas=world.size, rank=world.rank, shuffle=True, seed=seed,
                                 drop_last=True)
    sampler.set_epoch(epoch)
    return BatchSampler(sampler, batch_size, drop_last=True)


def any_rank(flag: bool, world: World) -> bool:
    """True on every rank when it is True on one (e.g. a time budget ran out): ranks stop together."""
    if not world.distributed:
        return flag
    t = torch.tensor([int(flag)], device=world.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def barrier(world: World) -> None:
    if world.distributed:
        dist.barrier()
