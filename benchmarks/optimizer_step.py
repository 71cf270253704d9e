"""One optimiser step over the ``cpu`` policy's parameters: Adam's per-tensor loop (PyTorch's
CPU default), its foreach and its fused kernels, and AdamW's; prints one JSON object.

    python benchmarks/optimizer_step.py --threads 2

The trainer takes the fused kernel where it exists (``StageTrainer._fused``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from imanip.hardware import hardware
from imanip.models import PolicyConfig, VoxelPolicy

KERNELS = {"loop": {}, "foreach": {"foreach": True}, "fused": {"fused": True}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=20)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    params = list(VoxelPolicy(PolicyConfig.cpu(language_film=True)).parameters())
    for q in params:
        q.grad = torch.randn_like(q)
    out = {"hardware": hardware(), "tensors": len(params), "parameters": sum(q.numel() for q in params), "ms": {}}
    for optimizer in (torch.optim.Adam, torch.optim.AdamW):
        for name, kwargs in KERNELS.items():
            opt = optimizer(params, lr=1e-4, **kwargs)
            for _ in range(3):
                opt.step()
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                opt.step()
                times.append(time.perf_counter() - start)
            out["ms"][f"{optimizer.__name__}_{name}"] = round(statistics.median(times) * 1e3, 2)
    out["fused_over_loop"] = round(out["ms"]["Adam_loop"] / out["ms"]["Adam_fused"], 2)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
