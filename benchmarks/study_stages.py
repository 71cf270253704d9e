"""A continual run's stages as one markdown table: the closed loop beside the probe.

    python benchmarks/study_stages.py docs/results/study/main/adapters_seed0 [RUN ...]

    python benchmarks/study_stages.py --costs docs/results/study/main/*_seed*

Reads each run folder's ``results.json`` (closed loop per stage, parameters, seconds) and its
probe (``probe.jsonl`` or results.json's ``probe``): per stage, the new skill's success, Old
and All after the stage, the new skill's keyframe match at the stage's end on its training
and held-out demos, and the largest change of an old skill's held-out match since it was
learned (the base's at step 0 of stage 1, a new skill's at its stage's end: 0 when the old
skills' outputs stayed exact).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from imanip.continual.probe import read_probe
from imanip.files import read_json
from imanip.report.study import base_forgetting, run_cpu_hours


def stage_rows(run: Path) -> list[dict]:
    doc = read_json(run / "results.json", "results file")
    probe = read_probe(run / "probe.jsonl") if (run / "probe.jsonl").is_file() else doc.get("probe") or {}
    evals = probe.get("evals", [])
    last = {}
    for e in evals:  # the stage's last probe point is its end
        if e["stage"] not in last or e["step"] > last[e["stage"]]["step"]:
            last[e["stage"]] = e
    first = min(evals, key=lambda e: (e["stage"], e["step"])) if evals else None
    metrics, rows = doc["metrics"], []
    for t, st in enumerate(doc["stages"]):
        row = dict(stage=t, new=st["new"], new_success=metrics["new"][t], old=metrics["old"][t], all=metrics["all"][t],
                   params=st["trainable_params"], seconds=st["seconds"])
        end = last.get(t)
        if end and t > 0:
            skill = st["new"][0]
            row["keyframes"] = tuple(end[name][skill]["all"] for name in ("train_keyframes", "heldout_keyframes")
                                     if skill in end.get(name, {}))
            moved = []
            for s in st["learned"]:
                if s in st["new"]:
                    continue
                # against the match the skill had when it was learned: the base, or its own stage's end
                learned_at = next(k for k, other in enumerate(doc["stages"]) if s in other["new"])
                ref = last.get(learned_at) if learned_at > 0 else last.get(0, first)
                if ref and s in ref.get("heldout_keyframes", {}) and s in end["heldout_keyframes"]:
                    moved.append(abs(end["heldout_keyframes"][s]["all"] - ref["heldout_keyframes"][s]["all"]))
            row["old_moved"] = max(moved, default=None)
        rows.append(row)
    return rows


def pct(x) -> str:
    return "" if x is None else f"{100 * x:.1f} %"


def table(run: Path) -> str:
    lines = [f"{run}", "", "| stage | new skill | new | Old | All | new skill's keyframes, training / held-out (all) "
             "| old skills' held-out match moved (most) | trainable parameters | stage seconds |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in stage_rows(run):
        kf = " / ".join(f"{x:.2f}" for x in r.get("keyframes", ()))
        moved = "" if r.get("old_moved") is None else f"{r['old_moved']:.2f}"
        lines.append(f"| {r['stage']} | {', '.join(r['new'])} | {pct(r['new_success']) if r['stage'] else ''} | "
                     f"{pct(r['old'])} | {pct(r['all'])} | {kf} | {moved} | {r['params']:,} | {r['seconds']:.0f} |")
    return "\n".join(lines)


def method_row(run: Path) -> dict:
    """One run as the main table reports it: All per step, the averages over the steps after
    the base, final forgetting of the base skills, BWT, parameters per new skill, CPU-hours
    (the stages' wall seconds times the cores the run had). Forgetting is each skill's best
    success before the last stage less its last, averaged over the base skills and over all old."""
    doc = read_json(run / "results.json", "results file")
    m, stages = doc["metrics"], doc["stages"]
    return dict(method=doc["method"], seed=doc.get("seed"), steps=len(stages) - 1, all=m["all"][1:], old=m["old"][1:],
                new=m["new"][1:], avg_all=m["avg_all"], avg_new=m["avg_new"], forgetting=m["forgetting"], bwt=m["bwt"],
                forgetting_base=base_forgetting(doc),
                params=stages[-1]["trainable_params"] if len(stages) > 1 else None,
                cpu_hours=round(run_cpu_hours(doc), 2))


def methods_table(runs) -> str:
    rows = [method_row(Path(r)) for r in runs]
    steps = max(r["steps"] for r in rows)
    head = ["method", "seed"] + [f"All {t}" for t in range(1, steps + 1)] + \
        ["All-avg", "New-avg", "forgetting, base skills", "forgetting, all old", "BWT", "trainable / new skill",
         "CPU-h"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["method"], str(r["seed"])] + [pct(x) for x in r["all"]] + [""] * (steps - r["steps"]) + \
            [pct(r["avg_all"]), pct(r["avg_new"]), pct(r["forgetting_base"]), pct(r["forgetting"]), pct(r["bwt"]),
             f"{r['params']:,}" if r["params"] else "", f"{r['cpu_hours']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def cost_row(run: Path) -> dict:
    """Where a run's wall time went: training (the probe's training clock at each stage's end)
    and the rest of each stage (its closed loop, the probe's offline matches, memory, saving)."""
    doc = read_json(run / "results.json", "results file")
    probe = read_probe(run / "probe.jsonl") if (run / "probe.jsonl").is_file() else doc.get("probe") or {}
    train = {}
    for e in probe.get("evals", []) + probe.get("curve", []):
        train[e["stage"]] = max(train.get(e["stage"], 0.0), e.get("train_s", 0.0))
    stages = doc["stages"]
    cores = (doc.get("hardware") or {}).get("cores", 1)
    wall = sum(st["seconds"] for st in stages[1:])
    trained = sum(train.get(t, 0.0) for t in range(1, len(stages)))
    # runs since the learner timed its closed loop and named the skills the cache answered
    timed = all("eval_seconds" in st for st in stages[1:])
    closed = sum(st["eval_seconds"] for st in stages[1:]) if timed else None
    cached = sum(len(st.get("cached", [])) for st in stages[1:]) if timed else None
    return dict(run=str(run), method=doc["method"], seed=doc.get("seed"), stages=len(stages) - 1, training=trained,
                closed_loop=closed, cached=cached, evaluated=sum(len(st["learned"]) for st in stages[1:]),
                rest=wall - trained, wall=wall, base=stages[0]["seconds"],
                cpu_hours=(wall + stages[0]["seconds"]) * cores / 3600)


def costs_table(runs) -> str:
    rows = [cost_row(Path(r)) for r in runs]
    lines = ["| run | steps done | training (s) | closed loop (s) | closed loop, probe, saving (s) "
             "| skill evaluations read from the cache | stages (s) | base stage (s) | CPU-h |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        closed = "" if r["closed_loop"] is None else f"{r['closed_loop']:,.0f}"
        cached = "" if r["cached"] is None else f"{r['cached']} of {r['evaluated']}"
        lines.append(f"| {r['method']} seed {r['seed']} | {r['stages']} | {r['training']:,.0f} | {closed} | "
                     f"{r['rest']:,.0f} | {cached} | {r['wall']:,.0f} | {r['base']:,.0f} | {r['cpu_hours']:.2f} |")
    total = sum(r["cpu_hours"] for r in rows)
    lines.append(f"| total | {sum(r['stages'] for r in rows)} | {sum(r['training'] for r in rows):,.0f} | | "
                 f"{sum(r['rest'] for r in rows):,.0f} | | {sum(r['wall'] for r in rows):,.0f} | "
                 f"{sum(r['base'] for r in rows):,.0f} | {total:.2f} |")
    lines += ["", "Training: the probe's training clock at each stage's end. Closed loop and the cache's answers: "
              "recorded by runs since the learner timed them (blank before)."]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders (results.json, probe.jsonl)")
    p.add_argument("--methods", action="store_true", help="one row per run, as the main table reports methods")
    p.add_argument("--costs", action="store_true", help="one row per run: where its wall time went")
    args = p.parse_args(argv)
    try:
        if args.costs:
            print(costs_table(args.runs))
        else:
            print(methods_table(args.runs) if args.methods else "\n\n".join(table(Path(r)) for r in args.runs))
    except (FileNotFoundError, ValueError, KeyError) as exc:
        raise SystemExit(f"study_stages.py: {exc}") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
