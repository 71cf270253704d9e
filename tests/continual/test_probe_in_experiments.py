"""The stage probe through an experiment (``imanip run --set probe.at=...``): its reports in the
run folder and in results.json, held-out demos from their own seeds, nothing trained differently,
and a run resumable with or without it."""

import json

import pytest
import torch

import imanip.experiment as experiment
from imanip.continual.probe import JsonlSink, read_probe
from imanip.evaluation.offline import offline_evaluator
from imanip.experiment_config import EXPERIMENT_KEYS, ExperimentConfig
from imanip.recipes import resolve_config
from synthetic_data import synthetic_dataset

SKILLS = ["open_drawer", "slide_block"]


def marked(n, seed, skill):
    ds = synthetic_dataset(n=n, seed=seed, skill=skill)
    ds.data["is_keyframe_obs"] = (torch.arange(n) % 2 == 0).reshape(n, 1)
    return ds


@pytest.fixture
def fake_sim(monkeypatch):
    calls = []
    made = {}

    def fake_prepare(skills, demos, data_dir, seed=0, **_):
        calls.append((list(skills), demos, seed))
        out = {s: marked(8, seed + i, s) for i, s in enumerate(skills)}
        if seed == 0:
            made.update(out)
        return out

    monkeypatch.setattr(experiment, "prepare_datasets", fake_prepare)
    monkeypatch.setattr(experiment, "sim_evaluator", lambda *_, **__: offline_evaluator(made))
    return calls


def config(**over):
    return dict(EXPERIMENT_KEYS, scenario="B1-1N1", skills=SKILLS, methods=["imanip"], steps=2, base_steps=2,
                batch_size=2, warmup_steps=1, episodes=1, logger="none", eval_cache="none", **over)


def test_the_probe_reports_in_the_run_folder_and_changes_nothing_trained(fake_sim, tmp_path):
    plain = experiment.run_experiment(config(), tmp_path / "plain")[0]
    fake_sim.clear()
    probed = experiment.run_experiment(config(probe_at=[0, 1], probe_heldout_demos=2, probe_heldout_seed=7000,
                                              probe_log_every=1), tmp_path / "probed")[0]
    # the held-out demos are recorded from their own seeds, for every skill of the scenario
    assert (SKILLS, 2, 7000) in fake_sim
    run = tmp_path / "probed" / "imanip_seed0"
    rows = read_probe(run / experiment.PROBE_FILE)
    assert json.loads((run / "results.json").read_text())["probe"] == rows == probed["probe"]
    stage1 = [e for e in rows["evals"] if e["stage"] == 1]
    assert [e["step"] for e in stage1] == [0, 1, 2]
    assert set(stage1[-1]["heldout_keyframes"]) == set(SKILLS) == set(stage1[-1]["train_keyframes"])
    # keyframe observations only: half of each synthetic demo's samples
    assert stage1[-1]["train_keyframes"]["slide_block"]["samples"] == 4
    assert [c["step"] for c in rows["curve"] if c["stage"] == 1] == [1, 2]
    for a, b in zip(plain["stages"], probed["stages"]):
        assert a["success"] == b["success"] and a["final_loss"] == b["final_loss"]
    assert "probe" not in plain


def test_a_run_resumes_with_the_probe_added_and_keeps_one_row_per_step(fake_sim, tmp_path):
    out = tmp_path / "out"
    experiment.run_experiment(config(), out, stop_after_stage=0)
    doc = experiment.run_experiment(config(probe_at=[0]), out, resume=True)[0]
    assert [e["step"] for e in doc["probe"]["evals"]] == [0, 2]  # stage 1 only: stage 0 ran unprobed
    # a report written twice (a stage resumed inside) is read once, the first kept
    path = out / "imanip_seed0" / experiment.PROBE_FILE
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines + [lines[0].replace('"train_s"', '"again": 1, "train_s"')]) + "\n")
    assert read_probe(path) == doc["probe"]
    path.write_text(path.read_text() + '{"eval": {"stage": 1, "st\n')
    with pytest.raises(ValueError, match="line 5 is not JSON"):
        read_probe(path)
    # a line cut off by a crash (no newline) is dropped before the resumed run appends
    path.write_text("\n".join(lines) + '\n{"eval": {"stage": 1, "st')
    JsonlSink(path)({"curve": {"stage": 2, "step": 1}})
    assert path.read_text().splitlines() == lines + ['{"curve": {"stage": 2, "step": 1}}']


def test_probe_keys_are_a_section_and_checked():
    class Recipe:
        CONFIG = dict(EXPERIMENT_KEYS)
        BUDGETS = {"smoke": {}, "cpu": {}, "paper": {}}

    cfg = resolve_config(Recipe, ["probe.at=400,0,200", "probe.heldout_demos=5"])
    assert cfg["probe_at"] == [400, 0, 200] and cfg["probe_heldout_demos"] == 5
    assert ExperimentConfig.from_dict(cfg).probe.at == [0, 200, 400]
    assert ExperimentConfig.from_dict(cfg).tree()["probe"]["at"] == [0, 200, 400]
    with pytest.raises(ValueError, match="probe_at must list training steps >= 0"):
        ExperimentConfig.from_dict(dict(cfg, probe_at=[-1]))
    with pytest.raises(ValueError, match="probe_heldout_demos is set but probe_at is empty"):
        ExperimentConfig.from_dict(dict(cfg, probe_at=[]))
    with pytest.raises(ValueError, match="probe.at=x"):
        resolve_config(Recipe, ["probe.at=x"])


def test_a_finished_run_kept_without_its_checkpoint_resumes_as_complete(fake_sim, tmp_path):
    out = tmp_path / "out"
    first = experiment.run_experiment(config(), out)[0]
    run = out / "imanip_seed0"
    (run / "run.pt").unlink()  # published with results, probe and sidecar, not the weights
    again = experiment.run_experiment(config(), out, resume=True)[0]
    assert again["stages"] == first["stages"]
    # an unfinished one cannot resume without its weights: refused, not retrained over
    experiment.run_experiment(config(), tmp_path / "part", stop_after_stage=0)
    (tmp_path / "part" / "imanip_seed0" / "run.pt").unlink()
    with pytest.raises(ValueError, match="holds results from another run"):
        experiment.run_experiment(config(), tmp_path / "part", resume=True)
    with pytest.raises(FileExistsError, match="pass --resume"):
        experiment.run_experiment(config(), out)  # without --resume, a complete folder is still refused
