"""A simulation worker runs on one core: one torch thread, one thread in every BLAS pool."""

import subprocess
import sys

import numpy  # noqa: F401 - loads the BLAS library whose pool is limited
from threadpoolctl import threadpool_info, threadpool_limits

from imanip.worker_threads import blas_threads


def _blas_threads() -> dict[str, int]:
    """Each BLAS pool's size, by its library's file."""
    return {pool["filepath"]: pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"}


def test_blas_threads_limits_every_pool_inside_the_block_and_restores_them():
    with threadpool_limits(limits=2, user_api="blas"):  # a pool of two, even on a one-core runner
        before = _blas_threads()
        # (a library built for one thread stays at one: what matters is a pool of two to limit)
        assert 2 in before.values()
        with blas_threads(1):
            import mplib  # noqa: F401 - the planner, and the scipy it brings, inside the block
            inside = _blas_threads()
        after = _blas_threads()
    assert set(inside.values()) == {1} and set(before) <= set(inside)
    assert set(after) == set(inside), "a pool loaded inside the block stays known"
    assert {k: after[k] for k in before} == before, "every pool that was there has its own size back"


def test_single_threaded_runs_torch_and_blas_on_one_thread_and_restores_both():
    import torch

    from imanip.worker_threads import single_threaded

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with threadpool_limits(limits=2, user_api="blas"):
            before = _blas_threads()
            assert 2 in before.values()
            with single_threaded():
                assert torch.get_num_threads() == 1 and set(_blas_threads().values()) == {1}
            assert torch.get_num_threads() == 2 and {k: v for k, v in _blas_threads().items() if k in before} == before
    finally:
        torch.set_num_threads(threads)


def test_one_core_leaves_a_worker_process_one_torch_thread_and_one_per_blas_pool():
    # the planner imported after one_core(), as a worker builds it on its first episode
    code = ("import numpy, torch\nfrom threadpoolctl import threadpool_info\nfrom imanip.worker_threads import one_core\n"
            "one_core()\nimport mplib\n"
            "blas = [p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas']\n"
            "print(torch.get_num_threads(), len(blas), sorted(set(blas)))")
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout.split()
    assert out[0] == "1" and int(out[1]) >= 1 and out[2:] == ["[1]"]
