"""The planner's randomness follows the episode's seed (RRT-Connect around an obstacle)."""

import numpy as np
import pytest

from imanip.envs.planning_seed import seed_planning, seedable_streams

Q0 = np.array([0.0, 0.2, 0.0, -2.2, 0.0, 2.4, 0.78, 0.04, 0.04])


@pytest.fixture(scope="module")
def planner_and_goal():
    mplib = pytest.importorskip("mplib")
    from mani_skill import PACKAGE_ASSET_DIR
    from mani_skill.agents.robots.panda import Panda

    urdf = Panda.urdf_path.format(PACKAGE_ASSET_DIR=PACKAGE_ASSET_DIR)
    planner = mplib.Planner(urdf=urdf, srdf=urdf.replace(".urdf", ".srdf"), move_group="panda_hand_tcp")
    model = planner.robot.get_pinocchio_model()
    model.compute_forward_kinematics(Q0)
    start = np.asarray(model.get_link_pose(planner.link_name_2_idx["panda_hand_tcp"])[:3])
    goal = np.array([start[0], start[1] - 0.4, start[2] - 0.1, 0.0, 1.0, 0.0, 0.0])
    # A 12 cm cube of points halfway: the straight path is blocked, so RRT-Connect samples.
    grid = np.linspace(-0.06, 0.06, 12)
    mid = (start + goal[:3]) / 2
    planner.update_point_cloud(np.array([mid + [a, b, c] for a in grid for b in grid for c in grid]))
    return planner, goal


def _plan(planner, goal):
    result = planner.plan_qpos_to_pose(goal, Q0, time_step=0.01, use_point_cloud=True, planning_time=1.0)
    assert result["status"] == "Success", result["status"]
    return np.asarray(result["position"])


def test_both_streams_are_reachable():
    assert seedable_streams() == dict(libc=True, ompl=True)


def test_same_seed_same_path_different_seeds_differ(planner_and_goal):
    planner, goal = planner_and_goal
    paths = {}
    for seed in (3, 11, 3, 11):
        seed_planning(seed)
        paths.setdefault(seed, []).append(_plan(planner, goal))
    for seed, (first, again) in paths.items():
        assert first.shape == again.shape and np.array_equal(first, again), f"seed {seed} planned two paths"
    a, b = paths[3][0], paths[11][0]
    assert a.shape != b.shape or not np.array_equal(a, b), "two seeds gave one path: the obstacle did not make RRT sample"


def test_unseeded_plans_depend_on_history(planner_and_goal):
    # Why seeding is needed: without it, the same query gives another path the next time.
    planner, goal = planner_and_goal
    seed_planning(5)
    paths = [_plan(planner, goal) for _ in range(3)]
    assert any(p.shape != paths[0].shape or not np.array_equal(p, paths[0]) for p in paths[1:])
