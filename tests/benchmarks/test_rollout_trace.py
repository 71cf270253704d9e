"""benchmarks/rollout_trace.py: closed-loop predictions beside the expert's waypoints."""

import json

import pytest
from benchmark_scripts import load_benchmark


def _bench():
    return load_benchmark("rollout_trace")


def test_failures_are_told_apart_by_whose_path_they_follow():
    kind = _bench().failure_kind
    near = dict(waypoint_distance_m=0.02)
    on_other = dict(waypoint_distance_m=0.20, other_distance_m=0.01)
    nowhere = dict(waypoint_distance_m=0.20, other_distance_m=0.18)
    assert kind([near, near], far=0.10, near=0.04) == "on_path"
    assert kind([near, on_other, on_other, nowhere], far=0.10, near=0.04) == "other_object"
    assert kind([on_other, nowhere, nowhere], far=0.10, near=0.04) == "off_path"
    # a far prediction without the other variations measured is never "the other object"
    assert kind([dict(waypoint_distance_m=0.20)], far=0.10, near=0.04) == "off_path"


@pytest.mark.slow
@pytest.mark.sim
def test_an_untrained_policy_is_traced_against_every_variation(simulator, tmp_path, capsys):
    from imanip.training.checkpoint import save_policy
    from imanip.models.factory import make_policy

    path = save_policy(make_policy("cpu", seed=0), tmp_path / "policy.pt", skills=["turn_tap"])
    assert _bench().main([str(path), "--skill", "turn_tap", "--episodes", "1", "--max-keyframes", "3",
                          "--other-variations"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines() if line.startswith("{")]
    episode, summary = lines[-2], lines[-1]["summary"]
    assert summary["episodes"] == 1 and summary["success"] == int(episode["success"])
    assert summary["ended"] == {episode["ended"]: 1}
    for step in episode["keyframes"]:
        # measured against the other tap's expert wherever it strays from its own
        assert ("other_distance_m" in step) == (step["waypoint_distance_m"] > 0.10)
    assert any("other_distance_m" in step for step in episode["keyframes"]), "an untrained policy strays"
    if not episode["success"]:
        assert summary["failures"] == {episode["failure"]: 1}
