"""benchmarks/continual.py: one incremental stage from a base file, probed old and new."""

import json

import pytest
import torch
from benchmark_scripts import load_benchmark
from synthetic_data import synthetic_dataset

from imanip.training.checkpoint import save_policy
from imanip.models.factory import make_policy

SKILLS = ("open_drawer", "turn_tap", "slide_block")


def _cache(data_dir):
    """Synthetic demos of three suite skills, saved where the experiments' cache looks."""
    for i, skill in enumerate(SKILLS):
        ds = synthetic_dataset(n=8, seed=i, skill=skill)
        ds.data["is_keyframe_obs"] = torch.arange(8) < 4
        ds.meta["keyframe_source"] = "waypoints"
        ds.save(data_dir / f"{skill}_1demos_seed0")
    return synthetic_dataset(n=8).meta["bounds"]


def _lines(capsys):
    return [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]


def test_probes_old_and_new_skills_and_writes_a_results_file(tmp_path, capsys):
    bounds = _cache(tmp_path / "data")
    base = tmp_path / "base.pt"
    save_policy(make_policy("cpu", bounds, 0), base, skills=["open_drawer", "turn_tap"], bounds=list(bounds))
    args = ["--base", str(base), "--new", "slide_block", "--method", "imanip", "--set", "per_keyframe=1",
            "--set", "train.rot_sigma=1",
            "--data-dir", str(tmp_path / "data"), "--demos", "1", "--heldout-demos", "0", "--steps", "4",
            "--batch-size", "2", "--warmup", "1", "--eval-at", "0,2", "--log-every", "2", "--threads", "1",
            "--keyframe-share", "0", "--arrival-radius", "0",
            "--run-dir", str(tmp_path / "run"), "--out", str(tmp_path / "out.json"), "--save", str(tmp_path / "s1.pt")]
    assert load_benchmark("continual").main(args) == 0
    lines = _lines(capsys)
    head, summary = lines[0], lines[-1]
    assert head["old"] == ["open_drawer", "turn_tap"] and head["scenario"] == "B2-1N1"
    evals = [line["eval"] for line in lines if "eval" in line]
    assert [e["step"] for e in evals] == [0, 2, 4]
    assert all(set(e["train_keyframes"]) == set(SKILLS) for e in evals)
    assert evals[-1]["drift"]["encoder"]["relative"] == 0.0 and evals[-1]["drift"]["decoder"]["relative"] > 0
    assert [c["step"] for c in summary["curve"]] == [2, 4] and summary["curve"][0]["replay_share"] == 0.5
    # one per keyframe index (four), the new skill's chosen after its stage
    assert summary["memory"] == {"open_drawer": 4, "turn_tap": 4, "slide_block": 4}
    assert summary["method"]["plugins"][0]["per_keyframe"] == 1
    # train.* keys reach the stage's TrainConfig, typed by its fields, and are recorded
    assert summary["train_options"] == {"rot_sigma": 1.0}
    assert "cpu" in summary["hardware"] and summary["command"].startswith("python benchmarks/continual.py")
    assert json.loads((tmp_path / "out.json").read_text())["steps"] == 4
    assert (tmp_path / "s1.pt").is_file()


def test_bad_input_is_named(tmp_path):
    bench = load_benchmark("continual")
    with pytest.raises(SystemExit, match="no such file"):
        bench.main(["--base", str(tmp_path / "missing.pt"), "--new", "slide_block"])
    _cache(tmp_path / "data")
    base = tmp_path / "base.pt"
    save_policy(make_policy("cpu", seed=0), base, skills=["open_drawer"])
    with pytest.raises(SystemExit, match="both old and new"):
        bench.main(["--base", str(base), "--new", "open_drawer"])
    with pytest.raises(SystemExit, match="unknown option 'per_keyframez'"):
        bench.main(["--base", str(base), "--new", "slide_block", "--set", "per_keyframez=3"])
    # a TrainConfig field with its own flag is refused naming the flag; unknown ones name the keys
    with pytest.raises(SystemExit, match="use --lr"):
        bench.main(["--base", str(base), "--new", "slide_block", "--set", "train.lr=0.1"])
    with pytest.raises(SystemExit, match="unknown key; train.* takes"):
        bench.main(["--base", str(base), "--new", "slide_block", "--set", "train.ema=0.9"])
    with pytest.raises(SystemExit, match="ema_decay must lie in"):
        bench.main(["--base", str(base), "--new", "slide_block", "--set", "train.ema_decay=2"])
