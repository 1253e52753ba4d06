"""torch.distributed plumbing: start the process group under torchrun, agree on flags."""

from __future__ import annotations

import os

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel


def setup(device_type: str) -> tuple[int, int, int]:
    """(rank, world_size, local_rank); starts the process group when torchrun asked for one.

    The group is started when ``WORLD_SIZE`` > 1 is in the environment (torchrun sets it)
    and none exists yet, with nccl on CUDA and gloo on CPU. A group started by the caller
    (e.g. ``torch.multiprocessing.spawn`` + ``init_process_group``) is used as it is.
    """
    if dist.is_available() and dist.is_initialized():
        local = int(os.environ.get("LOCAL_RANK", dist.get_rank()))
        return dist.get_rank(), dist.get_world_size(), local
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1:
        if not dist.is_available():
            raise RuntimeError("WORLD_SIZE > 1 but torch.distributed is not available in this torch build")
        local = int(os.environ.get("LOCAL_RANK", "0"))
        if device_type == "cuda":
            torch.cuda.set_device(local)
        dist.init_process_group(backend="nccl" if device_type == "cuda" else "gloo")
        return dist.get_rank(), dist.get_world_size(), local
    return 0, 1, 0


def any_flags(flags: list[bool], world_size: int, device: torch.device) -> list[bool]:
    """Element-wise OR of boolean flags over all ranks (one small all-reduce)."""
    if world_size == 1:
        return flags
    t = torch.tensor([float(f) for f in flags], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return [bool(v) for v in t.tolist()]


def rank_device(asked: torch.device, world_size: int, local_rank: int) -> torch.device:
    """The device this rank trains on: under torchrun each rank owns the GPU of its local
    rank; alone, ``cuda:N`` is GPU N and ``cuda`` the current one.

    Example:
        >>> rank_device(torch.device("cpu"), 1, 0)
        device(type='cpu')
    """
    if asked.type != "cuda":
        return asked
    index = local_rank if world_size > 1 or asked.index is None else asked.index
    return torch.device("cuda", index)


def wrap(model: torch.nn.Module, device: torch.device, world_size: int, local_rank: int) -> torch.nn.Module:
    """``model`` (already on ``device``) in DistributedDataParallel when several ranks train it, else itself."""
    if world_size == 1:
        return model
    return DistributedDataParallel(model, device_ids=[local_rank] if device.type == "cuda" else None)
