"""benchmarks/learning.py, a client of imanip train under its older option names: the curve, the per-head
offline match and resuming."""

import json
import re

import pytest
import torch
from benchmark_scripts import load_benchmark
from synthetic_data import synthetic_dataset


def _bench():
    return load_benchmark("learning")


def _toy(tmp_path):
    """8 synthetic samples, the first 4 marked as keyframe observations, saved."""
    toy = synthetic_dataset(n=8)
    toy.data["is_keyframe_obs"] = torch.arange(8) < 4
    return toy.save(tmp_path / "toy")


def _lines(capsys):
    return [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]


@pytest.mark.slow
def test_prints_a_curve_offline_match_per_head_and_resumes(tmp_path, capsys):
    bench = _bench()
    data = _toy(tmp_path)
    ckpt = tmp_path / "run" / "trainer.pt"  # imanip train's run folder, of its own
    args = ["--data", str(data), "--steps", "4", "--eval-at", "2", "--log-every", "2", "--no-augment", "--threads", "1",
            "--checkpoint", str(ckpt), "--checkpoint-every", "2", "--out", str(tmp_path / "out.json")]
    assert bench.main(args) == 0
    summary = _lines(capsys)[-1]
    assert set(summary["train"]) >= {"trans", "rot", "grip", "collision", "all", "position_error_m"}
    assert all(0.0 <= summary["train"][h] <= 1.0 for h in ("trans", "rot", "grip", "collision", "all"))
    # the keyframe observations alone, with how often the policy predicts where the tool stands
    assert summary["train_keyframes"]["samples"] == 4 and 0.0 <= summary["train_keyframes"]["stays"] <= 1.0
    # whether it reads its instruction: the toy set has one, so there is nothing to swap
    grounding = summary["instruction"]["train"]
    assert grounding["moved"] is None and grounding["per_skill"]["toy"]["samples"] == 4
    assert [c["step"] for c in summary["curve"]] == [2, 4]
    assert {"loss_trans", "loss_rot", "loss_grip", "grad_norm"} <= set(summary["curve"][0])
    assert [e["step"] for e in summary["evals"]] == [2, 4]
    assert json.loads((tmp_path / "out.json").read_text())["steps"] == 4

    assert bench.main(args) == 1  # the run folder holds the finished run
    assert "--resume" in capsys.readouterr().err
    longer = [a if a != "4" else "6" for a in args] + ["--resume"]
    assert bench.main(longer) == 0
    lines = _lines(capsys)
    assert lines[0]["resumed_at"] == 4  # imanip train's result, then the summary
    # the curve and evaluations before the interruption are kept
    assert [c["step"] for c in lines[-1]["curve"]] == [2, 4, 6]
    assert [e["step"] for e in lines[-1]["evals"]] == [2, 4, 6]


def test_options_reach_imanip_train_by_its_names():
    bench = _bench()
    assert bench.translated(["--warmup", "5", "--ema=0.9", "--max-yaw-deg", "45", "--set", "conv_norm=none",
                             "--set", "train.min_lr_fraction=0.1", "--no-augment", "--eval-at", "2,4"]) == [
        "--warmup-steps", "5", "--set", "train.ema_decay=0.9", "--set", "train.max_yaw_deg=45",
        "--set", "policy.conv_norm=none", "--set", "train.min_lr_fraction=0.1", "--no-augment", "--probe-at", "2,4"]
    # imanip train's own options stay its own, though TrainConfig has fields of their names
    assert bench.translated(["--steps", "3", "--log-every", "2"]) == ["--steps", "3", "--log-every", "2"]


def test_unknown_policy_field_is_named(tmp_path, capsys):
    bench = _bench()
    assert bench.main(["--data", str(tmp_path), "--set", "voxels=16"]) == 1
    assert "--set policy.voxels: unknown key; policy.* takes" in capsys.readouterr().err


def test_the_tree_keys_reach_every_train_field_its_flags_leave(tmp_path, capsys):
    bench = _bench()
    absent = str(tmp_path / "absent")
    for setting, message in (("train.lr=1e-3", "--set train.lr: use --lr"),
                             ("train.learning_rate=1e-3", "unknown key; train.* takes"),
                             # a bad value stops the run before any demo is read or recorded
                             ("train.min_lr_fraction=2", "imanip train: TrainConfig: "),
                             ("train.min_lr_fraction=2", "min_lr_fraction in [0, 1], got 100, 2.0")):
        assert bench.main(["--data", absent, "--set", setting]) == 1
        assert message in capsys.readouterr().err
    assert bench.main(["--data", absent, "--set", "policy.head_norm=true", "--set", "head_norm=false"]) == 1
    assert "--set policy.head_norm is given twice" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="imanip train writes DIR/trainer.pt"):
        bench.main(["--data", absent, "--checkpoint", str(tmp_path / "ck.pt")])


@pytest.mark.slow
def test_ema_evaluates_and_saves_the_average_beside_the_raw_weights(tmp_path, capsys):
    from imanip.training import load_policy

    bench = _bench()
    data = _toy(tmp_path)
    args = ["--data", str(data), "--steps", "4", "--log-every", "2", "--no-augment", "--threads", "1", "--ema", "0.5",
            "--save", str(tmp_path / "ema" / "policy.pt")]
    assert bench.main(["--data", str(data), "--raw-episodes", "2"]) == 1
    assert "set train.ema_decay too" in capsys.readouterr().err
    assert bench.main(args) == 0
    summary = _lines(capsys)[-1]
    # no held-out set: nothing to compare the raw weights on
    assert "raw" not in summary and summary["steps"] == 4
    # the run folder was a temporary one: the summary names the copy --save asked for
    assert summary["policy"] == str(tmp_path / "ema" / "policy.pt") and (tmp_path / "ema" / "policy.json").is_file()
    saved, _ = load_policy(tmp_path / "ema" / "policy.pt")
    # the saved policy is the average, not the last weights of the same run without --ema
    assert any(not torch.equal(a, b) for a, b in zip(saved.policy.state_dict().values(),
                                                       _raw_after(bench, data, tmp_path).values()))


def _raw_after(bench, data, tmp_path):
    from imanip.training import load_policy

    args = ["--data", str(data), "--steps", "4", "--log-every", "2", "--no-augment", "--threads", "1",
            "--save", str(tmp_path / "raw" / "policy.pt")]
    assert bench.main(args) == 0
    return load_policy(tmp_path / "raw" / "policy.pt")[0].policy.state_dict()


@pytest.mark.slow
def test_instruction_contrast_is_trained_and_logged(tmp_path, capsys):
    bench = _bench()
    one = _toy(tmp_path)
    assert bench.main(["--data", str(one), "--steps", "2", "--no-augment", "--threads", "1",
                       "--instruction-contrast", "1"]) == 1
    assert re.search("--instruction-contrast: .*nothing to contrast", capsys.readouterr().err)
    # a second set of the same skill asked for with another instruction
    other = synthetic_dataset(n=8, seed=1)
    other.meta["instructions"] = ["undo the toy task"]
    other.data["is_keyframe_obs"] = torch.arange(8) < 4
    other = other.save(tmp_path / "other")
    args = ["--data", str(one), str(other), "--steps", "2", "--log-every", "2", "--no-augment", "--threads", "1",
            "--instruction-contrast", "0.5", "--contrast-samples", "2"]
    assert bench.main(args) == 0
    row = _lines(capsys)[-1]["curve"][0]
    # logged beside the heads; untrained, the swapped forward spreads its mass over the 32^3 voxels
    assert 0 <= row["loss_contrast"] < 0.01 and 0 <= row["contrast_p"] < 0.01
