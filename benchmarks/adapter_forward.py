"""What per-skill adapters cost an action prediction (batch 1, as in an episode); prints one JSON line.

    python benchmarks/adapter_forward.py --rank 4 --targets encoder+decoder

Three sides in alternating windows of one run, so that the machine's load hits all of them:
the policy without adapters, the same weights with a rank-``rank`` adapter routed to the
episode's skill (``adapted``), and with the episode routed to an old skill, whose rows read
no adapter (``old_skill``). Reports each side's median and best window in milliseconds and
the ratios to the plain policy.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_step import synthetic_batch  # noqa: E402

from imanip.models import PolicyConfig, VoxelPolicy, VoxelPolicyModule  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="cpu", choices=("cpu", "paper"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rank", type=int, default=4)
    p.add_argument("--targets", default="encoder+decoder")
    p.add_argument("--repeats", type=int, default=10, help="forward passes per window")
    p.add_argument("--windows", type=int, default=3, help="windows per side")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    from imanip.hardware import hardware

    cfg = getattr(PolicyConfig, args.config)(autocast=None)
    torch.manual_seed(0)
    plain = VoxelPolicyModule(VoxelPolicy(cfg)).eval()
    adapted = copy.deepcopy(plain)
    batch = synthetic_batch(cfg, 1)
    text = batch["instruction"] if isinstance(batch["instruction"], str) else list(batch["instruction"])[0]
    new = adapted.policy.add_adapters({"new_skill": [str(text)]}, rank=args.rank, targets=args.targets.split("+"))
    with torch.no_grad():
        for p_ in new:
            p_.normal_(0.0, 0.02)  # a trained adapter: no shortcut through zeros
    old = batch.clone()
    old["instruction"] = "an instruction of an old skill"
    sides = {"plain": (plain, batch), "adapted": (adapted, batch), "old_skill": (adapted, old)}
    times: dict = {name: [] for name in sides}
    with torch.no_grad():
        for _ in range(args.windows):
            for name, (module, td) in sides.items():
                module(td.clone())  # warm-up
                t0 = time.perf_counter()
                for _ in range(args.repeats):
                    module(td.clone())
                times[name].append((time.perf_counter() - t0) / args.repeats * 1000)
    med = {name: statistics.median(t) for name, t in times.items()}
    base = sum(p_.numel() for p_ in plain.parameters())
    print(json.dumps({
        "command": "python benchmarks/adapter_forward.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "hardware": hardware(), "config": args.config, "threads": args.threads, "rank": args.rank,
        "targets": args.targets, "adapter_parameters": sum(p_.numel() for p_ in new), "base_parameters": base,
        "forward_ms": {name: {"median": round(med[name], 2), "best": round(min(t), 2)} for name, t in times.items()},
        "ratio_adapted": round(med["adapted"] / med["plain"], 3),
        "ratio_old_skill": round(med["old_skill"] / med["plain"], 3),
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
