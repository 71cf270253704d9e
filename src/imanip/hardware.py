"""The machine a result was measured on, as results files record it beside their timings.

Timings of this project are compared only within one machine kind (an Intel CPU with AMX and an
AMD one without AVX-512 differ by up to 2x on the same step), so every results file names the
CPU model, the core count, the instruction-set extensions that change torch's kernels, and
the torch build and thread count in use.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path


def hardware(cpuinfo: str | Path = "/proc/cpuinfo") -> dict:
    """``{cpu, cores, avx512, amx_bf16, torch, threads}`` of this process's machine."""
    model, flags = platform.processor() or "", set()
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and not flags:
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:  # not Linux: the model from platform, extensions unknown (reported as absent)
        pass
    import torch

    return dict(cpu=model, cores=os.cpu_count(), avx512="avx512f" in flags, amx_bf16="amx_bf16" in flags,
                torch=torch.__version__, threads=torch.get_num_threads())


__all__ = ["hardware"]
