"""The configuration tree: dotted keys reach every field, each checked by its owner."""

import json

import pytest

from imanip.cli import main
from imanip.experiment_config import ExperimentConfig
from imanip.recipes import load_recipe, resolve_config
from imanip.training.trainer import TrainConfig
from test_recipes import ROOT


@pytest.fixture(scope="module")
def quickstart():
    return load_recipe(ROOT / "recipes" / "quickstart.py")


def test_dotted_keys_reach_the_training_and_policy_fields(quickstart):
    cfg = resolve_config(quickstart, ["train.ema_decay=0.999", "train.grad_clip=none", "train.steps=7",
                                      "policy.conv_norm=none", "policy.unet_channels=16", "policy.size=cpu",
                                      "eval.episodes=3", "method.selector=herding"])
    exp = ExperimentConfig.from_dict(cfg)
    assert exp.train.steps == 7 and exp.eval.episodes == 3 and exp.method.selector == "herding"  # by their section
    train = exp.train_config(seed=4)
    assert isinstance(train, TrainConfig) and train.ema_decay == 0.999 and train.grad_clip is None
    assert train.steps == 7 and train.seed == 4 and train.lr == exp.train.lr
    policy = exp.policy_config()
    assert policy.conv_norm is None and policy.unet_channels == (16,) and policy.language_film  # cpu size kept
    tree = exp.tree()
    assert tree["train"]["ema_decay"] == 0.999 and tree["policy"]["unet_channels"] == [16]
    assert tree["policy"]["scene_bounds"].startswith("from ") and tree["eval"]["episodes"] == 3
    assert json.loads(json.dumps(tree)) == tree
    # a recipe may give a section as a dict; the result is the same
    plain = resolve_config(quickstart, ["eval.episodes=3", "method.selector=herding"])
    again = ExperimentConfig.from_dict(dict(plain, train={"ema_decay": 0.999, "grad_clip": None, "steps": 7},
                                            policy={"size": "cpu", "conv_norm": None, "unet_channels": (16,)}))
    assert again.train_config(4) == train and again.policy_config() == policy


@pytest.mark.parametrize("setting, message", [
    ("train.seed=1", "set by seeds"),
    ("train.nope=1", r"unknown key; train\.\* takes \['augment', 'batch_size', 'checkpoint_every'"),
    ("ema_decay=0.9", "it is set as train.ema_decay"),
    ("conv_norm=group", "it is set as policy.conv_norm"),
    ("foo.bar=1", r"unknown section 'foo'; the sections are \['data', 'eval'"),
    ("train.ema_decay=2", r"train\.ema_decay: TrainConfig: ema_decay must lie in \(0, 1\)"),
    ("train.ema_decay=fast", "expected float or none"),
    ("policy.stem_kernel=2", "policy.stem_kernel: PolicyConfig: stem_kernel must be a positive odd int"),
    ("policy.scene_bounds=0,0,0,1,1,1", "set by the recorded demos' workspace"),
])
def test_a_wrong_key_or_value_is_refused_at_once_naming_it(quickstart, setting, message):
    with pytest.raises(ValueError, match=message):
        resolve_config(quickstart, [setting])


def test_print_config_prints_the_resolved_tree_and_runs_nothing(capsys, tmp_path):
    code = main(["run", str(ROOT / "recipes" / "quickstart.py"), "--set", "policy.conv_norm=none",
                 "--out", str(tmp_path / "never"), "--print-config"])
    tree = json.loads(capsys.readouterr().out)
    assert code == 0 and not (tmp_path / "never").exists()
    assert set(tree) >= {"data", "train", "policy", "learner", "method", "eval", "run"}
    assert tree["policy"]["conv_norm"] is None and tree["learner"]["scenario"] == "B2-1N1"
    assert tree["method"]["resolved"]["heads_contrast"]["plugins"][-1]["kind"] == "instruction_contrast"
