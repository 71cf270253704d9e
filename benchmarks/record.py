"""Demonstration recording speed: demos per minute per skill, RGB-D rendered at stored frames only.

    python benchmarks/record.py [--skills a,b] [--episodes 5]

Prints one JSON object per skill.
"""

from __future__ import annotations

import argparse
import json
import time


def main():
    import imanip_envs
    from imanip.data.recording import record_skill

    parser = argparse.ArgumentParser()
    parser.add_argument("--skills", default=",".join(sorted(imanip_envs.SKILLS)))
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--augment-every", type=int, default=10)
    args = parser.parse_args()
    for skill in args.skills.split(","):
        t = time.perf_counter()
        samples, meta, stats = record_skill(skill.strip(), args.episodes, augment_every=args.augment_every)
        dt = time.perf_counter() - t
        print(json.dumps(dict(
            skill=skill, demos=stats.succeeded, attempted=stats.attempted, seconds=round(dt, 2),
            demos_per_minute=round(60 * stats.succeeded / dt, 1), seconds_per_demo=round(dt / stats.succeeded, 2),
            samples_per_demo=round(len(samples) / stats.succeeded, 1), keyframes_mean=stats.summary()["keyframes_mean"],
        )), flush=True)


if __name__ == "__main__":
    main()
