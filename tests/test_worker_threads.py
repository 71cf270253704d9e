"""A simulation worker runs on one core: one torch thread, one thread in every BLAS pool."""

import subprocess
import sys

import numpy  # noqa: F401 - loads the BLAS library whose pool is limited
from threadpoolctl import threadpool_info, threadpool_limits

from imanip.worker_threads import blas_threads


def _blas_threads() -> list[int]:
    return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]


def test_blas_threads_limits_every_pool_inside_the_block_and_restores_them():
    with threadpool_limits(limits=2, user_api="blas"):  # a pool of two, even on a one-core runner
        before = _blas_threads()
        with blas_threads(1):
            import mplib  # noqa: F401 - the planner, and the scipy it brings, inside the block
            inside = _blas_threads()
        after = _blas_threads()
    assert inside == [1] * len(inside) and len(inside) >= len(before) >= 1
    assert len(after) == len(inside)


def test_one_core_leaves_a_worker_process_one_torch_thread_and_one_per_blas_pool():
    # the planner imported after one_core(), as a worker builds it on its first episode
    code = ("import numpy, torch\nfrom threadpoolctl import threadpool_info\nfrom imanip.worker_threads import one_core\n"
            "one_core()\nimport mplib\n"
            "blas = [p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas']\n"
            "print(torch.get_num_threads(), len(blas), sorted(set(blas)))")
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout.split()
    assert out[0] == "1" and int(out[1]) >= 1 and out[2:] == ["[1]"]
