"""Which reduced precision a forward pass runs in, by what the device does fast.

On a CPU without native bf16, oneDNN emulates it and a training step of the ``cpu`` model
ran 2.4x slower than in float32 (0.54 vs 1.30 steps/s at batch 4; ``benchmarks/train_step.py``).
On a CPU with it (AVX512-BF16, AMX) bf16 runs twice as fast, but it does not learn the
same: the ``cpu`` policy could not tell one scene's two instructions apart in 400 steps
under bf16 autocast and could in float32 (``tests/training/test_ground_instruction_pair.py``;
the instruction enters as small scales and shifts of large features, below bf16's 2^-8
resolution at first; docs/results.md). So ``"auto"`` is float32 on every CPU and bf16 (or
fp16) on GPUs; ``"bfloat16"`` asks for bf16 on a CPU too, for speed.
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
    return None
