"""A study's table: each method over its training seeds, step by step.

One row per method of one scenario: Old / New / All after each incremental step as the mean
of the method's seeds with their range, the averages over the steps, the final forgetting of
the base skills, BWT, the trainable parameters a new skill adds, and the CPU-hours of a run.
The seeds' range, not a standard deviation: with two seeds it is all the spread there is.
"""

from __future__ import annotations

from typing import Optional

from .paper import paper_rows


def method_groups(docs: list[dict]) -> dict:
    """``{method: [runs sorted by seed]}`` of runs of one scenario (as :func:`.compare.load_run` returns them)."""
    scenarios = sorted({d["scenario"] for d in docs})
    if len(scenarios) > 1:
        raise ValueError(f"a study table is one scenario; these runs are of {scenarios}")
    groups: dict = {}
    for d in docs:
        runs = groups.setdefault(d["method"], [])
        if any(r["seed"] == d["seed"] for r in runs):
            other = next(r for r in runs if r["seed"] == d["seed"])
            raise ValueError(f"{other['path']} and {d['path']} are both {d['method']!r} seed {d['seed']}")
        runs.append(d)
    return {m: sorted(runs, key=lambda r: r["seed"]) for m, runs in groups.items()}


def spread(values) -> Optional[dict]:
    """Mean, lowest and highest of the values that exist (None when none does)."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return None
    return dict(mean=sum(vals) / len(vals), lo=min(vals), hi=max(vals), n=len(vals))


def base_forgetting(doc: dict) -> Optional[float]:
    """Final forgetting of the base skills (their best success before the last stage less their last)."""
    per = doc["metrics"]["forgetting_per_skill"]
    base = [per[k] for k in doc["stages"][0]["new"] if k in per]
    return sum(base) / len(base) if base else None


def run_cpu_hours(doc: dict) -> float:
    """The stages' wall seconds times the cores the run had."""
    cores = (doc.get("hardware") or {}).get("cores", 1)
    return sum(st.get("seconds") or 0.0 for st in doc["stages"]) * cores / 3600


def is_complete(doc: dict) -> bool:
    """Whether the run reached its scenario's last stage (every skill learned)."""
    return set(doc["stages"][-1]["learned"]) == set(doc["skills"])


def method_summary(runs: list[dict]) -> dict:
    """One method's row over its seeds. Only complete runs (:func:`is_complete`) enter the
    averages over the steps; per step, every run that reached the step does."""
    steps = max(len(r["stages"]) for r in runs) - 1
    complete = [r for r in runs if is_complete(r)]
    row = dict(method=runs[0]["method"], scenario=runs[0]["scenario"], steps=steps,
               seeds=[r["seed"] for r in runs], complete_seeds=[r["seed"] for r in complete],
               base=spread(r["metrics"]["base"] for r in runs))
    for key in ("old", "new", "all"):
        row[key] = [spread(r["metrics"][key][t] for r in runs if t < len(r["stages"])) for t in range(1, steps + 1)]
    for key in ("avg_old", "avg_new", "avg_all", "bwt", "forgetting"):
        row[key] = spread(r["metrics"][key] for r in complete)
    row["forgetting_base"] = spread(base_forgetting(r) for r in complete)
    last = runs[0]["stages"][-1]
    row["params_per_skill"] = last.get("trainable_params") if steps else None
    row["cpu_hours"] = spread(run_cpu_hours(r) for r in complete)
    return row


def study_summary(docs: list[dict]) -> list[dict]:
    return [method_summary(runs) for runs in method_groups(docs).values()]


def fmt(s: Optional[dict], points: bool = False) -> str:
    """``mean [lo, hi]`` in percent (or points), the range only where the seeds differ."""
    if s is None:
        return ""
    unit = "" if points else " %"
    text = f"{100 * s['mean']:.1f}{unit}"
    if s["n"] > 1 and s["hi"] > s["lo"]:
        text += f" [{100 * s['lo']:.1f}, {100 * s['hi']:.1f}]"
    return text


def study_table(rows: list[dict], labels: Optional[dict] = None, paper: bool = True) -> str:
    """The rows as markdown: Old / All per step, the averages, forgetting, BWT, parameters, CPU-h.

    ``labels`` renames methods (e.g. ``{"adapters": "ours (adapters)"}``); with ``paper`` the
    paper's rows of the scenario follow, marked as RLBench."""
    labels = labels or {}
    steps = max(r["steps"] for r in rows)
    head = ["method", "seeds"] + [f"{k} {t}" for t in range(1, steps + 1) for k in ("Old", "All")] + \
        ["Old-avg", "New-avg", "All-avg", "forgetting, base (pts)", "BWT (pts)", "trainable / new skill", "CPU-h / run"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        seeds = ",".join(str(s) for s in r["seeds"])
        if r["complete_seeds"] != r["seeds"]:
            seeds += f" (complete: {','.join(str(s) for s in r['complete_seeds']) or 'none'})"
        cells = [labels.get(r["method"], r["method"]), seeds]
        for t in range(steps):
            for k in ("old", "all"):
                cells.append(fmt(r[k][t]) if t < len(r[k]) else "")
        cpu = r["cpu_hours"]
        cells += [fmt(r["avg_old"]), fmt(r["avg_new"]), f"**{fmt(r['avg_all'])}**" if r["avg_all"] else "",
                  fmt(r["forgetting_base"], points=True), fmt(r["bwt"], points=True),
                  f"{r['params_per_skill']:,}" if r["params_per_skill"] else "",
                  f"{cpu['mean']:.2f}" if cpu else ""]
        lines.append("| " + " | ".join(cells) + " |")
    if paper and rows:
        for method, p in paper_rows(rows[0]["scenario"]).items():
            cells = [f"paper: {p['label']} (RLBench)", ""]
            for t in range(steps):
                cells += [f"{p['old'][t]:.1f} %", f"{p['all'][t]:.1f} %"] if t < len(p["old"]) else ["", ""]
            new = f"{sum(p['new']) / len(p['new']):.1f} %" if "new" in p else ""
            cells += [f"{p['avg_old']:.1f} %", new, f"{p['avg_all']:.1f} %", "", "", "", ""]
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Each cell: the mean of the seeds' runs [lowest, highest]; averages over the steps after the base "
              "from the complete runs only. Forgetting: a base skill's best success before the last stage less its "
              "last, averaged over the base skills."]
    return "\n".join(lines)


__all__ = ["base_forgetting", "fmt", "is_complete", "method_groups", "method_summary", "run_cpu_hours", "spread", "study_summary",
           "study_table"]
