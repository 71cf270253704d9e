import json
import subprocess
import sys
from pathlib import Path

import pytest

from imanip.recipes import load_recipe, resolve_config

ROOT = Path(__file__).resolve().parents[1]
RECIPES = sorted(p for p in (ROOT / "recipes").glob("*.py") if not p.name.startswith("_"))


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.stem)
def test_every_recipe_loads_with_every_budget(path):
    recipe = load_recipe(path)
    for budget in ("smoke", "cpu", "paper"):
        cfg = resolve_config(recipe, [f"budget={budget}"])
        assert cfg["budget"] == budget and cfg["methods"]


def test_set_coerces_types_and_refuses_unknown_keys():
    recipe = load_recipe(ROOT / "recipes" / "quickstart.py")
    cfg = resolve_config(recipe, ["steps=7", "methods=finetune,imanip", "augment=false", "lr=0.001"])
    assert cfg["steps"] == 7 and cfg["methods"] == ["finetune", "imanip"] and cfg["augment"] is False
    with pytest.raises(ValueError, match="unknown key; allowed keys"):
        resolve_config(recipe, ["stepz=7"])
    with pytest.raises(ValueError, match="expected int"):
        resolve_config(recipe, ["steps=many"])
    with pytest.raises(ValueError, match="allowed budgets"):
        resolve_config(recipe, ["budget=huge"])


@pytest.mark.slow
def test_run_refuses_bad_input_naming_it(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "imanip.cli", "run", *args], capture_output=True, text=True)

    out = run(str(ROOT / "recipes" / "quickstart.py"), "--set", "stepz=1")
    assert out.returncode == 1 and "stepz" in out.stderr and "Traceback" not in out.stderr
    bad = tmp_path / "bad.py"
    bad.write_text("CONFIG = {}\n")
    out = run(str(bad))
    assert out.returncode == 1 and "defines no BUDGETS" in out.stderr
    out = run(str(ROOT / "recipes" / "quickstart.py"), "--set", "scenario=B5-5N2", "--out", str(tmp_path / "o"))
    assert out.returncode == 1 and "needs 15 skills" in out.stderr


@pytest.mark.sim
@pytest.mark.slow  # three minutes on two cores: records, trains, evaluates both stages
def test_quickstart_smoke_end_to_end(simulator, tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "imanip.cli", "run", str(ROOT / "recipes" / "quickstart.py"), "--set", "budget=smoke",
         "--set", f"data_dir={tmp_path / 'data'}", "--out", str(tmp_path / "run")],
        capture_output=True, text=True,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "report:" in out.stdout and "| **All** |" in out.stdout
    doc = json.loads((tmp_path / "run" / "heads_contrast_seed0" / "results.json").read_text())
    assert doc["scenario"] == "B2-1N1" and len(doc["stages"]) == 2
    # the results file names how it was made, on what machine, and in how long
    assert doc["command"].startswith("imanip run ") and "budget=smoke" in doc["command"]
    assert doc["hardware"]["cores"] >= 1 and "torch" in doc["hardware"]
    assert doc["wall_seconds"]["run"] > 0 and doc["wall_seconds"]["demos"] > 0
    assert set(doc["stages"][1]["success"]) == {"open_drawer", "turn_tap", "slide_block"}
    assert doc["stages"][1]["trainable_params"] < doc["stages"][0]["trainable_params"]
    assert (tmp_path / "run" / "heads_contrast_seed0" / "report.md").is_file()
    kept = json.loads((tmp_path / "run" / "heads_contrast_seed0" / "config.json").read_text())
    assert kept["train"]["steps"] == doc["config"]["steps"] and kept["policy"]["size"] == "cpu"
    assert (tmp_path / "run" / "heads_contrast_seed0" / "policies" / "stage_1.pt").is_file()
    # the new skill's demos as the budget asks (each scene under two instructions), the base's apart
    assert (tmp_path / "data" / "slide_block_2demos_2perscene_seed0" / "meta.json").is_file()
    assert (tmp_path / "data" / "open_drawer_1demos_seed0" / "meta.json").is_file()
    # each episode's outcome is kept on its seed, and the closed loop is cached on disk
    slide = doc["stages"][1]["outcomes"]["slide_block"]
    assert len(slide["seed"]) == len(slide["success"]) == doc["config"]["episodes"]
    assert list((tmp_path / "run" / "eval_cache").rglob("*.json")), "no evaluation was cached"


def test_policy_digest_tells_policies_apart():
    from imanip.models.digest import policy_digest
    from imanip.models.factory import make_policy

    a, b = make_policy("cpu", seed=0), make_policy("cpu", seed=0)
    assert policy_digest(a) == policy_digest(b)
    b.add_prompts(["x"])
    assert policy_digest(a) != policy_digest(b)
    c = make_policy("cpu", seed=1)
    assert policy_digest(a) != policy_digest(c)


def test_the_study_recipes_train_as_the_published_one_step_runs():
    """main_table, ablation, replay_methods and new_skill (benchmarks/continual.py's) at the cpu
    budget: from the shared base, with the probe, and each stage trained as the B5-1N1 runs the
    study's settings were chosen on were trained (800 steps, batch 4, lr 1e-3, 200 warmup steps,
    cosine, no augmentation)."""
    import dataclasses

    from imanip.experiment_config import SHARED_BASE, ExperimentConfig
    from imanip.training.trainer import TrainConfig

    script = dataclasses.asdict(TrainConfig(steps=800, batch_size=4, lr=1e-3, warmup_steps=200, schedule="cosine",
                                            augment=False, colour_swap=0.0, seed=3))
    for name in ("main_table", "ablation", "replay_methods", "new_skill"):
        cfg = ExperimentConfig.from_dict(resolve_config(load_recipe(ROOT / "recipes" / f"{name}.py"), []))
        assert cfg.learner.base_policy == SHARED_BASE and (ROOT / SHARED_BASE).is_file() and cfg.learner.base_steps == 0
        assert cfg.probe.at == [0, 200, 400] and cfg.probe.heldout_demos == 5 and cfg.probe.heldout_seed == 5000
        assert (cfg.data.demos, cfg.eval.episodes, cfg.learner.keyframe_share, cfg.learner.arrival_radius) == \
            (20, 25, 0.5, 0.03)
        mine = dataclasses.asdict(cfg.train_config(3))
        assert {k: v for k, v in mine.items() if k != "progress"} == \
            {k: v for k, v in script.items() if k != "progress"}, name


def test_experiment_keys_are_flags_of_imanip_run(capsys):
    """`imanip run R --steps 300` is `--set steps=300`: flags named after the keys, no table."""
    from imanip.cli import main
    from imanip.recipes import flag_pairs

    assert flag_pairs(["--steps", "300", "--probe-at=0,100", "--train.ema-decay", "0.99", "--augment"], "x") == \
        ["steps=300", "probe_at=0,100", "train.ema_decay=0.99", "augment=true"]
    assert main(["run", str(ROOT / "recipes" / "new_skill.py"), "--steps", "300", "--probe-at=0,100",
                 "--train.ema-decay", "0.99", "--no-such", "--print-config"]) == 1
    assert "no_such: unknown key" in capsys.readouterr().err
    assert main(["run", str(ROOT / "recipes" / "new_skill.py"), "--steps", "300", "--probe-at=0,100",
                 "--train.ema-decay", "0.99", "--augment", "--print-config"]) == 0
    tree = json.loads(capsys.readouterr().out)
    assert (tree["train"]["steps"], tree["probe"]["at"], tree["train"]["ema_decay"], tree["train"]["augment"]) == \
        (300, [0, 100], 0.99, True)
    with pytest.raises(SystemExit):  # a stray word is no key
        main(["run", str(ROOT / "recipes" / "new_skill.py"), "stray"])
