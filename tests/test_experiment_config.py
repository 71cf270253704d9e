"""An experiment's settings are a typed dataclass, checked when given."""

import pytest

from imanip.continual.plugins import InstructionContrast
from imanip.experiment import method_from
from imanip.experiment_config import EXPERIMENT_KEYS, ExperimentConfig, coerce


@pytest.mark.parametrize("change, message", [
    (dict(methods=["imanp"]), r"methods \['imanp'\].*imanip"),
    (dict(selector="herd"), "selector 'herd'.*herding"),
    (dict(freeze="all"), "unknown freezing policy"),
    (dict(logger="mlflow"), "logger 'mlflow'.*tensorboard"),
    (dict(scenario="5-5"), "form Bn-kNm"),
    (dict(policy="huge"), "policy 'huge'.*paper"),
    (dict(batch_size=0), "batch_size must be >= 1"),
    (dict(lr=0.0), "lr must be > 0"),
    (dict(per_keyframe=0), "per_keyframe must be >= 1"),
    (dict(seeds=[]), "seeds"),
    (dict(arrival_radius=0.0), "arrival_radius must be > 0"),
    (dict(variations_per_scene=0), "variations_per_scene must be >= 1"),
    (dict(recovery=-1), "recovery must be >= 0"),
    (dict(mirror=1.5), r"mirror must lie in \[0, 1\]"),
    (dict(variation_order="balanced"), "variation_order 'balanced': choose drawn or cycled"),
    (dict(candidates=0), "candidates must be >= 1"),
    (dict(trans_sigma=-0.5), r"trans_sigma must be >= 0 \(voxels"),
    (dict(rot_sigma=float("nan")), r"rot_sigma must be >= 0 \(bins"),
    (dict(contrast_weight=-0.5), "contrast_weight must be >= 0"),
    (dict(contrast_samples=0), "contrast_samples must be >= 1"),
])
def test_every_wrong_name_or_range_is_refused_with_what_is_allowed(change, message):
    with pytest.raises(ValueError, match=message):
        ExperimentConfig.from_dict(dict(EXPERIMENT_KEYS, **change))


def test_unset_method_options_keep_each_methods_own_and_recipe_keys_travel_along():
    for sentinel in (dict(per_keyframe=-1), dict(distill_weight=-1.0)):
        # no number means "unset": the old -1 is refused, naming the key and how to unset it
        with pytest.raises(ValueError, match=r"(per_keyframe must be >= 1|distill_weight must be >= 0) \(or none"):
            ExperimentConfig.from_dict(dict(EXPERIMENT_KEYS, **sentinel))
    legacy = dict(EXPERIMENT_KEYS, per_keyframe=None, distill_weight=None, selector="", base_policy="", orders=["a"])
    cfg = ExperimentConfig.from_dict(legacy)
    assert cfg.method.per_keyframe is None and cfg.method.selector is None and cfg.learner.base_policy is None
    assert cfg.extra == {"orders": ["a"]} and cfg.to_dict()["orders"] == ["a"]
    assert method_from(cfg, "imanip") == method_from(EXPERIMENT_KEYS, "imanip")
    tuned = ExperimentConfig.from_dict(dict(methods=["finetune", "imanip"], per_keyframe=3, distill_weight=0.0))
    assert method_from(tuned, "imanip").option("per_keyframe") == 3
    assert method_from(tuned, "imanip").plugin("distillation") is None
    assert method_from(tuned, "finetune").plugins == (), "a replay option alone does not add replay"
    contrasted = ExperimentConfig.from_dict(dict(methods=["finetune"], contrast_weight=0.5, contrast_samples=3))
    assert method_from(contrasted, "finetune").plugin("instruction_contrast") == InstructionContrast(0.5, 3)
    assert method_from(ExperimentConfig.from_dict(dict(contrast_samples=3)), "finetune").plugins == ()
    headed = ExperimentConfig.from_dict(dict(methods=["imanip"], skill_heads=True, pool="keyframes"))
    assert method_from(headed, "imanip").plugin("heads") is not None
    assert method_from(headed, "imanip").option("pool") == "keyframes"
    assert method_from(ExperimentConfig.from_dict(dict(skill_heads=False)), "imanip_heads").plugin("heads") is None
    assert coerce("skill_heads", "true", None) is True


def test_set_values_are_read_as_the_fields_types():
    assert coerce("per_keyframe", "3", None) == 3 and coerce("per_keyframe", "none", None) is None
    assert coerce("distill_weight", "0.05", None) == 0.05 and coerce("base_policy", "runs/p.pt", None) == "runs/p.pt"
    assert coerce("seeds", "0,1", [0]) == [0, 1] and coerce("augment", "off", True) is False
    with pytest.raises(ValueError, match="expected int or none"):
        coerce("per_keyframe", "two", None)


def test_new_skills_get_their_own_demo_count_and_variations(tmp_path, monkeypatch):
    import imanip.experiment as experiment

    calls = []

    class Recorded(Exception):
        pass

    def fake_prepare(skills, demos, data_dir, variations_per_scene=1, **_):
        calls.append((list(skills), demos, variations_per_scene))
        if len(calls) == 2:
            raise Recorded  # the demos are all this test looks at
        return {}

    monkeypatch.setattr(experiment, "prepare_datasets", fake_prepare)
    cfg = dict(EXPERIMENT_KEYS, scenario="B2-1N1", skills=["open_drawer", "turn_tap", "slide_block"],
               methods=["heads_contrast"], demos=20, new_demos=60, new_variations_per_scene=4)
    with pytest.raises(Recorded):
        experiment.run_experiment(cfg, tmp_path / "out")
    assert calls == [(["open_drawer", "turn_tap"], 20, 1), (["slide_block"], 60, 4)]
    # unset, the new skills are recorded as the base skills are, and a resumed run's settings
    # (from before the keys existed) do not change
    unset = ExperimentConfig.from_dict(dict(cfg, new_demos=None, new_variations_per_scene=None))
    assert "new_demos" not in experiment.run_settings_of(unset)
    assert experiment.run_settings_of(ExperimentConfig.from_dict(cfg))["new_demos"] == 60
    for key, value, message in (("new_demos", 0, r"new_demos must be >= 1 \(or none: demos"),
                                ("new_variations_per_scene", 0, "new_variations_per_scene must be >= 1")):
        with pytest.raises(ValueError, match=message):
            ExperimentConfig.from_dict(dict(cfg, **{key: value}))


def test_the_configuration_does_not_import_the_experiment_runner():
    """experiment.py runs a configuration; the configuration (its checks, its tree, the methods
    it names) needs nothing of it: no import circle."""
    import subprocess
    import sys

    code = ("import sys, imanip.experiment_config as c; c.ExperimentConfig().tree(); "
            "print('imanip.experiment' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_configuration_is_its_sections_and_every_key_comes_from_a_field():
    """Flat keys, dotted keys and their types are read off the sections' fields: one list."""
    import dataclasses

    from imanip import config_tree
    from imanip.config_sections import SECTION_TYPES

    cfg = ExperimentConfig.from_dict({"steps": 7, "train.warmup_steps": 2, "probe_at": [3, 0], "policy": "cpu",
                                      "train": {"ema_decay": 0.9}, "policy.conv_norm": "group", "orders": ["a"]})
    assert (cfg.train.steps, cfg.train.warmup_steps, cfg.probe.at, cfg.policy.size) == (7, 2, [0, 3], "cpu")
    assert cfg.train.other == {"ema_decay": 0.9} and cfg.policy.overrides == {"conv_norm": "group"}
    assert cfg.train_config(5).ema_decay == 0.9 and cfg.train_config(5).seed == 5
    assert cfg.extra == {"orders": ["a"]}
    fields = {(name, f.name) for name, cls in SECTION_TYPES.items() for f in dataclasses.fields(cls)}
    assert set(config_tree.FLAT.values()) == fields and len(config_tree.FLAT) == len(fields), "one flat key per field"
    assert set(EXPERIMENT_KEYS) == set(config_tree.FLAT)
    # the flat form reads back to the same configuration
    assert ExperimentConfig.from_dict(cfg.to_dict()) == cfg
    assert coerce("probe_at", "0,200", None) == [0, 200] and coerce("methods", "finetune,tib", None) == ["finetune", "tib"]


def test_a_stored_run_written_before_the_sections_keeps_its_settings():
    """The main table's run of ours was written by the flat configuration; the sections give
    back the very settings it stored, so `--resume` continues it (the learner compares them)."""
    from pathlib import Path

    import imanip.experiment as experiment
    from imanip.continual.settings import run_settings
    from imanip.files import read_json
    from imanip.recipes import load_recipe, resolve_config

    root = Path(__file__).resolve().parents[1]
    stored = read_json(root / "docs/results/study/main/adapters_seed0/run.json", "run file")
    cfg = ExperimentConfig.from_dict(resolve_config(load_recipe(root / "recipes/main_table.py"),
                                                    ["methods=adapters", "seeds=0"]))
    learner_config = experiment.learner_config(cfg, 0)
    scenario = experiment.Scenario.parse(cfg.learner.scenario, experiment.skill_order(cfg),
                                         known=experiment.skills().classes)
    assert run_settings(scenario.skills, learner_config, experiment.run_settings_of(cfg)) == stored["settings"]
