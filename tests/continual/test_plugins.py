"""A method is a list of plugins: a new one is defined here, in the test alone, and run end to end."""

from dataclasses import dataclass
from typing import ClassVar

import pytest
from tensordict import TensorDict
from torchrl.objectives import LossModule

from imanip.continual import ContinualLearner, LearnerConfig, Method, Plugin, Replay, Scenario, preset
from imanip.evaluation.offline import offline_evaluator
from imanip.training import TrainConfig
from synthetic_data import synthetic_dataset



class _Anchor(LossModule):
    def __init__(self, module, start, weight):
        super().__init__()
        self._module, self.start, self.weight = [module], start, weight

    def forward(self, td):
        loss = sum(((p - self.start[n]) ** 2).sum() for n, p in self._module[0].policy.decoder.named_parameters())
        return TensorDict({"loss_anchor": self.weight * loss}, [])


@dataclass
class AnchorToStageStart(Plugin):
    """L2 pull of the decoder towards its weights at the start of each incremental stage."""

    kind: ClassVar[str] = "anchor"
    main_option: ClassVar[str] = "anchor_weight"
    anchor_weight: float = 0.5

    def start(self, config):
        self.stages_anchored = 0

    def before_stage(self, ctx):
        self.snapshot = {n: p.detach().clone() for n, p in ctx.module.policy.decoder.named_parameters()}

    def losses(self, ctx):
        if ctx.stage.index == 0:
            return []
        self.stages_anchored += 1
        return [_Anchor(ctx.module, self.snapshot, self.anchor_weight)]

    def stage_record(self, ctx):
        return dict(stages_anchored=self.stages_anchored)

    def save(self, run_dir, completed):
        return dict(stages_anchored=self.stages_anchored)

    def load(self, run_dir, state):
        self.stages_anchored = state["stages_anchored"]


class _Logger:
    def __init__(self):
        self.names = set()

    def log_scalar(self, name, value, step=None):
        self.names.add(name)


@pytest.fixture(scope="module")
def datasets():
    return {f"s{i}": synthetic_dataset(n=8, seed=i, skill=f"s{i}") for i in range(3)}


def _learner(datasets, out, method, logger=None):
    cfg = LearnerConfig(train=TrainConfig(steps=2, batch_size=2, warmup_steps=1, checkpoint_every=1, progress=False),
                        stats_batch=4)
    return ContinualLearner(Scenario.parse("B1-1N1", ["s0", "s1"]), method, datasets,
                            offline_evaluator(datasets), out, cfg, logger=logger, log=lambda *_: None)


@pytest.mark.slow
def test_a_method_defined_outside_the_library_runs_end_to_end_and_resumes(datasets, tmp_path):
    method = Method("anchored_er", (Replay("random", per_keyframe=1), AnchorToStageStart(0.5)))
    logger = _Logger()
    doc = _learner(datasets, tmp_path / "full", method, logger).run()
    assert [s["stages_anchored"] for s in doc["stages"]] == [0, 1]
    assert doc["stages"][0]["memory"] == {"s0": 4}  # one exemplar per keyframe index, four indices
    assert "stage1/loss_anchor" in logger.names and "stage0/loss_anchor" not in logger.names

    partial = _learner(datasets, tmp_path / "part", method)
    assert partial.run(stop_in_stage=(1, 1)) == {"stopped_at": (1, 1)}
    resumed = _learner(datasets, tmp_path / "part", method).run(resume=True)
    assert [s["stages_anchored"] for s in resumed["stages"]] == [0, 1], "the plugin's state came back"
    assert [s["success"] for s in resumed["stages"]] == [s["success"] for s in doc["stages"]]

    other = method.configure(anchor_weight=0.1)
    with pytest.raises(ValueError, match="not anchored_er"):
        _learner(datasets, tmp_path / "full", other).run(resume=True)


def test_options_are_set_by_name_and_main_options_switch_plugins():
    m = preset("imanip")
    assert [p.kind for p in m.plugins] == ["replay", "prompts", "extension", "freeze", "distillation"]
    assert m.configure(selector="herding").option("selector") == "herding"
    assert m.configure(distill_weight=0).plugin("distillation") is None
    assert m.configure(selector=None).plugin("replay") is None
    added = preset("finetune").configure(selector="herding", per_keyframe=3)
    assert added.plugin("replay") == Replay("herding", per_keyframe=3)
    assert preset("imanip").configure(freeze="none").plugin("freeze") is None
    with pytest.raises(ValueError, match="belongs to the replay plugin.*selector="):
        preset("finetune").configure(per_keyframe=3)
    with pytest.raises(ValueError, match="unknown option 'selektor'.*selector"):
        m.configure(selektor="herding")
    with pytest.raises(ValueError, match=r"plugin\(s\) \['replay'\] given twice"):
        Method("x", (Replay(), Replay("random")))
    assert m.spec()["plugins"][0] == dict(kind="replay", selector="temporal", per_keyframe=2, memory_fraction=0.5,
                                         pool="all", stage_rules=True)


def test_instruction_contrast_is_a_method_option_over_the_learned_skills_instructions(tmp_path):
    from imanip.continual.plugins import InstructionContrast, StageContext
    from imanip.continual.scenario import Stage
    from imanip.objectives import InstructionContrastLoss
    from imanip.models.factory import make_policy

    m = preset("finetune").configure(contrast_weight=0.5)
    assert m.plugin("instruction_contrast") == InstructionContrast(0.5)
    assert m.configure(contrast_samples=4).option("contrast_samples") == 4
    assert m.configure(contrast_weight=0).plugin("instruction_contrast") is None
    with pytest.raises(ValueError, match="contrast_samples must be >= 1"):
        InstructionContrast(contrast_samples=0)

    two = synthetic_dataset(n=8, seed=0, skill="tap")
    two.data["episode"] = two.data["episode"] + (two.data["keyframe_idx"] >= 2).long()
    two.meta["instructions"] = ["turn left tap", "turn right tap"]
    one = synthetic_dataset(n=8, seed=1, skill="jar")
    notes = []

    def ctx(stage):
        return StageContext(module=make_policy("cpu"), stage=stage, datasets={"tap": two, "jar": one},
                            skill_ids={"jar": 0, "tap": 1}, config=None,
                            train=TrainConfig(steps=1, trans_sigma=1.0, seed=3), out=tmp_path, log=notes.append)

    plugin = InstructionContrast(0.5, contrast_samples=1)
    assert plugin.losses(ctx(Stage(0, ("jar",), ("jar",)))) == [] and "contrast off" in notes[-1]
    (loss,) = plugin.losses(ctx(Stage(1, ("tap",), ("jar", "tap"))))
    assert isinstance(loss, InstructionContrastLoss)
    assert loss.alternatives["turn left tap"] == ["turn right tap"] and loss.alternatives["do the jar task"] == []
    assert (loss.weight, loss.samples, loss.trans_sigma) == (0.5, 1, 1.0)
