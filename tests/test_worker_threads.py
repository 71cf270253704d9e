"""A simulation worker runs on one core: one torch thread, one BLAS thread."""

import subprocess
import sys

import numpy  # noqa: F401 - loads the BLAS library whose pool is limited
from threadpoolctl import threadpool_info

from imanip.worker_threads import blas_threads


def _blas_threads() -> list[int]:
    return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]


def test_blas_threads_limits_the_pool_inside_the_block_and_restores_it():
    before = _blas_threads()
    assert before, "numpy's BLAS pool is not visible to threadpoolctl"
    with blas_threads(1):
        assert _blas_threads() == [1] * len(before)
    assert _blas_threads() == before


def test_one_core_leaves_a_worker_process_one_torch_and_one_blas_thread():
    code = ("import numpy, torch\nfrom threadpoolctl import threadpool_info\nfrom imanip.worker_threads import one_core\n"
            "one_core()\nblas = {p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas'}\n"
            "print(torch.get_num_threads(), sorted(blas))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1", "[1]"]
