"""A policy's closed-loop success per skill, with the detail a results file keeps."""

from __future__ import annotations

import os

#: the per-skill entries of :func:`~imanip.evaluation.rollout.evaluate_skills` a results file keeps
DETAIL_KEYS = ("successes", "episodes", "failures", "keyframes_mean", "seconds_per_episode", "per_episode",
               "per_episode_reason", "per_episode_variation", "by_variation", "fallbacks")


def closed_loop(module, skills, episodes: int, max_keyframes: int = 25, workers: int = 0,
                candidates: int = 1) -> tuple[dict, dict]:
    """``episodes`` episodes per skill on the evaluation seeds -> (``{skill: success rate}``,
    the detail per skill and ``seconds``). ``workers`` 0: one process per core."""
    from . import evaluate_skills

    module.eval()
    results = evaluate_skills(module, skills, episodes, max_keyframes=max_keyframes,
                              workers=workers or os.cpu_count() or 1, candidates=candidates)
    seconds = results.pop("_seconds")
    detail = dict({s: {k: r[k] for k in DETAIL_KEYS if k in r} for s, r in results.items()}, seconds=seconds)
    return {s: r["success"] for s, r in results.items()}, detail


__all__ = ["closed_loop", "DETAIL_KEYS"]
