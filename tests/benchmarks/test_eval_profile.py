"""benchmarks/eval_profile.py (an evaluation episode's seconds, split by stage) and
benchmarks/worker_cpu.py (the cores an evaluation process uses, with and without the BLAS limit)."""

import json

import pytest
from benchmark_scripts import load_benchmark


@pytest.fixture
def untrained_policy(tmp_path):
    from imanip.training.checkpoint import save_policy
    from imanip.models.factory import make_policy

    return save_policy(make_policy("cpu", seed=0), tmp_path / "policy.pt", skills=["open_drawer"])


def _printed(name: str, args: list, capsys) -> dict:
    """benchmarks/<name>.py run on ``args``: the JSON object it printed last."""
    assert load_benchmark(name).main(args) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.sim
def test_splits_the_episodes_seconds_by_stage(simulator, untrained_policy, capsys):
    out = _printed("eval_profile", [str(untrained_policy), "--skills", "open_drawer", "--episodes", "1",
                                    "--max-keyframes", "2"], capsys)
    (episode,) = out["episodes"]["open_drawer"]
    assert 1 <= episode["keyframes"] <= 2 and out["keyframes"] == episode["keyframes"]
    seconds = out["seconds"]
    # every prediction runs the policy and every observation renders: both inside the episode
    assert 0 < seconds["policy_forward"] < seconds["episode"] and 0 < seconds["render"] < seconds["episode"]
    assert seconds["control_steps"] <= seconds["move"] <= seconds["episode"]
    assert all(0.0 <= v <= 1.0 for v in out["share"].values())


@pytest.mark.slow
@pytest.mark.sim
def test_worker_cpu_times_the_same_episodes_with_and_without_the_blas_limit(simulator, untrained_policy, capsys):
    out = _printed("worker_cpu", [str(untrained_policy), "--skill", "open_drawer", "--episodes", "1",
                                  "--max-keyframes", "2"], capsys)
    assert set(out["runs"]) == {"blas_default", "blas_one_thread"} and out["blas_pools"]
    for run in out["runs"].values():
        assert run["wall_s"] > 0 and run["cpu_s"] > 0 and len(run["outcomes"]) == 1
    assert all(1 <= n <= 2 for run in out["runs"].values() for n in run["keyframes"])
