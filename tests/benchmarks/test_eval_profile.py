"""benchmarks/eval_profile.py: an evaluation episode's seconds, split by stage."""

import json

import pytest
from benchmark_scripts import load_benchmark


@pytest.mark.slow
@pytest.mark.sim
def test_splits_the_episodes_seconds_by_stage(simulator, tmp_path, capsys):
    from imanip.training.checkpoint import save_policy
    from imanip.models.factory import make_policy

    path = save_policy(make_policy("cpu", seed=0), tmp_path / "policy.pt", skills=["open_drawer"])
    bench = load_benchmark("eval_profile")
    assert bench.main([str(path), "--skills", "open_drawer", "--episodes", "1", "--max-keyframes", "2"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    (episode,) = out["episodes"]["open_drawer"]
    assert 1 <= episode["keyframes"] <= 2 and out["keyframes"] == episode["keyframes"]
    seconds = out["seconds"]
    # every prediction runs the policy and every observation renders: both inside the episode
    assert 0 < seconds["policy_forward"] < seconds["episode"] and 0 < seconds["render"] < seconds["episode"]
    assert seconds["control_steps"] <= seconds["move"] <= seconds["episode"]
    assert all(0.0 <= v <= 1.0 for v in out["share"].values())
