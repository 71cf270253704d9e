"""Data-parallel training on CPU: one process vs torchrun ranks at the same global batch.

    python benchmarks/ddp_cpu.py [--steps 30] [--batch 4] [--ranks 2]

Prints one JSON object: steps/s of one process (all cores to torch), of N gloo ranks
(cores split between them), and their ratio. On a machine with few cores expect no gain:
the ranks share the same cores that one process already uses; the path exists for
machines with many cores or GPUs, where each rank brings its own.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import torch


def train(steps: int, batch: int) -> float:
    from train_step import synthetic_batch

    from imanip import distributed
    from imanip.objectives import KeyframeActionLoss
    from imanip.models.factory import make_policy

    distributed.init_from_env()
    module = make_policy("cpu", seed=0)
    cfg = module.policy.config
    local = batch // distributed.world_size()
    data = synthetic_batch(cfg, local, seed=distributed.rank())
    runner = module.policy
    if distributed.active():
        from torch.nn.parallel import DistributedDataParallel

        runner = DistributedDataParallel(module.policy)
    loss = KeyframeActionLoss(module)
    opt = torch.optim.Adam(module.parameters(), lr=3e-4)
    with module.running_through(runner if distributed.active() else None):
        for i in range(steps + 3):
            if i == 3:  # warm-up steps are not timed
                distributed.barrier()
                t0 = time.perf_counter()
            out = loss(data.clone())
            total = sum(v for k, v in out.items() if k.startswith("loss_"))
            opt.zero_grad()
            total.backward()
            opt.step()
    distributed.barrier()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--child", action="store_true")
    args = p.parse_args()
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    if args.child:
        rate = train(args.steps, args.batch)
        if int(os.environ.get("RANK", "0")) == 0:
            print(json.dumps({"rate": rate}))
        return
    cores = os.cpu_count() or 1
    single = train(args.steps, args.batch)
    env = dict(os.environ, OMP_NUM_THREADS=str(max(1, cores // args.ranks)))
    out = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={args.ranks}",
         os.path.abspath(__file__), "--child", "--steps", str(args.steps), "--batch", str(args.batch)],
        capture_output=True, text=True, env=env, check=True,
    )
    ddp = json.loads(out.stdout.strip().splitlines()[-1])["rate"]
    print(json.dumps({
        "cores": cores, "global_batch": args.batch, "ranks": args.ranks,
        "steps_per_s_one_process": round(single, 2), "steps_per_s_ddp": round(ddp, 2),
        "ddp_over_one_process": round(ddp / single, 2),
    }))


if __name__ == "__main__":
    main()
