"""Data-parallel training over ``torch.distributed``, as launched by ``torchrun``.

One process per rank (``torchrun --nproc-per-node N imanip run ...``; several machines
through torchrun's rendezvous flags). Every rank runs the same scenario loop: the policy
is wrapped in ``DistributedDataParallel`` for training (gradients averaged over ranks,
frozen parameters left out of the reduction because DDP only registers parameters that
require gradients), each rank draws its own share of the global batch, and rank 0 alone
records demos, evaluates, writes checkpoints and results, while the others wait and then
read what it wrote. Without ``WORLD_SIZE`` > 1 nothing here does anything, so the
one-process path is the plain one.

The backend is ``nccl`` where CUDA is present, else ``gloo``; ``IMANIP_DIST_BACKEND``
overrides it.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Any

import torch
import torch.distributed as dist


def active() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def rank() -> int:
    return dist.get_rank() if active() else 0


def world_size() -> int:
    return dist.get_world_size() if active() else 1


def is_main() -> bool:
    return rank() == 0


def default_backend() -> str:
    return os.environ.get("IMANIP_DIST_BACKEND") or ("nccl" if torch.cuda.is_available() else "gloo")


def init_from_env() -> bool:
    """Join the process group torchrun describes (``RANK``, ``WORLD_SIZE``, ``MASTER_ADDR``...).

    Returns whether this process is one of several ranks. Safe to call twice.
    """
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    if not dist.is_initialized():
        backend = default_backend()
        if backend == "nccl":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group(backend)
    return active()


def barrier() -> None:
    if active():
        dist.barrier()


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """``obj`` from rank ``src`` on every rank (pickled)."""
    if not active():
        return obj
    box = [obj if rank() == src else None]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def gather_objects(obj: Any) -> list:
    """Every rank's ``obj``, in rank order, on every rank."""
    if not active():
        return [obj]
    out = [None] * world_size()
    dist.all_gather_object(out, obj)
    return out


@contextmanager
def main_first():
    """Rank 0 runs the block first (recording demos, say); the others run it after, when
    its files exist."""
    if is_main():
        yield
        barrier()
    else:
        barrier()
        yield


def rank_seed(seed: int) -> int:
    """A per-rank seed; rank 0 keeps ``seed``, so one process draws what rank 0 would."""
    return int(seed) + 7919 * rank()
