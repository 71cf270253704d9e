"""The offline match and the instruction test pooled over several skills' sample sets.

:func:`~imanip.evaluation.offline.action_match` and
:func:`~imanip.evaluation.grounding.instruction_sensitivity` answer for one dataset; a
multi-skill run is judged on all of them at once, each skill weighted by its samples, with
the per-skill numbers kept beside the pool so a skill the average hides still shows.
"""

from __future__ import annotations

from .grounding import instruction_sensitivity
from .offline import HEADS, action_match


def pooled_match(module, sets, batch: int = 16) -> dict:
    """Per head, the match over every sample of ``sets`` (datasets); ``stays`` over the
    samples whose target is away from the tool; ``per_skill_all`` each skill's ``all``."""
    per = {d.skill: action_match(module, d, batch=batch) for d in sets}
    n = sum(r["samples"] for r in per.values())
    out = {h: round(sum(r[h] * r["samples"] for r in per.values()) / max(n, 1), 4) for h in HEADS}
    out["position_error_m"] = round(sum(r["position_error_m"] * r["samples"] for r in per.values()) / max(n, 1), 4)
    away = sum(r["away"] for r in per.values())
    out["stays"] = round(sum(r["stays"] * r["away"] for r in per.values()) / max(away, 1), 4)
    out["samples"] = n
    out["per_skill_all"] = {s: round(r["all"], 4) for s, r in per.items()}
    return out


def pooled_instruction(module, sets) -> dict:
    """``moved`` and ``first_keyframe`` over ``sets``, each weighted by the samples it was
    measured on (skills with a single instruction have no ``moved`` and are left out of it)."""
    per = {d.skill: instruction_sensitivity(module, d) for d in sets}

    def mean(key, weight):
        rows = [r for r in per.values() if r[key] is not None]
        total = sum(r[weight] for r in rows)
        return round(sum(r[key] * r[weight] for r in rows) / total, 4) if total else None

    return dict(moved=mean("moved", "samples"), first_keyframe=mean("first_keyframe", "first_keyframes"),
                per_skill=per)


__all__ = ["pooled_match", "pooled_instruction"]
