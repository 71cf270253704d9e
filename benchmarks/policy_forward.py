"""One action prediction of the voxel policy (batch 1, as in an episode); prints one JSON line.

    python benchmarks/policy_forward.py                 # cpu size, one thread (an evaluation worker)
    python benchmarks/policy_forward.py --threads 2 --repeats 30

Times the forward pass (voxelise a 128x128 camera's cloud, encode, decode) with the 3D
convolutions on oneDNN (:class:`imanip.models.conv.Conv3d`, the default) and on
PyTorch's own pick (its native kernel for one sample with few channels), in alternating
windows of one run so that a change in the machine's load hits both; reports each
side's median and best window in milliseconds, their ratio, and the largest difference
between the two sides' outputs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_step import synthetic_batch  # noqa: E402

import imanip.models.conv as conv  # noqa: E402
from imanip.models import PolicyConfig, VoxelPolicy, VoxelPolicyModule  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="cpu", choices=("cpu", "paper"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=10, help="forward passes per window")
    p.add_argument("--windows", type=int, default=3, help="windows per side")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = getattr(PolicyConfig, args.config)(autocast=None)
    module = VoxelPolicyModule(VoxelPolicy(cfg)).eval()
    batch = synthetic_batch(cfg, 1)
    onednn = conv._onednn_ready
    sides = {"onednn": onednn, "native": lambda x: False}
    times: dict = {name: [] for name in sides}
    outputs = {}
    load_start = os.getloadavg()[0]
    with torch.no_grad():
        for _ in range(args.windows):
            for name, rule in sides.items():
                conv._onednn_ready = rule
                try:
                    outputs[name] = module(batch.clone())  # warm-up, and the output compared
                    t0 = time.perf_counter()
                    for _ in range(args.repeats):
                        module(batch.clone())
                    times[name].append((time.perf_counter() - t0) / args.repeats * 1000)
                finally:
                    conv._onednn_ready = onednn
    diff = max(float((outputs["onednn"].get(k) - outputs["native"].get(k)).abs().max())
               for k in (("q", "trans"), ("q", "rot"), ("q", "grip"), ("q", "collision")))
    med = {name: statistics.median(t) for name, t in times.items()}
    print(json.dumps({
        "config": args.config, "threads": args.threads, "torch": torch.__version__,
        "forward_ms": {name: {"median": round(med[name], 1), "best": round(min(t), 1)} for name, t in times.items()},
        "speedup": round(med["native"] / med["onednn"], 2), "max_abs_output_diff": diff,
        "load_avg_1m": [load_start, os.getloadavg()[0]],
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
