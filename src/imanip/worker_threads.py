"""One core per simulation worker: torch's intra-op threads and the BLAS pools of numpy and scipy.

Every closed-loop episode runs at one torch thread and one BLAS thread, in a worker process
(:func:`one_core`) and in the evaluating process alike (:func:`single_threaded`), so that
where an episode runs never changes its arithmetic.

An evaluation or recording worker is one of the machine's cores. Torch is told so with
``torch.set_num_threads``, but numpy's OpenBLAS keeps its own pool, one thread per core
(and scipy, which the motion planner's time parametrisation loads, a second one), which
the planner's and the simulator's small matrix calls wake at every control step: one
evaluation process used 1.95 cores for its episodes, 1.04 with one BLAS thread, for 8 %
more wall time (``benchmarks/worker_cpu.py``). Beside a second worker, those spare
threads take their core from it.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import torch
from threadpoolctl import threadpool_limits


def _load_blas_libraries() -> None:
    # threadpoolctl limits the pools of libraries already loaded: load scipy's now, which
    # mplib's path parametrisation (toppra) would otherwise bring in unlimited later.
    try:
        import scipy.linalg  # noqa: F401
    except ImportError:
        pass


def one_core() -> None:
    """For a worker process: one torch thread and one thread in every BLAS pool from now on."""
    # a BLAS library loaded later still (not scipy's) reads these when it starts
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    _load_blas_libraries()
    threadpool_limits(limits=1, user_api="blas")


@contextmanager
def blas_threads(limit: int = 1):
    """Numpy's and scipy's BLAS pools at ``limit`` threads inside the block, as they were after it."""
    _load_blas_libraries()
    with threadpool_limits(limits=limit, user_api="blas"):
        yield


@contextmanager
def single_threaded():
    """One torch thread and one BLAS thread inside the block, as in a worker process; the
    counts as they were after it. An in-process evaluation runs its episodes like this, so
    that its forward passes round as a worker's do (a CPU forward pass's last bits depend on
    the thread count)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with blas_threads(1):
            yield
    finally:
        torch.set_num_threads(threads)
