import numpy as np
import pytest

from imanip.envs.geometry import axis_angle_quat, quat_multiply

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def executor(simulator):
    import gymnasium as gym

    import mani_skill.envs  # noqa: F401
    from imanip.envs import KeyframeExecutor

    env = gym.make("PickCube-v1", obs_mode="state", sim_backend="physx_cpu", control_mode="pd_joint_pos")
    env.reset(seed=0)
    ex = KeyframeExecutor(env.unwrapped)
    ex.reset()
    yield ex
    env.close()


def _random_pose(rng):
    p = rng.uniform([-0.2, -0.25, 0.05], [0.2, 0.25, 0.35])
    down = np.array([0.0, 1.0, 0.0, 0.0])
    q = quat_multiply(axis_angle_quat([0, 0, 1], rng.uniform(-np.pi / 2, np.pi / 2)), down)
    tilt_axis = np.append(rng.normal(size=2), 0.0)
    q = quat_multiply(axis_angle_quat(tilt_axis, rng.uniform(0, np.radians(25))), q)
    return p, q


@pytest.mark.slow
def test_reaches_random_reachable_poses(executor):
    rng = np.random.default_rng(0)
    results = []
    while len(results) < 20:
        p, q = _random_pose(rng)
        if executor.inverse_kinematics(p, q)[0] is None:
            continue  # not reachable: not part of this test
        r = executor.move_to(p, q, gripper_open=bool(rng.integers(2)))
        results.append(r)
        assert r.reached, r
        assert r.position_error < 0.005 and r.rotation_error_deg < 5.0, r
    assert all(r.steps > 0 for r in results)


def test_unreachable_pose_is_reported_and_robot_stays(executor):
    before = executor.qpos().copy()
    r = executor.move_to([1.5, 0.0, 0.3], [0.0, 1.0, 0.0, 0.0])
    assert not r.reached and r.status.startswith("unreachable")
    assert r.steps == 0
    np.testing.assert_allclose(executor.qpos(), before, atol=1e-4)


def test_gripper_opens_and_closes(executor):
    p, q = executor.tcp_pose()
    executor.move_to(p, q, gripper_open=False)
    closed = executor.qpos()[-2:].sum()
    executor.move_to(p, q, gripper_open=True)
    opened = executor.qpos()[-2:].sum()
    assert opened > closed + 0.03


def _libc_rand():
    import ctypes
    import ctypes.util

    return ctypes.CDLL(ctypes.util.find_library("c")).rand


@pytest.mark.parametrize("near", [True, False])
def test_nearest_ik_keeps_mplibs_nearest_solution_and_random_stream(executor, near):
    from imanip.envs.executor import nearest_ik
    from imanip.envs.planning_seed import seed_planning

    planner, idx = executor.planner, executor.planner.move_group_joint_indices
    rng, rand = np.random.default_rng(1), _libc_rand()
    p0, q0 = executor.tcp_pose()
    shortcuts = 0

    class CountedSolves:  # the planner's kinematics model, counting the IK solves made through it
        def __init__(self, model):
            self.model, self.solves = model, 0

        def compute_IK_CLIK(self, *args):
            self.solves += 1
            return self.model.compute_IK_CLIK(*args)

        def __getattr__(self, name):
            return getattr(self.model, name)
    for trial in range(12):
        if near:  # the executor's last correction: a few millimetres from where the path ended
            p, q = p0 + rng.normal(scale=0.003, size=3), q0
        else:
            p, q = _random_pose(rng)
        goal = planner.transform_goal_to_wrt_base(np.concatenate([p, q]))
        seed = executor.qpos()
        outcomes = []
        counted = CountedSolves(planner.pinocchio_model)
        for solve in (lambda: planner.IK(goal.copy(), seed.copy()), lambda: nearest_ik(planner, goal.copy(), seed.copy())):
            seed_planning(trial)
            planner.pinocchio_model, counted.solves = counted, 0
            try:
                status, solutions = solve()
            finally:
                planner.pinocchio_model = counted.model
            best = min(solutions, key=lambda s: float(np.linalg.norm(s[idx] - seed[idx]))) if solutions else None
            outcomes.append((status, best, rand(), counted.solves))
        (status_a, best_a, next_a, solves_a), (status_b, best_b, next_b, solves_b) = outcomes
        assert status_a == status_b and next_a == next_b and solves_a == 20
        if best_a is None:
            assert best_b is None
        else:
            np.testing.assert_array_equal(best_a, best_b)
        shortcuts += solves_b == 1
    if near:
        assert shortcuts == 12  # the case the shortcut is for: one solve instead of twenty
