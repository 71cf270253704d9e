"""Where a training step of the real loop spends its time: imanip train's loop (through learning.py) under cProfile.

    python benchmarks/train_profile.py --profile-steps 40 -- \\
        --skills close_jar,open_drawer,sweep_to_dustpan,meat_off_grill,turn_tap --demos 20 \\
        --keyframe-share 0.5 --arrival-radius 0.03 --no-augment --set language_film=true

Everything after ``--`` goes to ``benchmarks/learning.py`` (its demos, sampler and model
options; ``--steps``, ``--eval-at`` and ``--episodes`` are set here). The first
``--warm-steps`` steps run unprofiled (allocator and oneDNN warm-up), the next
``--profile-steps`` under cProfile. Printed as one JSON object: seconds per step, and per
function that :meth:`~imanip.training.trainer.StageTrainer.train_step` calls (drawing the
batch, turning it into points, the losses' forward, backward, gradient clipping, the
optimiser) the seconds per step and the share, then the functions with the most time of their own.
cProfile adds a cost per Python call, so Python-heavy phases read a little high; the
step time is also measured without it over the warm-up steps.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: friendlier names of what train_step calls directly (the rest keep their function's name)
LABELS = {
    "sample": "draw the batch (sampler, storage)",
    "to_policy_batch": "depth -> point cloud, voxel targets",
    "_wrapped_call_impl": "losses' forward (voxelise, encode, decode, loss)",
    "backward": "backward",
    "clip_grad_norm_": "gradient clipping",
    "_no_grad_wrapper": "gradient clipping",
    "wrapper": "optimiser step",
    "_use_grad": "optimiser step",
    "zero_grad": "zero the gradients",
}


def phase_seconds(stats: pstats.Stats, steps: int) -> dict:
    """Seconds per step spent in each function ``train_step`` calls directly (cProfile's
    caller table: the time of those calls only, children included)."""
    step_keys = [k for k in stats.stats if k[2] == "train_step" and k[0].replace("\\", "/").endswith("trainer.py")]
    out: dict = {}
    for key, (_, _, _, _, callers) in stats.stats.items():
        for caller in step_keys:
            if caller in callers:
                label = LABELS.get(key[2], key[2])
                out[label] = out.get(label, 0.0) + callers[caller][3] / steps
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ours, rest = (argv[: argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--warm-steps", type=int, default=10)
    p.add_argument("--profile-steps", type=int, default=40)
    p.add_argument("--top", type=int, default=15, help="functions listed by their own time")
    p.add_argument("--out", default="", help="also write the JSON here")
    args = p.parse_args(ours)
    for flag in ("--steps", "--eval-at", "--episodes", "--checkpoint", "--save", "--out"):
        if flag in rest:
            raise SystemExit(f"train_profile.py: {flag} is set by this benchmark; leave it out after --")

    import learning
    from imanip.training.trainer import StageTrainer

    profiler = cProfile.Profile()
    seen = dict(calls=0, warm_s=0.0)
    original = StageTrainer.train_step

    def timed(self):
        seen["calls"] += 1
        if seen["calls"] <= args.warm_steps:
            t0 = time.perf_counter()
            out = original(self)
            if seen["calls"] > 2:  # the first steps allocate and pick kernels
                seen["warm_s"] += time.perf_counter() - t0
            return out
        profiler.enable()
        try:
            return original(self)
        finally:
            profiler.disable()

    StageTrainer.train_step = timed
    total = args.warm_steps + args.profile_steps
    t0 = time.perf_counter()
    try:
        learning.main(rest + ["--steps", str(total), "--eval-at", str(total), "--episodes", "0",
                              "--eval-samples", "1", "--warmup", "1", "--log-every", str(total)])
    finally:
        StageTrainer.train_step = original
    wall = time.perf_counter() - t0
    stats = pstats.Stats(profiler)
    step_s = sum(v[3] for k, v in stats.stats.items() if k[2] == "train_step" and k[0].endswith("trainer.py"))
    step_s /= max(args.profile_steps, 1)
    phases = phase_seconds(stats, args.profile_steps)
    own = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[: args.top]
    doc = dict(
        profiled_steps=args.profile_steps,
        seconds_per_step_unprofiled=round(seen["warm_s"] / max(args.warm_steps - 2, 1), 4),
        seconds_per_step_profiled=round(step_s, 4),
        phases={k: dict(seconds_per_step=round(v, 4), share=round(v / step_s, 3) if step_s else None)
                for k, v in phases.items() if v >= 1e-4},
        unaccounted_share=round(1 - sum(phases.values()) / step_s, 3) if step_s else None,
        top_own_time=[dict(function=f"{Path(k[0]).name}:{k[1]}:{k[2]}", seconds_per_step=round(v[2] / args.profile_steps, 4),
                           calls_per_step=round(v[1] / args.profile_steps, 1)) for k, v in own],
        wall_seconds=round(wall, 1),
        command="python benchmarks/train_profile.py " + " ".join(argv),
    )
    from imanip.hardware import hardware

    doc["hardware"] = hardware()
    line = json.dumps(doc)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
