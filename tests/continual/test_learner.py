import json

import pytest
import torch

from imanip.continual import ContinualLearner, LearnerConfig, Scenario, preset
from imanip.continual.plugins import StageContext, make_teacher
from imanip.evaluation.offline import offline_evaluator
from imanip.training import TrainConfig
from imanip.models.factory import make_policy
from synthetic_data import synthetic_dataset


@pytest.fixture(scope="module")
def datasets():
    return {f"s{i}": synthetic_dataset(n=8, seed=i, skill=f"s{i}") for i in range(3)}


def _config(steps=4):
    return LearnerConfig(train=TrainConfig(steps=steps, batch_size=2, warmup_steps=1, checkpoint_every=1, progress=False),
                         stats_batch=4)


def _learner(datasets, out, method="imanip", steps=4):
    scenario = Scenario.parse("B1-2N1", ["s0", "s1", "s2"])
    return ContinualLearner(scenario, preset(method), datasets, offline_evaluator(datasets), out, _config(steps),
                            log=lambda *_: None)


def test_scenarios_and_impossible_specs():
    sc = Scenario.parse("B5-5N1", [f"k{i}" for i in range(10)])
    assert len(sc.stages) == 6 and sc.stages[1].new == ("k5",) and sc.stages[1].old == tuple(f"k{i}" for i in range(5))
    sc = Scenario.parse("B2-4N2", [f"k{i}" for i in range(10)])
    assert sc.stages[-1].learned == tuple(f"k{i}" for i in range(10))
    with pytest.raises(ValueError, match="needs 15 skills and the suite has 10"):
        Scenario.parse("B5-5N2", [f"k{i}" for i in range(10)])
    with pytest.raises(ValueError, match="form Bn-kNm"):
        Scenario.parse("5-5", ["a"])


@pytest.mark.parametrize("method", ["imanip", "finetune"] + [pytest.param(m, marks=pytest.mark.slow) for m in ("tib", "ewc", "lwf", "joint", "er", "heads", "imanip_heads")])
def test_two_stage_run_end_to_end(datasets, tmp_path, method):
    scenario = Scenario.parse("B1-1N1", ["s0", "s1"])
    learner = ContinualLearner(scenario, preset(method), datasets, offline_evaluator(datasets), tmp_path, _config(3),
                               log=lambda *_: None)
    doc = learner.run()
    assert [s["new"] for s in doc["stages"]] == [["s0"], ["s1"]]
    assert set(doc["stages"][1]["success"]) == {"s0", "s1"}
    assert all(0 <= v <= 1 for st in doc["stages"] for v in st["success"].values())
    assert json.loads((tmp_path / "results.json").read_text())["metrics"]["all"][1] is not None
    mem = doc["stages"][0]["memory"]
    if method in ("imanip", "imanip_heads", "tib", "er"):
        assert mem == {"s0": 2 * 4}  # two exemplars per keyframe index, four indices
    else:
        assert mem == {}
    if method in ("imanip", "imanip_heads", "heads"):
        assert doc["stages"][1]["trainable_params"] < doc["stages"][0]["trainable_params"]
    # every stage's policy is kept, data-only with its sidecar; the last is the final one
    from imanip.training.checkpoint import load_policy

    kept, ckpt = load_policy(tmp_path / "policies" / "stage_1.pt")
    assert ckpt["skills"] == ["s0", "s1"] and ckpt["stage"] == 1 and (tmp_path / "policies" / "stage_0.json").is_file()
    final = learner.module.policy.state_dict()
    assert all(torch.equal(v, final[k]) for k, v in kept.policy.state_dict().items())


@pytest.mark.slow
def test_killed_mid_stage_and_resumed_gives_the_same_results(datasets, tmp_path):
    full = _learner(datasets, tmp_path / "full").run()
    partial = _learner(datasets, tmp_path / "part")
    assert partial.run(stop_in_stage=(1, 2)) == {"stopped_at": (1, 2)}
    resumed = _learner(datasets, tmp_path / "part").run(resume=True)
    for a, b in zip(full["stages"], resumed["stages"]):
        assert a["success"] == b["success"] and a["final_loss"] == b["final_loss"]
    assert full["metrics"] == resumed["metrics"]


@pytest.mark.slow
def test_existing_run_is_not_overwritten(datasets, tmp_path):
    _learner(datasets, tmp_path, steps=2).run()
    with pytest.raises(ValueError, match="already holds a run"):
        _learner(datasets, tmp_path, steps=2).run()


def _grow_and_freeze(module, method, stage):
    """What the learner does to the model at the start of ``stage``."""
    ctx = StageContext(module=module, stage=stage, datasets={}, skill_ids={}, config=None, train=None, out=None)
    for p in method.plugins:
        p.grow(ctx)
    module.policy.freeze(list(module.policy.parameter_groups()), frozen=False)
    for p in method.plugins:
        p.freeze_parameters(ctx)


def test_frozen_groups_and_teacher_are_bit_identical_across_a_stage(datasets):
    from imanip.continual.scenario import Stage
    from imanip.objectives.action_loss import KeyframeActionLoss
    from imanip.objectives.distillation import DistillationLoss
    from imanip.training import KeyframeBatches, StageTrainer

    module = make_policy("cpu", seed=0)
    method = preset("imanip")
    _grow_and_freeze(module, method, Stage(0, ("s0",), ("s0",)))
    teacher = make_teacher(module)
    _grow_and_freeze(module, method, Stage(1, ("s1",), ("s0", "s1")))
    groups = module.policy.parameter_groups()
    frozen = {n: p.detach().clone() for g in ("encoder", "perceiver", "prompts_old") for n, p in groups[g]}
    trained = {n: p.detach().clone() for g in ("prompts", "perceiver_extensions", "decoder") for n, p in groups[g]}
    t_before = {k: v.clone() for k, v in teacher.policy.state_dict().items()}
    cfg = TrainConfig(steps=3, batch_size=2, warmup_steps=1, progress=False, checkpoint_every=0)
    StageTrainer(module, [KeyframeActionLoss(module), DistillationLoss(teacher, 0.01)],
                 KeyframeBatches.from_datasets([datasets["s1"]]), cfg).fit(resume=False)
    after = dict(module.policy.named_parameters())
    assert all(torch.equal(after[n], v) for n, v in frozen.items())
    assert any(not torch.equal(after[n], v) for n, v in trained.items())
    assert all(torch.equal(teacher.policy.state_dict()[k], v) for k, v in t_before.items())


def test_methods_can_start_from_a_trained_base_policy(datasets, tmp_path):
    from imanip.training.checkpoint import save_policy

    base = make_policy("cpu", seed=5)
    save_policy(base, tmp_path / "base.pt", skills=["s0"])
    scenario = Scenario.parse("B1-1N1", ["s0", "s1"])
    cfg = _config(2)
    cfg.base_policy, cfg.base_steps = str(tmp_path / "base.pt"), 0
    learner = ContinualLearner(scenario, preset("finetune"), datasets, offline_evaluator(datasets), tmp_path / "run",
                               cfg, log=lambda *_: None)
    doc = learner.run(resume=False, stop_in_stage=(1, 1))
    assert doc == {"stopped_at": (1, 1)}
    state = torch.load(tmp_path / "run" / "run.pt", weights_only=True)
    assert state["results"][0]["steps"] == 0 and state["results"][0]["final_loss"] is None
    loaded = state["policy"]["state_dict"]
    assert all(torch.equal(loaded[k], v) for k, v in base.policy.state_dict().items()), "stage 0 kept the base weights"
    grown = make_policy("cpu", seed=5)
    grown.add_prompts(["x"])
    save_policy(grown, tmp_path / "grown.pt")
    cfg.base_policy = str(tmp_path / "grown.pt")
    with pytest.raises(ValueError, match="already grown"):
        ContinualLearner(scenario, preset("finetune"), datasets, offline_evaluator(datasets), tmp_path / "run2",
                         cfg, log=lambda *_: None).run()
    save_policy(base, tmp_path / "other.pt", skills=["s1"])
    cfg.base_policy = str(tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"trained on skills \['s1'\], but the scenario's base stage is \['s0'\]"):
        ContinualLearner(scenario, preset("finetune"), datasets, offline_evaluator(datasets), tmp_path / "run3",
                         cfg, log=lambda *_: None).run()


def _run_state(out):
    from imanip.files import load_tensors

    doc = json.loads((out / "results.json").read_text())
    for stage in doc["stages"]:
        stage.pop("seconds")
        stage.pop("eval_seconds")
    return doc, load_tensors(out / "run.pt")["policy"]["state_dict"]


@pytest.mark.slow
def test_sigkill_at_a_random_moment_in_each_stage_then_resume_is_exact(tmp_path):
    """A real process, killed with SIGKILL at a random moment of each stage (training,
    selection, evaluation or saving), resumed: the same results and bit-identical weights."""
    import random
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    worker = [sys.executable, str(Path(__file__).with_name("kill_worker.py"))]
    subprocess.run(worker + [str(tmp_path / "full")], check=True, timeout=600)
    reference, weights = _run_state(tmp_path / "full")
    rng = random.Random()
    # Stage 0: after its first checkpoint. Stage 1: just after run.pt records stage 0, which
    # is where the new prompts and W_Q/W_K columns are drawn and no stage-1 checkpoint exists.
    for stage, marker, delay in ((0, "stage_0/trainer.pt", 1.5), (1, "run.pt", 0.5)):
        out = tmp_path / f"killed_in_{stage}"
        proc = subprocess.Popen(worker + [str(out)])
        deadline = time.time() + 300
        while not (out / marker).exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, delay))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        subprocess.run(worker + [str(out)], check=True, timeout=600)
        doc, got = _run_state(out)
        assert doc == reference, f"killed in stage {stage}: results differ"
        assert all(torch.equal(got[k], v) for k, v in weights.items()), f"killed in stage {stage}: weights differ"


class _RecordingLogger:
    def __init__(self):
        self.scalars, self.hparams = [], None

    def log_scalar(self, name, value, step=None):
        self.scalars.append((name, step, value))

    def log_hparams(self, cfg):
        self.hparams = cfg


@pytest.mark.slow
def test_every_continual_metric_reaches_the_logger_even_at_a_tiny_budget(datasets, tmp_path):
    logger = _RecordingLogger()
    scenario = Scenario.parse("B1-1N1", ["s0", "s1"])
    cfg = _config(3)
    cfg.train.log_every = 25  # more than the stage's steps: the last step is logged anyway
    doc = ContinualLearner(scenario, preset("imanip"), datasets, offline_evaluator(datasets), tmp_path, cfg,
                           logger=logger, log=lambda *_: None).run()
    got = {(name, step): value for name, step, value in logger.scalars}
    assert ("stage0/loss", 3) in got and ("stage1/loss", 3) in got
    assert got[("success/s0", 1)] == doc["stages"][1]["success"]["s0"]
    assert got[("continual/all", 1)] == pytest.approx(doc["metrics"]["all"][1])
    assert got[("summary/avg_all", 1)] == pytest.approx(doc["metrics"]["avg_all"])
    assert ("cost/trainable_params", 1) in got
    assert logger.hparams["method.selector"] == "temporal" and logger.hparams["scenario"] == "B1-1N1"


@pytest.mark.parametrize("method, term", [("lwf", "loss_lwf"), pytest.param("ewc", "loss_ewc", marks=pytest.mark.slow),
                                          pytest.param("tib", "loss_distill", marks=pytest.mark.slow)])
def test_a_methods_regulariser_is_trained_from_the_first_incremental_stage(datasets, tmp_path, method, term):
    logger = _RecordingLogger()
    scenario = Scenario.parse("B1-1N1", ["s0", "s1"])
    ContinualLearner(scenario, preset(method), datasets, offline_evaluator(datasets), tmp_path, _config(3),
                     logger=logger, log=lambda *_: None).run()
    names = {name for name, _, _ in logger.scalars}
    assert f"stage0/{term}" not in names, "nothing to regularise towards in the base stage"
    assert f"stage1/{term}" in names, f"{method} trained stage 1 without its {term}"


def test_the_stage_loss_trains_on_the_configured_soft_targets(datasets, tmp_path, monkeypatch):
    import imanip.training.stage as stage_module
    from imanip.objectives import KeyframeActionLoss

    built = []

    class Spy(KeyframeActionLoss):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            built.append((self.trans_sigma, self.rot_sigma))

    monkeypatch.setattr(stage_module, "KeyframeActionLoss", Spy)
    train = TrainConfig(steps=2, batch_size=2, warmup_steps=1, checkpoint_every=1, progress=False,
                        trans_sigma=1.5, rot_sigma=0.5)
    scenario = Scenario.parse("B1-1N1", ["s0", "s1"])
    ContinualLearner(scenario, preset("finetune"), datasets, offline_evaluator(datasets), tmp_path,
                     LearnerConfig(train=train, stats_batch=4), log=lambda *_: None).run()
    assert built == [(1.5, 0.5), (1.5, 0.5)]  # one stage loss per stage


def test_a_run_stops_at_a_stage_boundary_and_resumes_from_there(datasets, tmp_path):
    from imanip.continual.learner import ContinualLearner as CL

    first = _learner(datasets, tmp_path, method="finetune", steps=2).run(stop_after_stage=1)
    assert first["stopped_after_stage"] == 1 and len(first["stages"]) == 2
    done = json.loads((tmp_path / "run.json").read_text())
    assert done["completed"] == 2
    rest = _learner(datasets, tmp_path, method="finetune", steps=2).run(resume=True)
    assert "stopped_after_stage" not in rest and len(rest["stages"]) == 3
    assert rest["stages"][:2] == first["stages"]
    with pytest.raises(ValueError, match=r"stop_after_stage must name a stage in 0\.\.2, got 3"):
        CL(Scenario.parse("B1-2N1", ["s0", "s1", "s2"]), preset("finetune"), datasets, offline_evaluator(datasets),
           tmp_path / "other", _config(2), log=lambda *_: None).run(stop_after_stage=3)


def test_resuming_under_other_settings_is_refused_naming_the_keys(datasets, tmp_path):
    _learner(datasets, tmp_path, method="finetune", steps=2).run(stop_after_stage=0)
    with pytest.raises(ValueError, match=r"Differs: train\.steps: 2 -> 3"):
        _learner(datasets, tmp_path, method="finetune", steps=3).run(resume=True)
    scenario = Scenario.parse("B1-2N1", ["s0", "s2", "s1"])
    other_order = ContinualLearner(scenario, preset("finetune"), datasets, offline_evaluator(datasets), tmp_path,
                                   _config(2), log=lambda *_: None, settings=dict(episodes=25))
    with pytest.raises(ValueError) as err:
        other_order.run(resume=True)
    # the scenario string is the same; the order and the caller's settings are named
    assert 'skills: ["s0", "s1", "s2"] -> ["s0", "s2", "s1"]' in str(err.value)
    assert "experiment.episodes: (unset) -> 25" in str(err.value)
    # what only changes reporting may differ
    quiet = _config(2)
    quiet.train.log_every, quiet.train.progress = 1000, True
    ContinualLearner(Scenario.parse("B1-2N1", ["s0", "s1", "s2"]), preset("finetune"), datasets,
                     offline_evaluator(datasets), tmp_path, quiet, log=lambda *_: None).run(resume=True)


def test_per_episode_outcomes_are_kept_in_each_stage(datasets, tmp_path):
    calls = []

    def evaluate(module, skills):
        calls.append(list(skills))
        # one skill answers with its episodes, the other with a bare rate
        return {s: (dict(success=0.5, per_episode=[True, False], per_episode_seed=[7, 8],
                         per_episode_variation=[0, 1], per_episode_keyframes=[3, 25],
                         per_episode_reason=[None, "looping"]) if s == "s0" else 0.25) for s in skills}

    scenario = Scenario.parse("B1-1N1", ["s0", "s1"])
    doc = ContinualLearner(scenario, preset("finetune"), datasets, evaluate, tmp_path, _config(2),
                           log=lambda *_: None).run()
    assert calls == [["s0"], ["s0", "s1"]]
    last = doc["stages"][1]
    assert last["success"] == {"s0": 0.5, "s1": 0.25}
    assert last["outcomes"] == {"s0": dict(seed=[7, 8], variation=[0, 1], success=[True, False], keyframes=[3, 25],
                                           reason=[None, "looping"])}
    assert json.loads((tmp_path / "results.json").read_text())["stages"][1]["outcomes"]["s0"]["seed"] == [7, 8]


def test_a_base_policy_is_known_by_its_bytes_not_its_path(tmp_path):
    from imanip.continual.settings import run_settings

    a, b = tmp_path / "a.pt", tmp_path / "moved.pt"
    a.write_bytes(b"same bytes")
    b.write_bytes(b"same bytes")
    one = run_settings(["s0"], LearnerConfig(base_policy=str(a)))
    assert one["base_policy"].startswith("sha256:")
    assert one == run_settings(["s0"], LearnerConfig(base_policy=str(b)))
    b.write_bytes(b"other bytes")
    assert one != run_settings(["s0"], LearnerConfig(base_policy=str(b)))


def test_a_finetune_runs_stage_policy_is_another_runs_base(datasets, tmp_path):
    scenario = Scenario.parse("B1-1N1", ["s0", "s1"])
    ContinualLearner(scenario, preset("finetune"), datasets, offline_evaluator(datasets), tmp_path / "ft", _config(2),
                     log=lambda *_: None).run(stop_after_stage=0)
    stage0 = tmp_path / "ft" / "policies" / "stage_0.pt"
    cfg = _config(2)
    cfg.base_policy, cfg.base_steps = str(stage0), 0
    doc = ContinualLearner(scenario, preset("imanip"), datasets, offline_evaluator(datasets), tmp_path / "im", cfg,
                           log=lambda *_: None).run()
    assert [s["steps"] for s in doc["stages"]] == [0, 2]
    # and the grown stage-0 policy of iManip is refused, naming what can be used instead
    cfg.base_policy = str(tmp_path / "im" / "policies" / "stage_0.pt")
    with pytest.raises(ValueError, match=r"already grown .* policies/stage_0\.pt"):
        ContinualLearner(scenario, preset("imanip"), datasets, offline_evaluator(datasets), tmp_path / "im2", cfg,
                         log=lambda *_: None).run()


def test_a_stage_records_what_its_evaluation_read_from_the_cache_and_how_long_it_took(datasets, tmp_path):
    offline = offline_evaluator(datasets)

    def evaluate(module, skills, **_):  # s0's answer read back, as sim_evaluator marks it
        return {s: dict(success=float(r), cached=True) if s == "s0" else r for s, r in offline(module, skills).items()}

    scenario = Scenario.parse("B1-1N1", ["s0", "s1"])
    doc = ContinualLearner(scenario, preset("finetune"), datasets, evaluate, tmp_path, _config(2),
                           log=lambda *_: None).run()
    assert [st.get("cached") for st in doc["stages"]] == [["s0"], ["s0"]]
    assert all(0 <= st["eval_seconds"] <= st["seconds"] for st in doc["stages"])
