import pytest
import torch

from imanip.evaluation import evaluate_skills
from imanip.models.factory import make_policy

pytestmark = pytest.mark.sim


@pytest.mark.slow
@pytest.mark.parametrize("planner", ["screw", "rrt"])
def test_episodes_are_reproducible_and_workers_do_not_change_results(simulator, planner):
    # "rrt" plans every keyframe with RRT-Connect; it and the IK's random restarts are
    # seeded from each episode's seed, so what a worker ran before changes nothing. The shipped
    # base policy of these two skills: an untrained one's keyframes are mostly out of reach, and
    # a keyframe IK cannot reach is never planned.
    from pathlib import Path

    from imanip.training.checkpoint import load_policy

    module, _ = load_policy(Path(__file__).resolve().parents[2] / "docs" / "results" / "policies" / "b2_base.pt")
    # Workers compute with one thread each; bf16 sums depend on how a reduction is split over
    # threads, and an untrained policy's near-tied logits would turn that into another keyframe.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    # Two skills, so a worker process switches environments between its episodes.
    kwargs = dict(episodes=3, max_keyframes=2 if planner == "screw" else 3, executor_kwargs=dict(planner=planner))
    try:
        one = evaluate_skills(module, ["open_drawer", "turn_tap"], workers=1, **kwargs)
    finally:
        torch.set_num_threads(threads)
    two = evaluate_skills(module, ["open_drawer", "turn_tap"], workers=2, **kwargs)
    for skill in ("open_drawer", "turn_tap"):
        for key in ("per_episode", "per_episode_keyframes", "per_episode_reason", "successes", "per_episode_seed"):
            assert one[skill][key] == two[skill][key], (skill, key)
        assert len(two[skill]["per_episode"]) == 3 and 0 <= one[skill]["success"] <= 1
        assert one[skill]["per_episode_rrt_searches"] == two[skill]["per_episode_rrt_searches"]
    searches = sum(sum(one[s]["per_episode_rrt_searches"]) for s in ("open_drawer", "turn_tap"))
    if planner == "rrt":
        assert searches > 0, "RRT-Connect planned no keyframe: the case tests nothing of it"
    else:
        assert searches == 0


def test_unknown_skill_is_named():
    with pytest.raises(KeyError, match="unknown skill 'fly'"):
        evaluate_skills(make_policy("cpu"), ["fly"], episodes=1)


def test_same_keyframe_tolerates_noise_but_not_a_turn_or_a_gripper_change():
    import math

    from imanip.evaluation.rollout import same_keyframe

    a = torch.tensor([0.1, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    b = a.clone()
    b[0] += 0.003
    assert same_keyframe(a, b)
    assert not same_keyframe(a, None)
    turned = a.clone()
    half = math.radians(10.0) / 2
    turned[3:7] = torch.tensor([math.cos(half), 0.0, 0.0, math.sin(half)])
    assert not same_keyframe(a, turned)
    flipped = a.clone()
    flipped[3:7] = -a[3:7]  # the same orientation
    assert same_keyframe(a, flipped)
    closed = a.clone()
    closed[7] = 0.0
    assert not same_keyframe(a, closed)
    far = a.clone()
    far[2] += 0.02
    assert not same_keyframe(a, far)


def test_cycles_of_two_or_three_keyframes_end_as_looping_but_progress_does_not():
    from imanip.evaluation.rollout import repeating

    def pose(x, grip=1.0):
        return torch.tensor([x, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, grip, 0.0])

    a, b, c, d = pose(0.0), pose(0.1), pose(0.2), pose(0.3)
    assert repeating([a, a]) == ""
    assert repeating([b, a, a, a]) == "stuck"
    assert repeating([a, b, a, b]) == ""  # one more A is the proof that the cycle closed
    assert repeating([a, b, a, b, a]) == "looping"
    assert repeating([d, a, b, c, a, b, c, a]) == "looping"
    assert repeating([a, b, c, a, b, c]) == ""
    # a demo-like sequence: the gripper closes at the same place, then the hand moves on
    assert repeating([a, pose(0.0, grip=0.0), b, pose(0.1, grip=1.0), a, c, d]) == ""
    # the same place with the gripper closed in between is not the same keyframe
    assert repeating([a, pose(0.1, grip=0.0), a, b, a]) == ""


DOWN_OPEN = torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0, 0.0])  # pointing down, gripper open, collisions ignored


def open_drawer_episode(monkeypatch, policy, max_keyframes: int) -> dict:
    """One open_drawer episode driven by ``policy(module, obs) -> action`` (screw motions)."""
    from imanip.evaluation import rollout

    monkeypatch.setattr(rollout, "policy_action", policy)
    out = evaluate_skills(make_policy("cpu"), ["open_drawer"], episodes=1, max_keyframes=max_keyframes, workers=1,
                          executor_kwargs=dict(planner="screw"))
    return out["open_drawer"]


def test_a_policy_that_repeats_one_keyframe_is_stopped_as_stuck(simulator, monkeypatch):
    from imanip.evaluation import rollout

    def hover(module, obs):
        # the hand's current position, pointing down, gripper open: reachable, changes nothing
        tcp = obs["low_dim"][3:6]
        return torch.cat([tcp, DOWN_OPEN])

    r = open_drawer_episode(monkeypatch, hover, max_keyframes=10)
    assert r["failures"] == {"stuck": 1}, r
    # open_drawer's three drawers: the one episode asked for the first
    assert r["per_episode_variation"] == [0] and r["seed_base"] == rollout.EVAL_SEED_BASE
    assert r["by_variation"] == [dict(successes=0, episodes=1), dict(successes=0, episodes=0),
                                 dict(successes=0, episodes=0)], r["by_variation"]
    # it ends long before max_keyframes: the first move may still shift the hand by a few
    # millimetres, then two identical moves, and the third identical prediction stops it
    assert rollout.STUCK_REPEATS - 1 <= r["keyframes_mean"] <= rollout.STUCK_REPEATS
    assert r["seconds_per_episode"] > 0


@pytest.mark.slow
def test_a_policy_that_shuttles_between_two_poses_is_stopped_as_looping(simulator, monkeypatch):
    start = {}

    def shuttle(module, obs):
        # 4 cm and 8 cm above where the hand began, pointing down, gripper open: at the
        # lower pose go to the upper one, anywhere else to the lower one
        tcp = obs["low_dim"][3:6]
        start.setdefault("tcp", tcp.clone())
        low, high = start["tcp"] + torch.tensor([0.0, 0.0, 0.04]), start["tcp"] + torch.tensor([0.0, 0.0, 0.08])
        target = high if float((tcp - low).norm()) < 0.01 else low
        return torch.cat([target, DOWN_OPEN])

    r = open_drawer_episode(monkeypatch, shuttle, max_keyframes=12)
    assert r["failures"] == {"looping": 1}, r
    # low, high, low, high executed; the fifth prediction (low again) closes the cycle
    assert r["per_episode_keyframes"] == [4] and r["per_episode_reason"] == ["looping"], r


def test_videos_hold_the_dense_motion_between_keyframes(simulator, monkeypatch, tmp_path):
    from imanip.evaluation import rollout
    from imanip.evaluation.video import read_video

    def lift(module, obs):
        # 5 cm above the hand, pointing down, gripper open: a real move of tens of control steps
        target = obs["low_dim"][3:6] + torch.tensor([0.0, 0.0, 0.05])
        return torch.cat([target, torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0, 0.0])])

    monkeypatch.setattr(rollout, "policy_action", lift)
    out = evaluate_skills(make_policy("cpu"), ["open_drawer"], episodes=2, max_keyframes=2, workers=1,
                          executor_kwargs=dict(planner="screw"), video_dir=str(tmp_path), videos=1)
    paths = out["open_drawer"]["videos"]
    assert len(paths) == 1 and paths[0].endswith(".mp4"), "only the first episode is filmed"
    frames = read_video(paths[0])
    # more than one frame per keyframe plus the held outcome: the motion itself is in the video
    assert frames.shape[0] > 2 + 20 and frames.shape[1] == 3


@pytest.mark.slow
def test_run_episode_hooks_see_every_prediction_and_every_executed_keyframe(simulator, monkeypatch):
    from imanip.envs.maniskill_env import ManiSkillEnv
    from imanip.evaluation import rollout
    from imanip.registry import skills as suite

    def hover(module, obs):
        return torch.cat([obs["low_dim"][3:6], DOWN_OPEN])

    monkeypatch.setattr(rollout, "policy_action", hover)
    seen, steps, first = [], [], []  # (observation, action), (n, observation), observation
    env = ManiSkillEnv(suite().env_id("open_drawer"), obs_mode="rgbd", action_mode="keyframe", max_keyframes=10,
                       executor_kwargs=dict(planner="screw"))
    try:
        ok, n, reason, td = rollout.run_episode(
            None, env, rollout.EVAL_SEED_BASE, 0, on_action=lambda obs, a: seen.append((obs, a)),
            on_step=lambda k, obs: steps.append((k, obs)), first=lambda obs: first.append(obs))
    finally:
        env.close()
    assert (ok, reason) == (False, "stuck")
    assert len(first) == 1
    # the prediction that ended the episode was seen but never executed
    assert len(seen) == n + 1 and [k for k, _ in steps] == list(range(1, n + 1))
    # each prediction comes from the observation before its step: the reset's, then each step's
    assert seen[0][0] is first[0] and all(seen[k][0] is steps[k - 1][1] for k in range(1, n + 1))
    assert steps[-1][1] is td


def test_fallback_decoding_replaces_a_repeat_and_an_unreachable_pose(simulator, monkeypatch):
    from imanip.evaluation import rollout

    def hover(module, obs):
        return torch.cat([obs["low_dim"][3:6], DOWN_OPEN])

    def lift(obs):
        return torch.cat([obs["low_dim"][3:6] + torch.tensor([0.0, 0.0, 0.03]), DOWN_OPEN])

    def ranked(module, obs, k, separation=1):
        # greedy first, as candidate_actions ranks them; the alternative is a real move
        return torch.stack([rollout.policy_action(module, obs), lift(obs)])

    monkeypatch.setattr(rollout, "candidate_actions", ranked)
    # hovering repeats the pose just reached: greedy alone ends stuck, the fallback lifts instead
    stuck = open_drawer_episode(monkeypatch, hover, max_keyframes=4)
    assert stuck["failures"] == {"stuck": 1} and stuck["fallbacks"] == 0, stuck
    out = evaluate_skills(make_policy("cpu"), ["open_drawer"], episodes=1, max_keyframes=4, workers=1,
                          executor_kwargs=dict(planner="screw"), candidates=2)["open_drawer"]
    assert out["failures"] == {"not solved": 1} and out["per_episode_keyframes"] == [4], out
    assert out["fallbacks"] >= 2, out

    def away(module, obs):
        return torch.cat([torch.tensor([2.0, 2.0, 0.3]), DOWN_OPEN])  # far out of the arm's reach

    far = open_drawer_episode(monkeypatch, away, max_keyframes=2)
    assert far["failures"] == {"unreachable": 1} and far["per_episode_keyframes"] == [1], far
    out = evaluate_skills(make_policy("cpu"), ["open_drawer"], episodes=1, max_keyframes=2, workers=1,
                          executor_kwargs=dict(planner="screw"), candidates=3)["open_drawer"]
    assert out["failures"] == {"not solved": 1} and out["fallbacks"] == 2, out


def test_default_workers_add_a_second_process_on_two_cores_only_for_many_episodes(monkeypatch):
    import os

    from imanip.evaluation.rollout import TWO_WORKERS_FROM, default_workers

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert default_workers(TWO_WORKERS_FROM - 1) == 1 and default_workers(TWO_WORKERS_FROM) == 2
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert default_workers(1000) == 1
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    assert default_workers(1) == 4


def test_dead_ends_are_repeats_of_the_reached_keyframe_cycles_and_unreachable_poses():
    from imanip.evaluation.rollout import dead_end

    class Env:
        ok = True

        def reachable(self, action):
            return self.ok

    def pose(x):
        return torch.cat([torch.tensor([x, 0.0, 0.2]), DOWN_OPEN])

    a, b, c = pose(0.0), pose(0.1), pose(0.2)
    env = Env()
    assert dead_end(env, a, [a], reached=True)
    assert not dead_end(env, a, [a], reached=False), "a move that fell short may be tried again"
    assert dead_end(env, a, [a, b, a, b], reached=True), "A B A B A is a cycle"
    assert not dead_end(env, c, [a, b, a, b], reached=True)
    assert not dead_end(env, b, [], reached=True)
    env.ok = False
    assert dead_end(env, b, [], reached=True)


def test_episodes_pair_seeds_and_variations_from_the_seed_base(monkeypatch):
    from types import SimpleNamespace

    from imanip.evaluation import rollout

    asked = []

    def episode(module, env, seed, variation, **kwargs):
        asked.append((seed, variation))
        return variation == 1, 3, "" if variation == 1 else "stuck", None

    monkeypatch.setattr(rollout, "_episode_env", lambda *a, **k: SimpleNamespace(close=lambda: None))
    monkeypatch.setattr(rollout, "run_episode", episode)
    out = evaluate_skills(make_policy("cpu"), ["turn_tap"], episodes=5, workers=1, seed_base=7)["turn_tap"]
    assert asked == [(7, 0), (8, 1), (9, 0), (10, 1), (11, 0)]
    assert out["by_variation"] == [dict(successes=0, episodes=3), dict(successes=2, episodes=2)]
    assert out["per_episode_variation"] == [0, 1, 0, 1, 0] and out["seed_base"] == 7

