"""benchmarks/train_profile.py: a step of the real loop split into what train_step calls."""

import json

import torch
from benchmark_scripts import load_benchmark
from synthetic_data import synthetic_dataset


def test_the_phases_cover_the_profiled_step(tmp_path, capsys):
    toy = synthetic_dataset(n=8)
    toy.data["is_keyframe_obs"] = torch.arange(8) < 4
    data = toy.save(tmp_path / "toy")
    bench = load_benchmark("train_profile")
    out = tmp_path / "profile.json"
    assert bench.main(["--warm-steps", "3", "--profile-steps", "2", "--out", str(out), "--",
                       "--data", str(data), "--no-augment", "--threads", "1"]) == 0
    doc = json.loads(out.read_text())
    assert doc["profiled_steps"] == 2 and doc["seconds_per_step_profiled"] > 0
    phases = doc["phases"]
    for phase in ("backward", "losses' forward (voxelise, encode, decode, loss)", "optimiser step",
                  "draw the batch (sampler, storage)"):
        assert phase in phases, sorted(phases)
    # what train_step calls directly accounts for nearly all of its time
    assert abs(doc["unaccounted_share"]) < 0.1
    assert doc["top_own_time"] and "hardware" in doc


def test_the_options_it_sets_are_refused_after_the_separator():
    bench = load_benchmark("train_profile")
    try:
        bench.main(["--", "--steps", "5"])
    except SystemExit as exc:
        assert "--steps is set by this benchmark" in str(exc)
    else:
        raise AssertionError("--steps after -- was accepted")
