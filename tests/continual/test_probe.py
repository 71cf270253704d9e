import pytest
import torch

from imanip.continual import ContinualLearner, LearnerConfig, Scenario, preset
from imanip.continual.methods import Method
from imanip.continual.probe import StageProbe, relative_drift
from imanip.evaluation.offline import offline_evaluator
from imanip.training import TrainConfig
from synthetic_data import synthetic_dataset


@pytest.fixture(scope="module")
def datasets():
    return {f"s{i}": synthetic_dataset(n=8, seed=i, skill=f"s{i}") for i in range(2)}


def _run(datasets, out, method, probe=None, steps=4, **train):
    cfg = LearnerConfig(train=TrainConfig(steps=steps, batch_size=2, warmup_steps=1, checkpoint_every=1, progress=False,
                                          **train),
                        stats_batch=4)
    if probe is not None:
        method = Method(method.name, method.plugins + (probe,))
    learner = ContinualLearner(Scenario.parse("B1-1N1", ["s0", "s1"]), method, datasets, offline_evaluator(datasets),
                               out, cfg, log=lambda *_: None)
    doc = learner.run()
    return learner, doc


def test_probe_reports_every_learned_skill_drift_and_replay_share(datasets, tmp_path):
    rows = []
    probe = StageProbe(at=(0, 2), log_every=2).watch({"held": datasets}, emit=rows.append)
    learner, _ = _run(datasets, tmp_path, preset("imanip"), probe)
    evals = [r["eval"] for r in rows if "eval" in r and r["eval"]["stage"] == 1]
    assert [e["step"] for e in evals] == [0, 2, 4]
    # the old skill is matched beside the new one, at every evaluation
    assert all(set(e["held"]) == {"s0", "s1"} for e in evals)
    assert all(0.0 <= e["held"][s]["all"] <= 1.0 for e in evals for s in e["held"])
    # frozen groups stay where the base left them; trained ones move; grown ones have a norm
    drift = evals[-1]["drift"]
    assert drift["encoder"]["relative"] == 0.0 and drift["perceiver"]["relative"] == 0.0
    assert drift["decoder"]["relative"] > 0.0
    assert "grown_norm" in drift["perceiver_extensions"]
    assert evals[0]["drift"]["decoder"]["relative"] == 0.0
    curves = [r["curve"] for r in rows if "curve" in r and r["curve"]["stage"] == 1]
    assert [c["step"] for c in curves] == [2, 4]
    # replay: half of each batch of two comes from the memory of the old skill
    assert all(c["replay_share"] == 0.5 for c in curves)
    assert all("loss_distill" in c for c in curves)


def test_probe_changes_nothing_the_stage_learns(datasets, tmp_path):
    _, plain = _run(datasets, tmp_path / "plain", preset("imanip"))
    probe = StageProbe(at=(0, 1, 2, 3), log_every=1).watch({"held": datasets}, emit=lambda row: None)
    learner, probed = _run(datasets, tmp_path / "probed", preset("imanip"), probe)
    for a, b in zip(plain["stages"], probed["stages"]):
        assert a["success"] == b["success"] and a["final_loss"] == b["final_loss"]


def test_under_weight_averaging_the_probe_measures_what_the_stage_ends_on(datasets, tmp_path):
    rows = []
    probe = StageProbe(at=(0, 2), log_every=2).watch({"held": datasets}, emit=rows.append)
    learner, _ = _run(datasets, tmp_path, preset("finetune"), probe, ema_decay=0.5)
    last = [r["eval"] for r in rows if "eval" in r and r["eval"]["stage"] == 1][-1]
    # the module ends the stage on the average; the last evaluation's drift is that model's
    used = next(p for p in learner.plugins if isinstance(p, StageProbe))
    ended = relative_drift(learner.module.policy, used._start)
    assert last["drift"]["decoder"]["relative"] == pytest.approx(ended["decoder"]["relative"], rel=1e-6)
    assert last["drift"]["decoder"]["relative"] > 0.0


def test_finetune_shows_no_replay(datasets, tmp_path):
    rows = []
    _run(datasets, tmp_path, preset("finetune"), StageProbe(at=(), log_every=4).watch({}, emit=rows.append))
    stage1 = [r["curve"] for r in rows if "curve" in r and r["curve"]["stage"] == 1]
    assert stage1 and stage1[-1]["replay_share"] == 0.0


def test_relative_drift_of_a_moved_parameter():
    lin = torch.nn.Linear(2, 2)

    class P(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.decoder = torch.nn.Sequential(lin)

        def parameter_groups(self):
            return {"decoder": list(self.named_parameters())}

    p = P()
    start = {n: t.detach().clone() for n, t in p.named_parameters()}
    with torch.no_grad():
        for t in p.parameters():
            t.mul_(2.0)
    assert relative_drift(p, start)["decoder"]["relative"] == pytest.approx(1.0)


def test_probe_options_are_checked():
    with pytest.raises(ValueError, match="log_every"):
        StageProbe(log_every=0)
    with pytest.raises(ValueError, match=">= 0"):
        StageProbe(at=(-1,))
