"""The closed-loop evaluator of experiments: the simulator's rates per skill, each result
remembered per (policy outputs, skill) in this process and, optionally, on disk."""

from __future__ import annotations

import sys
from pathlib import Path

from .. import console
from .cache import EvalCache, outputs_fingerprint, runtime_fields
from .rollout import evaluate_skills
from .video import read_video


def sim_evaluator(episodes: int, max_keyframes: int = 25, workers=None, videos: int = 0, candidates: int = 1,
                  cache_dir=None, log=None):
    """Closed-loop results per skill, as :func:`~imanip.evaluation.evaluate_skills` gives
    them (rate and per-episode lists). Results are remembered per (policy outputs, skill):
    the seeds are fixed, so a second evaluation would repeat the first exactly, and methods
    that start from the same base policy, or grow it without changing what it answers
    (:func:`~imanip.evaluation.cache.outputs_fingerprint`), evaluate each stage once.

    ``cache_dir``: keep them in that folder (:class:`~imanip.evaluation.cache.EvalCache`)
    rather than in this process only, so later processes (another method, a resumed run)
    read them; ``log`` (this module's by default) names each result read from there.

    ``videos``: film that many episodes per skill per stage into ``RUN/videos/stage_<t>/``
    and send them to the run's logger (the learner passes ``stage``, ``out``, ``logger``)."""
    from tqdm import tqdm

    say = log if log is not None else console.log
    memory: dict = {}
    disk = EvalCache(cache_dir, log=say) if cache_dir is not None else None
    settings = dict(max_keyframes=max_keyframes, candidates=candidates)

    def lookup(fingerprint, skill, runtime):
        if (fingerprint, skill) in memory:
            return memory[(fingerprint, skill)]
        if disk is None:
            return None
        found = disk.get(fingerprint, skill, episodes, runtime=runtime, **settings)
        if found is not None:
            say(f"evaluation cache: {skill} from {disk.path(fingerprint, skill, episodes, runtime=runtime, **settings)}")
            memory[(fingerprint, skill)] = found
        return found

    def evaluate(module, skills, stage=None, out=None, logger=None):
        fingerprints = {s: outputs_fingerprint(module, s) for s in skills}
        runtime = runtime_fields(module)
        filming = bool(videos) and out is not None and stage is not None
        # A cached result has no video: film again rather than skip the stage's videos.
        known = {} if filming else {s: lookup(fingerprints[s], s, runtime) for s in skills}
        known = {s: r for s, r in known.items() if r is not None}
        todo = [s for s in skills if s not in known]
        # marked, so that a run can say which of its evaluations it read rather than ran
        known = {s: dict(r, cached=True) for s, r in known.items()}
        if not todo:
            return known
        bar = tqdm(total=episodes * len(todo), desc="evaluate", unit="ep", leave=False, file=sys.stderr)
        done = {}

        def progress(skill, n, ok):
            done[skill] = n
            bar.n = sum(done.values())
            bar.set_postfix(skill=skill, ok=ok)
            bar.refresh()

        try:
            res = evaluate_skills(module, todo, episodes, max_keyframes=max_keyframes, progress=progress, workers=workers,
                                  candidates=candidates,
                                  video_dir=str(Path(out) / "videos" / f"stage_{stage}") if filming else None,
                                  videos=int(videos) if filming else None)
        finally:
            bar.close()
        if filming and logger is not None and hasattr(logger, "log_video"):
            for s in todo:
                for k, path in enumerate(res[s].get("videos", [])):
                    logger.log_video(f"video/{s}_{k}", read_video(path)[None], step=int(stage))
        for s in todo:
            kept = {k: v for k, v in res[s].items() if k != "videos"}
            memory[(fingerprints[s], s)] = kept
            if disk is not None:
                disk.put(fingerprints[s], s, episodes, kept, runtime=runtime, **settings)
        # Rates with their episodes: the learner keeps the per-episode outcomes.
        return {s: known[s] if s in known else res[s] for s in skills}

    return evaluate
