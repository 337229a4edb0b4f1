"""Training on several processes: ``torchrun``-compatible data parallelism.

``torchrun --nproc-per-node N $(which policy) train ...`` (or one ``torchrun`` per machine
with ``--nnodes``) sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and
``MASTER_PORT``; :func:`context_from_env` reads them and joins the process group (gloo on
CPU, NCCL on CUDA). Each global batch of ``--batch`` crops is split evenly over the
processes, gradients are averaged by :class:`torch.nn.parallel.DistributedDataParallel`,
and BatchNorm statistics are taken over the whole global batch
(:class:`policy.pointnet.model.GlobalBatchNorm1d`), so a step on N processes computes the
gradient one process computes on the same batch. Rank 0 alone writes the metrics, the
curve and the checkpoint.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from sim.errors import ConfigError


@dataclass(frozen=True)
class DistContext:
    """Where this process stands in a run (world 1: a plain single-process run)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def shard(self, items):
        """This process's share of a global batch (every ``world``-th item from ``rank``)."""
        return items[self.rank :: self.world]


def _env_int(name: str) -> int | None:
    v = os.environ.get(name)
    if v is None:
        return None
    try:
        return int(v)
    except ValueError:
        raise ConfigError(f"environment {name}={v!r}: not an integer (set by torchrun)") from None


def context_from_env(device_type: str) -> DistContext:
    """The run's context from torchrun's environment; joins the process group when
    ``WORLD_SIZE`` > 1 (gloo for ``cpu``, NCCL for ``cuda``)."""
    world = _env_int("WORLD_SIZE") or 1
    if world <= 1:
        return DistContext()
    rank, local = _env_int("RANK"), _env_int("LOCAL_RANK")
    if rank is None or not 0 <= rank < world:
        raise ConfigError(f"WORLD_SIZE={world} but RANK={rank}: start the processes with torchrun")
    for name in ("MASTER_ADDR", "MASTER_PORT"):
        if name not in os.environ:
            raise ConfigError(f"WORLD_SIZE={world} but no {name}: start the run with torchrun")
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device_type == "cuda" else "gloo")
    if device_type == "cuda":
        torch.cuda.set_device(local or 0)
    return DistContext(rank, world, local or 0)


def barrier(ctx: DistContext) -> None:
    if ctx.enabled:
        dist.barrier()


def broadcast_flag(ctx: DistContext, flag: bool) -> bool:
    """Rank 0's ``flag`` on every rank (an error found on rank 0 stops all of them)."""
    if not ctx.enabled:
        return flag
    t = torch.tensor([1 if flag else 0], dtype=torch.int64)
    dist.broadcast(t, 0)
    return bool(t.item())


def close(ctx: DistContext) -> None:
    if ctx.enabled and dist.is_initialized():
        dist.destroy_process_group()
