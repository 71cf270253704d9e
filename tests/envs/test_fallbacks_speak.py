"""What used to fail silently now says so: a missing planning stream warns, a planner bug is
raised rather than read as an unreachable keyframe, and a suite without its instructions warns."""

from types import SimpleNamespace

import numpy as np
import pytest

import imanip.envs.planning_seed as planning_seed
from imanip.envs.executor import KeyframeExecutor


@pytest.fixture
def unseedable(monkeypatch):
    planning_seed._warn_unseedable.cache_clear()
    yield monkeypatch
    planning_seed._warn_unseedable.cache_clear()


def test_a_missing_planning_stream_is_named_once(unseedable):
    unseedable.setattr(planning_seed, "_libc_srand", lambda: None)
    with pytest.warns(RuntimeWarning, match="srand.*not found.*number of workers"):
        planning_seed.seed_planning(3)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        planning_seed.seed_planning(4)  # once per process, not at every reset
    unseedable.setattr(planning_seed, "_ompl_set_seed", lambda: None)
    with pytest.warns(RuntimeWarning, match="OMPL's RNG::setSeed"):
        planning_seed.seed_planning(5)


class _Planner:
    """A stand-in for mplib's planner whose screw motion raises ``error``."""

    def __init__(self, error):
        self.error = error

    def plan_screw(self, *args, **kwargs):
        raise self.error

    def plan_qpos_to_pose(self, *args, **kwargs):
        return {"status": "RRT Failed. Timeout"}


def _executor(error, planner="auto"):
    robot = SimpleNamespace(get_qpos=lambda: np.zeros((1, 9)))
    env = SimpleNamespace(num_envs=1, control_mode="pd_joint_pos", control_timestep=0.05,
                          agent=SimpleNamespace(robot=robot))
    ex = KeyframeExecutor(env, planner=planner)
    ex._planner, ex._planner_for = _Planner(error), robot
    return ex


def test_a_planning_failure_is_an_outcome_and_a_bug_is_raised():
    # mplib reports a failed plan with a bare RuntimeError: one reason among the attempts
    path, reason = _executor(RuntimeError("toppra failed")).plan([0.3, 0.0, 0.2], [0, 1, 0, 0])
    assert path is None and "screw: toppra failed" in reason and "rrt: RRT Failed. Timeout" in reason
    # anything else is a bug in our code or a broken install, not an unreachable keyframe
    with pytest.raises(TypeError, match="bad argument"):
        _executor(TypeError("bad argument")).plan([0.3, 0.0, 0.2], [0, 1, 0, 0])


def test_a_timed_out_search_is_counted_as_decided_by_the_clock():
    ex = _executor(RuntimeError("no screw"), planner="rrt")
    ex.plan([0.3, 0.0, 0.2], [0, 1, 0, 0])
    assert (ex.rrt_searches, ex.clock_decided) == (1, 1)
    ex.reset()  # every episode counts its own
    assert (ex.rrt_searches, ex.clock_decided) == (0, 0)


def test_heads_without_the_suite_route_by_the_demos_and_say_so(monkeypatch):
    import imanip.registry as registry
    from imanip.continual.plugins.heads import skill_instructions

    def broken():
        raise ValueError("skill suite package 'envs' cannot be imported (boom)")

    monkeypatch.setattr(registry, "skills", broken)
    dataset = SimpleNamespace(meta={"instructions": ["slide the red block"]})
    with pytest.warns(RuntimeWarning, match="slide_block: the suite's instructions are unavailable.*1 instructions"):
        assert skill_instructions("slide_block", dataset) == ["slide the red block"]
