"""One core per simulation worker: torch's intra-op threads and numpy's BLAS pool.

An evaluation or recording worker is one of the machine's cores. Torch is told so with
``torch.set_num_threads``, but numpy's OpenBLAS keeps its own pool, one thread per core,
which the planner's and the simulator's small matrix calls wake at every control step:
measured on a 2-core AMD EPYC, one evaluation process used 1.94 cores for 7.2 s of
episodes, 1.04 with one BLAS thread, in the same wall time. Two workers' spare BLAS
threads then compete with the other worker for its core.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch
from threadpoolctl import threadpool_limits


def one_core() -> None:
    """For a worker process: one torch thread and one BLAS thread from now on."""
    torch.set_num_threads(1)
    threadpool_limits(limits=1, user_api="blas")


@contextmanager
def blas_threads(limit: int = 1):
    """Numpy's BLAS pools at ``limit`` threads inside the block, as they were after it."""
    with threadpool_limits(limits=limit, user_api="blas"):
        yield
