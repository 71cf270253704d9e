"""One convention for every command: help and defaults shown, a description and an example,
one word per meaning (old spellings still work, with a note), --json where results print."""

import argparse
import json
import re

import pytest

import imanip
from imanip.cli import build_parser, main


def subcommands(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def options(parser):
    return [a for a in parser._actions if a.option_strings and a.help is not argparse.SUPPRESS
            and not isinstance(a, (argparse._HelpAction, argparse._VersionAction))]


def test_every_option_has_help_and_its_default_is_shown_or_explained():
    parser = build_parser()
    for name, p in [("imanip", parser), *subcommands(parser).items()]:
        for action in options(p):
            flag = action.option_strings[0]
            assert action.help, f"{name} {flag} has no help"
            help_text = p._get_formatter()._get_help_string(action)
            if action.nargs == 0 or action.required or action.default is argparse.SUPPRESS:
                continue  # flags and required options have no default to show
            if action.default is None:
                assert "default" in action.help, f"{name} {flag}: say what its default (None) means"
            else:
                assert "default" in help_text, f"{name} {flag} does not show its default"


def test_every_subcommand_has_a_description_and_an_example(capsys):
    for name, p in subcommands(build_parser()).items():
        assert p.description and p.epilog.startswith("example:\n  imanip "), name
        with pytest.raises(SystemExit):
            main([name, "--help"])
        out = capsys.readouterr().out
        # the example keeps its own line (raw epilog), the defaults appear (the formatter)
        assert "\nexample:\n  imanip " + name in out, name


def test_version_is_printed(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"imanip {imanip.__version__}"


@pytest.mark.parametrize("command", [["train", "--data", "d", "--out", "o"], ["run", "recipes/quickstart.py"]])
def test_resume_and_overwrite_exclude_each_other(capsys, command):
    with pytest.raises(SystemExit) as exc:
        main(command + ["--resume", "--overwrite"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err and "--resume" in err and "not allowed" in err


def test_old_spellings_still_work_with_a_note(capsys):
    args = build_parser().parse_args(["record", "--skill", "turn_tap", "--episodes", "3", "--out", "x"])
    assert args.skills == "turn_tap" and args.demos == 3
    err = capsys.readouterr().err.splitlines()
    assert err == ["imanip record: --skill is deprecated, use --skills (same meaning)",
                   "imanip record: --episodes is deprecated, use --demos (same meaning)"]
    args = build_parser().parse_args(["record", "--skills", "turn_tap", "--demos", "3", "--out", "x"])
    assert args.skills == "turn_tap" and args.demos == 3 and capsys.readouterr().err == ""
    args = build_parser().parse_args(["import-trajectory", "t.h5", "--out", "x", "--skill", "turn_tap"])
    assert args.skills == "turn_tap" and "--skill is deprecated" in capsys.readouterr().err
    assert build_parser().parse_args(["import-trajectory", "t.h5", "--out", "x"]).skills is None


def test_the_old_and_new_spelling_together_are_refused(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["record", "--skills", "a", "--skill", "b", "--demos", "1", "--out", "x"])
    assert "not allowed with argument --skills" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(["record", "--skills", "a", "--out", "x"])
    assert "--demos" in capsys.readouterr().err


def test_every_command_that_prints_results_takes_json():
    for name, p in subcommands(build_parser()).items():
        assert any("--json" in a.option_strings for a in p._actions), name


RECIPE = '''
from imanip.experiment_config import EXPERIMENT_KEYS

CONFIG = dict(EXPERIMENT_KEYS)
BUDGETS = {"smoke": {}, "cpu": {}, "paper": {}}


def main(config, out, resume=False):
    print("| a table for people |")
    return [{"method": "finetune", "out": str(out), "demos": config["demos"]}]
'''


def test_run_json_puts_the_results_alone_on_stdout(capsys, tmp_path):
    recipe = tmp_path / "tiny.py"
    recipe.write_text(RECIPE)
    assert main(["run", str(recipe), "--out", str(tmp_path / "out"), "--set", "demos=3", "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out) == [{"method": "finetune", "out": str(tmp_path / "out"), "demos": 3}]
    assert "a table for people" in captured.err
    assert main(["run", str(recipe), "--out", str(tmp_path / "out")]) == 0
    assert capsys.readouterr().out.strip() == "| a table for people |", "without --json the output is as before"


@pytest.mark.parametrize("flag, value, message", [("--keyframe-share", "1.5", "must lie in (0, 1), got 1.5"),
                                                  ("--arrival-radius", "-0.03", "--arrival-radius")])
def test_train_takes_the_budgets_sampling_options_in_range(capsys, tmp_path, flag, value, message):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "out"), flag, value])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_train_passes_the_sampling_options_to_its_batches(tmp_path, monkeypatch):
    from imanip.data.batches import KeyframeBatches
    from synthetic_data import synthetic_dataset

    synthetic_dataset(n=8, seed=0, skill="s0").save(tmp_path / "s0")
    seen = {}
    original = KeyframeBatches.from_datasets.__func__

    def spy(cls, datasets, **kwargs):
        # What train asked for is the point here; the sampler's rules have tests of their own
        # (the synthetic demos carry no keyframe-observation flags to apply them to).
        seen.update(kwargs)
        return original(cls, datasets, seed=kwargs["seed"], balance="uniform")

    monkeypatch.setattr(KeyframeBatches, "from_datasets", classmethod(spy))
    assert main(["train", "--data", str(tmp_path / "s0"), "--out", str(tmp_path / "run"), "--steps", "1",
                 "--warmup-steps", "0", "--keyframe-share", "0.5", "--arrival-radius", "0.03"]) == 0
    assert seen["keyframe_share"] == 0.5 and seen["arrival_radius"] == 0.03


def test_train_names_the_model_size_policy_as_the_experiments_do(capsys, tmp_path):
    parser = build_parser()
    assert parser.parse_args(["train", "--data", "d", "--out", "o", "--policy", "paper"]).policy == "paper"
    assert parser.parse_args(["train", "--data", "d", "--out", "o", "--config", "paper"]).policy == "paper"
    assert "--config is deprecated, use --policy" in capsys.readouterr().err
    assert parser.parse_args(["train", "--data", "d", "--out", "o"]).policy == "cpu"


def test_train_reaches_any_training_or_policy_field_by_the_trees_names(tmp_path, capsys):
    from imanip.training.checkpoint import load_policy
    from synthetic_data import synthetic_dataset

    synthetic_dataset(n=4, seed=0, skill="s0").save(tmp_path / "s0")
    assert main(["train", "--data", str(tmp_path / "s0"), "--out", str(tmp_path / "run"), "--steps", "2",
                 "--warmup-steps", "0", "--set", "train.ema_decay=0.5", "--set", "policy.conv_norm=none",
                 "--set", "policy.language_film=true"]) == 0
    module, _ = load_policy(tmp_path / "run" / "policy.pt")
    assert module.policy.config.conv_norm is None and module.policy.config.language_film
    capsys.readouterr()
    for setting, message in (("train.steps=3", "use --steps"), ("policy.size=paper", "use --policy"),
                             ("train.nope=1", r"unknown key; train\.\* takes"), ("lr=1", "expected train.NAME"),
                             ("train.ema_decay=2", "ema_decay must lie in")):
        assert main(["train", "--data", str(tmp_path / "s0"), "--out", str(tmp_path / f"bad{len(setting)}"),
                     "--steps", "1", "--set", setting]) == 1
        assert re.search(message, capsys.readouterr().err), setting
        assert not (tmp_path / f"bad{len(setting)}").exists()  # refused before anything was written
