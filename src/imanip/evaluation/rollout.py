"""Roll a keyframe policy out: observation -> predicted keyframe -> motion executor.

Episodes use fixed seeds from :data:`EVAL_SEED_BASE` on (demonstrations are recorded
from seed 0 up, so evaluation scenes are never training scenes) and cycle through the
skill's variations, so ``episodes`` covers them evenly. An episode ends on success,
after ``max_keyframes`` actions, when a predicted keyframe is unreachable, or when the
policy goes round in circles:

* ``"stuck"``: it predicts the same keyframe (position within 5 mm, orientation within
  2.5 degrees, same gripper and collision flags) :data:`STUCK_REPEATS` times in a row;
* ``"looping"``: its predictions repeat with a period of 2 or 3 keyframes
  (:data:`LOOP_PERIODS`), one period and one keyframe over: A B A B A, or A B C A B C A.

The policy is deterministic, so once the robot sits at a keyframe that the policy
predicts again the scene no longer changes and every further step would be the same
(one repeat is allowed for the scene to settle); a cycle through two or three poses that
leave the scene as it was is the same dead end, only longer.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import torch
from tensordict import TensorDict

from ..envs.maniskill_env import ManiSkillEnv
from ..models.actions import as_env_action, decode_action
from ..models.factory import build_policy, policy_state
from ..registry import skills as suite
from ..worker_threads import one_core, single_threaded
from .candidates import candidate_actions, observation_batch
from .video import RolloutRecorder

EVAL_SEED_BASE = 100_000
#: identical consecutive keyframe predictions that end an episode as "stuck"
STUCK_REPEATS = 3
#: cycle lengths (in keyframes) that end an episode as "looping"
LOOP_PERIODS = (2, 3)


def same_keyframe(a: torch.Tensor, b: torch.Tensor, pos_tol: float = 0.005, rot_tol_deg: float = 2.5) -> bool:
    """Two (9,) keyframe actions that send the robot to the same place the same way."""
    if a is None or b is None:
        return False
    close = float((a[:3] - b[:3]).norm()) <= pos_tol
    dot = float((a[3:7] * b[3:7]).sum().abs().clamp(max=1.0))
    turned = 2.0 * math.degrees(math.acos(dot))
    return close and turned <= rot_tol_deg and bool(torch.equal(a[7:].round(), b[7:].round()))


def repeating(history: Sequence[torch.Tensor]) -> str:
    """``"stuck"``, ``"looping"`` or ``""`` for the predictions so far, the newest last."""
    n = len(history)
    if n >= STUCK_REPEATS and all(same_keyframe(history[-1], history[-1 - i]) for i in range(1, STUCK_REPEATS)):
        return "stuck"
    for period in LOOP_PERIODS:
        # period + 1 predictions each equal to the one a period earlier: the whole cycle
        # came back, and then its first keyframe again
        if n >= 2 * period + 1 and all(same_keyframe(history[-1 - i], history[-1 - i - period])
                                       for i in range(period + 1)):
            return "looping"
    return ""


@torch.no_grad()
def policy_action(module, obs: TensorDict) -> torch.Tensor:
    """One environment observation (no batch dim) -> a (9,) keyframe action."""

    cfg = module.policy.config
    out = module(observation_batch(module, obs))
    action = as_env_action(decode_action(out, cfg.scene_bounds, cfg.rotation_resolution))[0]
    if not bool(torch.isfinite(action).all()):
        raise ValueError(f"the policy predicted a non-finite keyframe {action.tolist()}: its weights are corrupted "
                         "or training diverged")
    return action


def dead_end(env: ManiSkillEnv, action: torch.Tensor, history: Sequence[torch.Tensor], reached: bool) -> bool:
    """Whether a keyframe is one the rollout can see will fail before moving: it repeats the
    keyframe just reached, it would end the episode under the stop rules (stuck, or closing
    a cycle), or the arm has no collision-free IK solution for it."""
    if history and reached and same_keyframe(action, history[-1]):
        return True
    if repeating([*history, action]):
        return True
    return not env.reachable(action)


def run_episode(module, env: ManiSkillEnv, seed: int, variation: int,
                on_action: Optional[Callable[[TensorDict, torch.Tensor], None]] = None,
                on_step: Optional[Callable[[int, TensorDict], None]] = None,
                first: Optional[Callable[[TensorDict], None]] = None,
                candidates: int = 1, counts: Optional[dict] = None):
    """One closed-loop episode under the stop rules above: ``(success, keyframes, reason,
    final observation)``, ``reason`` "" on success, else ``"stuck"``, ``"looping"``,
    ``"unreachable"`` or ``"not solved"``.

    ``candidates > 1`` (fallback decoding, :mod:`imanip.evaluation.candidates`): when the
    greedy keyframe is a :func:`dead_end` (a repeat of the keyframe just reached, the end of
    a cycle, or unreachable), the best of the next ``candidates - 1`` ranked
    alternatives that is not one is executed instead (none left: the greedy one is, and the
    stop rules decide). ``counts["fallbacks"]`` adds up the keyframes so replaced.

    ``on_action(obs, action)`` sees each executed prediction with the observation it came
    from (before the stop rules, so a trace shows the repeat that ended the episode);
    ``on_step(n, obs)`` sees the observation after the ``n``-th executed keyframe;
    ``first(obs)`` sees the observation after reset. Tools that explain an episode hook in
    here, so they cannot drift from what :func:`evaluate_skills` scores.
    """

    if candidates < 1:
        raise ValueError(f"run_episode: candidates must be >= 1, got {candidates}")
    td = env.reset(TensorDict({"seed": torch.tensor(seed), "variation": torch.tensor(variation)}, []))
    if first is not None:
        first(td)
    n, history, circling = 0, [], ""
    while not td["done"].item():
        action = policy_action(module, td)
        reached = bool(td["reached"].item())
        if candidates > 1 and dead_end(env, action, history, reached):
            for alternative in candidate_actions(module, td, candidates)[1:]:
                if not dead_end(env, alternative, history, reached):
                    action = alternative
                    if counts is not None:
                        counts["fallbacks"] = counts.get("fallbacks", 0) + 1
                    break
        if on_action is not None:
            on_action(td, action)
        history.append(action)
        circling = repeating(history)
        if circling:
            break
        td = env.step(td.set("action", action))["next"]
        n += 1
        if on_step is not None:
            on_step(n, td)
    ok = bool(td["success"].item())
    if ok:
        reason = ""
    elif circling:
        reason = circling
    else:
        # terminated without success: the environment ended it on a keyframe that IK or
        # the planner could not reach; otherwise it ran out of keyframes
        reason = "unreachable" if td["terminated"].item() else "not solved"
    return ok, n, reason, td


def _episode_env(skill: str, max_keyframes: int, executor_kwargs=None) -> ManiSkillEnv:
    # A fresh scene per episode: a worker's environment serves whichever episodes the pool
    # hands it, and nothing of the one before may decide the next.
    return ManiSkillEnv(suite().env_id(skill), obs_mode="rgbd", action_mode="keyframe", max_keyframes=max_keyframes,
                        executor_kwargs=executor_kwargs, fresh_scene=True)


def _episode_row(module, env: ManiSkillEnv, skill: str, i: int, seed_base: int, video_dir=None,
                 max_keyframes: int = 25, video_every: int = 2, candidates: int = 1):
    """Episode ``i`` of ``skill`` on ``env``: (index, success, keyframes, failure reason,
    seconds, video path or "", fallback keyframes, ``{"rrt": RRT-Connect searches, "clock":
    those the clock may have decided}``). With ``video_dir`` it is filmed at the
    control rate; ``candidates`` as :func:`run_episode`'s."""

    recorder = None

    def start(td):
        nonlocal recorder
        recorder = RolloutRecorder(env, td.get("instruction"), max_keyframes, video_every).attach()
        recorder.snapshot(td["rgb"])

    def advance(n, td):
        recorder.keyframe = n

    count = suite().skill_class(skill).num_variations()
    t0 = time.perf_counter()
    counts: dict = {}
    ok, n, reason, _ = run_episode(module, env, seed_base + i, i % count,
                                   on_step=advance if video_dir else None, first=start if video_dir else None,
                                   candidates=candidates, counts=counts)
    seconds = round(time.perf_counter() - t0, 3)
    video = ""
    if recorder is not None:
        name = f"{skill}_ep{i:03d}_{'ok' if ok else 'fail'}.mp4"
        video = str(recorder.finish(ok, reason, Path(video_dir) / name))
    executor = getattr(env, "executor", None)  # none in control mode
    planning = dict(rrt=int(executor.rrt_searches), clock=int(executor.clock_decided)) if executor is not None else {}
    return i, ok, n, reason, seconds, video, counts.get("fallbacks", 0), planning


def _run_episodes(module, skill: str, indices, max_keyframes: int, seed_base: int, video_dir=None, progress=None,
                  executor_kwargs=None, videos: Optional[int] = None, video_every: int = 2, candidates: int = 1):
    """Episodes ``indices`` of one skill in this process, rows as :func:`_episode_row`'s;
    episodes with index < ``videos`` (all when None) are filmed into ``video_dir``."""

    env = _episode_env(skill, max_keyframes, executor_kwargs)
    out = []
    # One torch and one BLAS thread, as in a worker process (one_core): the same arithmetic
    # wherever an episode runs.
    try:
        with single_threaded():
            for i in indices:
                filmed = bool(video_dir) and (videos is None or i < videos)
                out.append(_episode_row(module, env, skill, i, seed_base, video_dir if filmed else None,
                                        max_keyframes, video_every, candidates))
                if progress is not None:
                    progress(skill, len(out), sum(o[1] for o in out))
    finally:
        env.close()
    return out


# One evaluation worker process's policy and environment. The pool hands out one episode
# per task, so no worker idles while another finishes a long batch; the policy is loaded
# once per process, and the environment is kept while consecutive tasks share a skill.
_WORKER: dict = {}


def _init_worker(policy_state, max_keyframes, executor_kwargs=None, candidates: int = 1):
    from multiprocessing.util import Finalize

    # Each worker is one of the machine's cores: no intra-op or BLAS threads fighting each other.
    one_core()
    # A rebuilt module starts in training mode: without eval() its dropout would make the
    # workers' episodes differ from one process's.
    _WORKER.update(module=build_policy(policy_state).eval(), max_keyframes=max_keyframes,
                   executor_kwargs=executor_kwargs, candidates=candidates, skill=None, env=None)
    # multiprocessing's children leave through os._exit, past atexit; its finalizers run.
    Finalize(None, _close_worker_env, exitpriority=10)


def _close_worker_env():
    env = _WORKER.get("env")
    if env is not None:
        _WORKER["env"] = None
        env.close()


def _worker_episode(skill: str, i: int, seed_base: int):
    if _WORKER["skill"] != skill:
        _close_worker_env()
        _WORKER["env"] = _episode_env(skill, _WORKER["max_keyframes"], _WORKER["executor_kwargs"])
        _WORKER["skill"] = skill
    return skill, _episode_row(_WORKER["module"], _WORKER["env"], skill, i, seed_base,
                               max_keyframes=_WORKER["max_keyframes"], candidates=_WORKER["candidates"])


#: below four cores, episodes from which a second worker process pays for its start (its
#: own policy load and first render, ~54 s in all on two cores, against ~5.8 s an episode)
TWO_WORKERS_FROM = 24


def default_workers(episodes: int = 0) -> int:
    """Worker processes for ``episodes`` closed-loop episodes on this machine."""
    import os

    cores = os.cpu_count() or 1
    # Rendering and physics are single-threaded; one process per pair of cores keeps the
    # policy's forward pass its threads. On two or three cores a second process only pays
    # once the episodes outweigh its start (16 episodes: 93 s alone, 100 s with two;
    # 125 episodes: 413 s with two, ~700 s alone).
    if cores >= 4:
        return cores // 2
    return 2 if cores >= 2 and episodes >= TWO_WORKERS_FROM else 1


def evaluate_skills(
    module,
    skills: Sequence[str],
    episodes: int = 25,
    max_keyframes: int = 25,
    seed_base: int = EVAL_SEED_BASE,
    video_dir: Optional[str] = None,
    progress: Optional[Callable[[str, int, int], None]] = None,
    workers: Optional[int] = None,
    executor_kwargs: Optional[dict] = None,
    videos: Optional[int] = None,
    candidates: int = 1,
) -> dict:
    """Success per skill: ``{skill: {"success": rate, "successes": k, "episodes": n, ...}}``.

    Episode ``i`` runs on seed ``seed_base + i`` and asks for variation ``i % count``;
    ``by_variation`` counts successes and episodes per variation. Another ``seed_base``
    evaluates on other scenes (one more pairs every seed with the other variation of a
    two-variation skill, which tells a hard layout from a hard instruction).

    ``video_dir``: film the first ``videos`` episodes of each skill (all when None) at the
    control rate, captioned (:mod:`imanip.evaluation.video`); their paths are listed under
    ``"videos"``.

    With ``workers > 1`` the episodes are spread over processes (each loads the policy
    and builds its own environments); the seeds fix the scenes, and every reset re-seeds
    the planner's process-wide streams from the episode's seed
    (:mod:`imanip.envs.planning_seed`), so the outcomes do not depend on the number of
    workers.

    ``candidates > 1`` turns on fallback decoding (:func:`run_episode`); each skill's
    ``fallbacks`` counts the keyframes it replaced. 1 scores the greedy policy alone.
    """

    if episodes <= 0:
        raise ValueError(f"evaluate: episodes must be positive, got {episodes}")
    if candidates < 1:
        raise ValueError(f"evaluate: candidates must be >= 1, got {candidates}")
    for skill in skills:
        suite().skill_class(skill)  # an unknown skill is named before any episode runs
    module.eval()
    workers = default_workers(episodes * len(skills)) if workers is None else int(workers)
    t0 = time.perf_counter()
    per_skill: dict = {s: [] for s in skills}
    if workers <= 1 or video_dir:
        for skill in skills:
            per_skill[skill] = _run_episodes(module, skill, range(episodes), max_keyframes, seed_base, video_dir, progress,
                                             executor_kwargs, videos, candidates=candidates)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # Tasks go out skill by skill, so a worker rebuilds its environment about once per skill.
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                 initargs=(policy_state(module), max_keyframes, executor_kwargs, candidates)) as pool:
            futures = [pool.submit(_worker_episode, s, i, seed_base) for s in skills for i in range(episodes)]
            for fut in as_completed(futures):
                skill, row = fut.result()
                per_skill[skill].append(row)
                if progress is not None:
                    progress(skill, len(per_skill[skill]), sum(r[1] for r in per_skill[skill]))
    results = {}
    for skill, rows in per_skill.items():
        rows.sort()
        count = suite().skill_class(skill).num_variations()
        failures: dict = {}
        for _, ok, _, reason, _, _, _, _ in rows:
            if not ok:
                failures[reason] = failures.get(reason, 0) + 1
        successes = sum(r[1] for r in rows)
        results[skill] = dict(
            success=successes / episodes, successes=successes, episodes=episodes,
            keyframes_mean=sum(r[2] for r in rows) / len(rows), failures=failures,
            seconds_per_episode=round(sum(r[4] for r in rows) / len(rows), 3),
            per_episode=[bool(r[1]) for r in rows],
            # how far each episode got, beside its outcome: where a horizon or a stop rule bites
            per_episode_keyframes=[int(r[2]) for r in rows],
            per_episode_reason=[r[3] for r in rows],
            videos=[r[5] for r in rows if r[5]],
            fallbacks=sum(r[6] for r in rows),
            # RRT-Connect searches per episode whose outcome the wall clock may have decided
            # (imanip.envs.executor.CLOCK_SHARE): the one thing a rerun may not repeat
            per_episode_clock_decided=[int(r[7].get("clock", 0)) for r in rows],
            per_episode_rrt_searches=[int(r[7].get("rrt", 0)) for r in rows],
            # episode i asks for variation i % count (see _episode_row): a policy that reads
            # its instruction succeeds about as often in each
            per_episode_variation=[r[0] % count for r in rows],
            per_episode_seed=[int(seed_base) + r[0] for r in rows],
            by_variation=[dict(successes=sum(r[1] for r in rows if r[0] % count == v),
                               episodes=sum(1 for r in rows if r[0] % count == v)) for v in range(count)],
            seed_base=int(seed_base),
        )
    results["_seconds"] = round(time.perf_counter() - t0, 2)
    return results
