"""Does an evaluation repeat itself? One policy file on the same seeds with 1, 2 and 3 worker
processes and once more with the first setting again; per episode the outcome, keyframe count
and failure reason are compared against the first run. Prints (and with ``--out`` writes) one
JSON object, partial results after every run so that an interruption keeps what was measured.

    python benchmarks/eval_repeat.py docs/results/policies/base5.pt --episodes 25 \\
        --workers 1,2,3,1 --out docs/results/speed/eval_repeat_amd.json

Episodes whose planning the wall clock may have decided (``per_episode_clock_decided``,
imanip.envs.executor.CLOCK_SHARE) are counted beside the differences: where an episode differs
and none was flagged, something other than the clock is left to find.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

BASE5 = ("close_jar", "open_drawer", "sweep_to_dustpan", "meat_off_grill", "turn_tap")


def episodes_of(result: dict, skills) -> list[tuple]:
    """(skill, seed, success, keyframes, reason, clock-decided searches) per episode."""
    rows = []
    for s in skills:
        r = result[s]
        clock = r.get("per_episode_clock_decided", [0] * len(r["per_episode"]))
        rows += [(s, seed, ok, n, why, c) for seed, ok, n, why, c in
                 zip(r["per_episode_seed"], r["per_episode"], r["per_episode_keyframes"], r["per_episode_reason"], clock)]
    return rows


def compare(first: list[tuple], other: list[tuple]) -> dict:
    differ = [(a, b) for a, b in zip(first, other) if a[:5] != b[:5]]
    return dict(episodes=len(first), differ=len(differ),
                outcomes_differ=sum(a[2] != b[2] for a, b in differ),
                differ_without_clock_flag=sum(1 for a, b in differ if not (a[5] or b[5])),
                examples=[dict(skill=a[0], seed=a[1], first=list(a[2:]), this=list(b[2:])) for a, b in differ[:8]])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--skills", default=",".join(BASE5))
    p.add_argument("--episodes", type=int, default=25)
    p.add_argument("--workers", default="1,2,3,1", help="one evaluation per entry, compared with the first")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)

    from imanip.evaluation import evaluate_skills
    from imanip.hardware import hardware
    from imanip.training.checkpoint import load_policy

    skills = [s for s in args.skills.split(",") if s]
    plan = [int(w) for w in args.workers.split(",")]
    module, _ = load_policy(args.checkpoint)
    doc = dict(command="python benchmarks/eval_repeat.py " + " ".join(argv if argv is not None else __import__("sys").argv[1:]),
               hardware=hardware(), checkpoint=str(args.checkpoint), skills=skills, episodes=args.episodes, runs=[])
    first = None
    for workers in plan:
        t0 = time.perf_counter()
        result = evaluate_skills(module, skills, args.episodes, workers=workers)
        rows = episodes_of(result, skills)
        run = dict(workers=workers, wall_s=round(time.perf_counter() - t0, 1),
                   successes={s: result[s]["successes"] for s in skills},
                   clock_decided_episodes=sum(1 for r in rows if r[5]),
                   per_episode=[list(r) for r in rows])
        if first is None:
            first = rows
        else:
            run["against_first"] = compare(first, rows)
        doc["runs"].append(run)
        doc["all_identical"] = all(r.get("against_first", {}).get("differ", 0) == 0 for r in doc["runs"])
        if args.out:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
        summary = {k: v for k, v in run.items() if k != "per_episode"}
        print(json.dumps(summary), flush=True)
    print(json.dumps({k: v for k, v in doc.items() if k != "runs"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
