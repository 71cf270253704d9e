"""How many cores one evaluation process uses: the same closed-loop episodes with the BLAS
pools as they come (one thread per core) and limited to one thread, their wall time and
the process's CPU time; prints one JSON object.

    python benchmarks/worker_cpu.py docs/results/policies/base5.pt --skill open_drawer --episodes 6

One torch thread, as a worker runs. A first episode, not timed, pays the renderer's first
picture. The pools are numpy's and scipy's OpenBLAS (``imanip.worker_threads``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--skill", default="open_drawer")
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--max-keyframes", type=int, default=25)
    args = p.parse_args(argv)

    import torch
    from threadpoolctl import threadpool_info

    torch.set_num_threads(1)
    from imanip.evaluation.rollout import EVAL_SEED_BASE, _episode_env, _episode_row
    from imanip.hardware import hardware
    from imanip.training.checkpoint import load_policy
    from imanip.worker_threads import blas_threads

    module, _ = load_policy(args.checkpoint)
    module.eval()
    env = _episode_env(args.skill, args.max_keyframes)
    out = {"hardware": hardware(), "skill": args.skill, "episodes": args.episodes, "runs": {}}
    try:
        _episode_row(module, env, args.skill, 0, EVAL_SEED_BASE, max_keyframes=args.max_keyframes)
        out["blas_pools"] = [(pool["filepath"].rsplit("/", 1)[-1], pool["num_threads"])
                             for pool in threadpool_info() if pool["user_api"] == "blas"]
        for name, limit in (("blas_default", None), ("blas_one_thread", 1)):
            wall0, cpu0 = time.perf_counter(), time.process_time()
            with blas_threads(limit) if limit else contextlib.nullcontext():
                rows = [_episode_row(module, env, args.skill, i, EVAL_SEED_BASE, max_keyframes=args.max_keyframes)
                        for i in range(1, args.episodes + 1)]
            wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
            out["runs"][name] = {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2), "cores_used": round(cpu / wall, 2),
                                 "outcomes": [bool(r[1]) for r in rows], "keyframes": [int(r[2]) for r in rows]}
    finally:
        env.close()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
