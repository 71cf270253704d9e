"""Metrics from a success matrix alone, as the paper defines them.

``S[t][skill]`` is the success rate of ``skill`` after stage ``t`` (stage 0 = base).
At an incremental step ``t >= 1``: **Old** is the mean over the skills learned before the
step, **New** the mean over the step's new skills, **All** the mean over every learned
skill. The "Average" columns are means over the incremental steps (the base stage is
reported on its own). Forgetting of a skill is its best success at an earlier stage minus
its final one; backward transfer is final minus just-after-learning; forward transfer
compares just-after-learning with a single-skill run where one exists.
"""

from __future__ import annotations

from typing import Optional, Sequence


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def compute_metrics(stages: Sequence[dict], single_skill: Optional[dict] = None) -> dict:
    """``stages``: ``[{"new": [...], "learned": [...], "success": {skill: rate}}, ...]``."""
    if not stages:
        raise ValueError("metrics: no stages")
    for t, st in enumerate(stages):
        for key in ("new", "learned", "success"):
            if key not in st:
                raise ValueError(f"metrics: stage {t} lacks {key!r}")
        missing = [s for s in st["learned"] if s not in st["success"]]
        if missing:
            raise ValueError(f"metrics: stage {t} has no success rate for learned skills {missing}")
        bad = {s: r for s, r in st["success"].items() if not 0.0 <= float(r) <= 1.0}
        if bad:
            raise ValueError(f"metrics: stage {t} success rates must be in [0, 1], got {bad}")
    old, new, all_ = [], [], []
    for t, st in enumerate(stages):
        s = st["success"]
        prev = [k for k in st["learned"] if k not in st["new"]]
        old.append(_mean([s[k] for k in prev]) if t > 0 else None)
        new.append(_mean([s[k] for k in st["new"]]))
        all_.append(_mean([s[k] for k in st["learned"]]))
    first_stage = {}
    for t, st in enumerate(stages):
        for k in st["new"]:
            first_stage.setdefault(k, t)
    final = stages[-1]["success"]
    last = len(stages) - 1
    forgetting, bwt, fwt = {}, {}, {}
    for k, t0 in first_stage.items():
        if t0 < last and k in final:
            best = max(float(stages[t]["success"][k]) for t in range(t0, last))
            forgetting[k] = best - float(final[k])
            bwt[k] = float(final[k]) - float(stages[t0]["success"][k])
        if single_skill and k in single_skill:
            fwt[k] = float(stages[t0]["success"][k]) - float(single_skill[k])
    inc = range(1, len(stages))
    return dict(
        old=old,
        new=new,
        all=all_,
        avg_old=_mean([old[t] for t in inc]),
        avg_new=_mean([new[t] for t in inc]),
        avg_all=_mean([all_[t] for t in inc]),
        base=all_[0],
        forgetting=_mean(list(forgetting.values())),
        forgetting_per_skill=forgetting,
        bwt=_mean(list(bwt.values())),
        bwt_per_skill=bwt,
        fwt=_mean(list(fwt.values())) if fwt else None,
        fwt_per_skill=fwt,
    )
