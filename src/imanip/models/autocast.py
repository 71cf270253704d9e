"""Which reduced precision a forward pass runs in, by what the device does fast.

bf16 autocast pays on CPUs with native bf16 (AVX512-BF16, AMX) and on recent GPUs; on a
CPU without it, oneDNN emulates bf16 and a training step of the ``cpu`` model ran 2.4x
slower than in float32 (0.54 vs 1.30 steps/s at batch 4 on an AVX512 Xeon without
AVX512-BF16; ``benchmarks/train_step.py``). ``"auto"`` picks per device.
"""

from __future__ import annotations

import functools
from typing import Optional

import torch

DTYPES = {"bfloat16": torch.bfloat16, "float16": torch.float16}


@functools.lru_cache(maxsize=None)
def cpu_has_native_bf16() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "")
    except OSError:
        return False
    return any(flag in flags.split() for flag in ("avx512_bf16", "amx_bf16"))


def autocast_dtype(name: Optional[str], device: torch.device) -> Optional[torch.dtype]:
    """The autocast dtype for config value ``name`` on ``device`` (None: full precision)."""
    if not name:
        return None
    if name != "auto":
        return DTYPES[name]
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    if device.type == "cpu" and cpu_has_native_bf16():
        return torch.bfloat16
    return None
