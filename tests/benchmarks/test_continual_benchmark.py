"""benchmarks/continual.py: a client of ``imanip run recipes/new_skill.py``, the same run."""

import json

import pytest
import torch
from benchmark_scripts import BENCHMARKS, load_benchmark
from synthetic_data import synthetic_dataset

import imanip.experiment as experiment
from imanip.cli import main as imanip_main
from imanip.evaluation.offline import offline_evaluator
from imanip.files import load_tensors
from imanip.models.factory import make_policy
from imanip.training.checkpoint import save_policy

OLD = ["open_drawer", "turn_tap"]
RECIPE = str(BENCHMARKS.parent / "recipes" / "new_skill.py")


@pytest.fixture
def fake_sim(monkeypatch):
    """Synthetic demos instead of recorded ones, the offline match instead of the closed loop."""
    made = {}

    def fake_prepare(skills, demos, data_dir, seed=0, **_):
        out = {}
        for s in skills:
            ds = synthetic_dataset(n=8, seed=seed + sorted(OLD + ["slide_block"]).index(s), skill=s)
            ds.data["is_keyframe_obs"] = (torch.arange(8) % 2 == 0).reshape(8, 1)
            out[s] = ds
        if seed == 0:
            made.update(out)
        return out

    monkeypatch.setattr(experiment, "prepare_datasets", fake_prepare)
    monkeypatch.setattr(experiment, "sim_evaluator", lambda *_, **__: offline_evaluator(made))
    return made


@pytest.fixture
def base(tmp_path):
    path = tmp_path / "base.pt"
    bounds = synthetic_dataset(n=2).meta["bounds"]
    save_policy(make_policy("cpu", bounds, 0), path, skills=OLD, bounds=list(bounds))
    return path


SETTINGS = ["--steps", "4", "--batch-size", "2", "--warmup-steps", "1", "--demos", "1", "--episodes", "1",
            "--probe-at", "0,2", "--probe-heldout-demos", "1", "--probe-log-every", "2", "--logger", "none",
            "--eval-cache", "none"]


def test_the_script_and_imanip_run_make_the_same_run(fake_sim, base, tmp_path, capsys):
    args = ["--base", str(base), "--new", "slide_block", "--method", "imanip", "--set", "per_keyframe=1",
            "--train.rot-sigma", "1", "--run-dir", str(tmp_path / "script"), "--out", str(tmp_path / "out.json"),
            "--save", str(tmp_path / "s1.pt")] + SETTINGS
    assert load_benchmark("continual").main(args) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert summary["old"] == OLD and summary["new"] == ["slide_block"] and summary["scenario"] == "B2-1N1"
    assert json.loads((tmp_path / "out.json").read_text()) == summary
    sets = [f"base_policy={base}", "new=slide_block", "methods=imanip", "seeds=0", "per_keyframe=1",
            "train.rot_sigma=1"] + [f"{k[2:].replace('-', '_')}={v}" for k, v in zip(SETTINGS[::2], SETTINGS[1::2])]
    assert imanip_main(["run", RECIPE, "--out", str(tmp_path / "user")] + sum((["--set", s] for s in sets), [])) == 0
    user = json.loads((tmp_path / "user" / "imanip_seed0" / "results.json").read_text())

    def measured(doc):  # what the two paths must agree on; wall times and the command differ
        evals = [{k: v for k, v in e.items() if k != "train_s"} for e in doc["probe"]["evals"]]
        curve = [{k: v for k, v in c.items() if not k.endswith("_s")} for c in doc["probe"]["curve"]]
        stages = [{k: v for k, v in st.items() if not k.endswith("seconds")} for st in doc["stages"]]
        return stages, doc["metrics"], evals, curve

    assert measured(summary) == measured(user)
    assert [e["step"] for e in summary["evals"]] == [0, 2, 4]
    assert summary["config"]["rot_sigma"] == 1.0 and summary["config"]["probe_at"] == [0, 2]
    # the copied policy is the user's run's final policy, weight for weight
    mine = load_tensors(tmp_path / "s1.pt", "policy")["policy"]["state_dict"]
    theirs = load_tensors(tmp_path / "user" / "imanip_seed0" / "policies" / "stage_1.pt", "policy")["policy"]["state_dict"]
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)


def test_published_commands_keep_their_flags(fake_sim, base, tmp_path, capsys):
    args = ["--base", str(base), "--new", "slide_block", "--method", "finetune", "--steps", "2", "--batch-size", "2",
            "--warmup", "1", "--demos", "1", "--episodes", "1", "--eval-at", "0,1", "--heldout-demos", "1",
            "--log-every", "1", "--schedule", "constant", "--logger", "none", "--eval-cache", "none",
            "--run-dir", str(tmp_path / "run")]
    assert load_benchmark("continual").main(args) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert summary["config"]["probe_at"] == [0, 1] and summary["config"]["warmup_steps"] == 1
    assert summary["config"]["train"] == {"schedule": "constant"}
    assert [c["step"] for c in summary["curve"]] == [1, 2]
    # a second call on the same folder is refused unless it resumes (nothing is deleted)
    with pytest.raises(SystemExit, match="--resume"):
        load_benchmark("continual").main(args)
    assert load_benchmark("continual").main(args + ["--resume"]) == 0


def test_bad_input_is_named(tmp_path, base):
    bench = load_benchmark("continual")
    with pytest.raises(SystemExit, match="no such file"):
        bench.main(["--base", str(tmp_path / "missing.pt"), "--new", "slide_block"])
    with pytest.raises(SystemExit, match="both old and new"):
        bench.main(["--base", str(base), "--new", "open_drawer", "--run-dir", str(tmp_path / "r")])
    with pytest.raises(SystemExit, match="unknown option 'per_keyframez'|per_keyframez: unknown key"):
        bench.main(["--base", str(base), "--new", "slide_block", "--set", "per_keyframez=3"])
    with pytest.raises(SystemExit, match="unknown key; train.* takes"):
        bench.main(["--base", str(base), "--new", "slide_block", "--train.ema", "0.9"])
    with pytest.raises(SystemExit, match="ema_decay must lie in"):
        bench.main(["--base", str(base), "--new", "slide_block", "--set", "train.ema_decay=2"])
    with pytest.raises(SystemExit, match="expected --KEY VALUE"):
        bench.main(["--base", str(base), "--new", "slide_block", "stray"])
