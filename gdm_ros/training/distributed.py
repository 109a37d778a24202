"""Training on several GPUs: launched by ``torchrun`` (``WORLD_SIZE`` > 1), one process per rank.

Each rank trains the same model wrapped in DistributedDataParallel, which all-reduces the gradients in
``backward``, on ``cuda:LOCAL_RANK`` over nccl (on CPU over gloo), and draws its own crops and noise (the random
streams are seeded with ``train.seed`` and the rank, :meth:`gdm_ros.training.state.RunState.start`); rank 0 logs
and saves. Without ``torchrun`` the world is one process and nothing here touches ``torch.distributed``.
"""
from __future__ import annotations

import os
from typing import NamedTuple

import torch


class Ranks(NamedTuple):
    """This process's place among the ``torchrun`` processes (1, 0, 0 without ``torchrun``)."""

    world: int
    rank: int
    local_rank: int


def ranks() -> Ranks:
    """Read ``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK`` from the environment ``torchrun`` sets."""
    world = int(os.environ.get('WORLD_SIZE', '1'))
    return Ranks(world, int(os.environ.get('RANK', '0')), int(os.environ.get('LOCAL_RANK', '0')))


def join(device: torch.device, local_rank: int) -> tuple[torch.device, bool]:
    """Join the torchrun process group: this rank's device, and whether this call created the group."""
    import torch.distributed as dist
    own_group = not dist.is_initialized()
    if own_group:
        dist.init_process_group(backend='nccl' if device.type == 'cuda' else 'gloo')
    if device.type == 'cuda':
        device = torch.device('cuda', local_rank)
        torch.cuda.set_device(device)
    return device, own_group


def wrap(model: torch.nn.Module, device: torch.device) -> torch.nn.Module:
    """``model`` in DistributedDataParallel on ``device`` (the process group must be joined)."""
    from torch.nn.parallel import DistributedDataParallel
    return DistributedDataParallel(model, device_ids=[device.index] if device.type == 'cuda' else None)


def leave(own_group: bool) -> None:
    """Wait for every rank, and leave the process group when :func:`join` created it."""
    import torch.distributed as dist
    dist.barrier()
    if own_group:
        dist.destroy_process_group()
