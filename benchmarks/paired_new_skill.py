"""Methods compared on one-step runs' new skill, episode by episode, on both seed sets.

    python benchmarks/paired_new_skill.py --dir docs/results/continual/B5-1N1 --skill slide_block \\
        --methods adapters,imanip_heads,heads_contrast --seeds 0,1 --reference heads_contrast

Reads ``DIR/<method>_seed<k>.json`` (``benchmarks/continual.py --out`` or a run's
``results.json``: the evaluation seeds 100000+, from the stage's closed loop; for a run trained with ``--episodes 0``,
``DIR/<method>_seed<k>_evalseeds.json``, ``imanip eval --json`` on the same seeds) and ``DIR/<method>_seed<k>_seeds200000.json`` (``imanip
eval --seed-base 200000 --json``: the held-out seeds that settings are chosen on). Episode ``i``
of training seed ``k`` is paired across methods (same scene, same planner seed); the training
seeds' episodes are pooled. Prints, per seed set, each method's successes and its paired
difference to ``--reference`` (95 % interval, McNemar's exact p), and the offline match of the
new skill at the stage's end; ``--out`` writes the same as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from imanip.files import read_json
from imanip.report.paired import paired_difference

SETS = {"evaluation (100000+)": "", "held-out (200000+)": "_seeds200000"}


def episodes(path: Path, skill: str, stage: str = "1") -> list[bool]:
    doc = read_json(path, "results file")
    if "stages" in doc:  # a run's results (imanip run, benchmarks/continual.py --out)
        outcomes = doc["stages"][int(stage)].get("outcomes") or {}
        rec = {"per_episode": outcomes[skill]["success"]} if skill in outcomes else None
    elif "closed_loop_detail" in doc:  # benchmarks/continual.py's summary before it ran through imanip run
        detail = (doc.get("closed_loop_detail") or {}).get(stage, {}).get("detail", {})
        rec = detail.get(skill)
    else:  # imanip eval --json
        rec = doc.get(skill)
    if (not rec or "per_episode" not in rec) and path.with_name(path.stem + "_evalseeds.json").is_file():
        # a run trained with --episodes 0, evaluated afterwards (imanip eval, the same seeds)
        return episodes(path.with_name(path.stem + "_evalseeds.json"), skill, stage)
    if not rec or "per_episode" not in rec:
        raise SystemExit(f"{path}: no per-episode outcomes of {skill}")
    return [bool(x) for x in rec["per_episode"]]


def offline(path: Path, skill: str) -> dict:
    doc = read_json(path, "results file")
    ev = doc.get("evals") or (doc.get("probe") or {}).get("evals") or [{}]
    return {name: {k: ev[-1][name][skill][k] for k in ("trans", "rot", "all")}
            for name in ("train_keyframes", "heldout_keyframes") if skill in ev[-1].get(name, {})}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dir", required=True)
    p.add_argument("--skill", required=True)
    p.add_argument("--methods", required=True, help="comma-separated file stems (<method>_seed<k>.json)")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--reference", required=True)
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    root, methods = Path(args.dir), [m for m in args.methods.split(",") if m]
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    if args.reference not in methods:
        raise SystemExit(f"--reference {args.reference!r} is not one of --methods {methods}")
    out: dict = {"skill": args.skill, "seeds": seeds, "reference": args.reference, "sets": {}, "offline": {}}
    for label, suffix in SETS.items():
        runs = {m: sum((episodes(root / f"{m}_seed{k}{suffix}.json", args.skill) for k in seeds), []) for m in methods}
        ref = runs[args.reference]
        rows = {}
        print(f"\n{args.skill}, {label}, training seeds {seeds} pooled, paired against {args.reference}\n")
        print("| method | successes | rate | paired diff | 95 % interval | McNemar p |")
        print("|---|---|---|---|---|---|")
        for m, eps in runs.items():
            d = paired_difference(eps, ref)
            rows[m] = dict(successes=sum(eps), episodes=len(eps), **{k: d[k] for k in ("diff", "ci", "a_only", "b_only",
                                                                                     "mcnemar_p")})
            print(f"| {m} | {sum(eps)}/{len(eps)} | {sum(eps) / len(eps):.2f} | {d['diff']:+.2f} | "
                  f"[{d['ci'][0]:+.2f}, {d['ci'][1]:+.2f}] | {d['mcnemar_p']:.3f} |")
        out["sets"][label] = rows
    print(f"\noffline match of {args.skill} at the stage's end (trans / rot / all), per training seed\n")
    for m in methods:
        out["offline"][m] = {k: offline(root / f"{m}_seed{k}.json", args.skill) for k in seeds}
        cells = [f"seed {k}: " + ", ".join(f"{n.split('_')[0]} {v['trans']:.2f}/{v['rot']:.2f}/{v['all']:.2f}"
                                             for n, v in o.items()) for k, o in out["offline"][m].items()]
        print(f"- {m}: " + "; ".join(cells))
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
