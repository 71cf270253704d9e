"""Bad input to the command line: exit non-zero with one line naming the problem, no traceback."""

import json
import pickle

import pytest
import torch

from imanip.cli import main
from imanip.training.checkpoint import save_policy
from imanip.models.factory import make_policy
from synthetic_data import synthetic_dataset


def fails(capsys, argv, *needles, code=1):
    """``imanip argv`` exits with ``code`` and one stderr line holding every needle."""
    try:
        got = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        got = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert got == code, f"exit {got}, stderr {err}"
    assert err and "Traceback" not in "\n".join(err)
    assert all(n in err[-1] for n in needles), err[-1]
    return err[-1]


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "policy.pt"
    save_policy(make_policy("cpu", seed=0), path, skills=["turn_tap"])
    return path


def test_damaged_or_foreign_checkpoints(capsys, tmp_path, policy_file):
    data = policy_file.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 3])
    (tmp_path / "empty.pt").write_bytes(b"")
    with open(tmp_path / "planted.pt", "wb") as f:
        pickle.dump({"policy": print}, f)
    fails(capsys, ["eval", str(tmp_path / "cut.pt")], "cut.pt", "truncated")
    fails(capsys, ["eval", str(tmp_path / "empty.pt")], "empty.pt", "empty")
    fails(capsys, ["eval", str(tmp_path / "planted.pt")], "planted.pt", "pickled")
    fails(capsys, ["eval", str(tmp_path / "absent.pt")], "absent.pt", "no such")
    # A copy whose bytes changed after writing: the sidecar's checksum says so.
    raw = bytearray(data)
    raw[len(raw) // 2: len(raw) // 2 + 24] = bytes(24)
    bad = tmp_path / "flipped" / "policy.pt"
    bad.parent.mkdir()
    bad.write_bytes(bytes(raw))
    (bad.parent / "policy.json").write_bytes(policy_file.with_suffix(".json").read_bytes())
    fails(capsys, ["eval", str(bad)], "corrupted")


def test_a_checkpoint_of_another_shape_is_named(capsys, tmp_path, policy_file):
    ckpt = torch.load(policy_file, weights_only=True)
    state = ckpt["policy"]["state_dict"]
    dropped = sorted(state)[0]
    del state[dropped]
    torch.save(ckpt, tmp_path / "missing.pt")
    fails(capsys, ["eval", str(tmp_path / "missing.pt")], "missing", dropped)
    ckpt = torch.load(policy_file, weights_only=True)
    name = next(k for k, v in ckpt["policy"]["state_dict"].items() if v.ndim == 2)
    ckpt["policy"]["state_dict"][name] = torch.zeros(3, 3)
    torch.save(ckpt, tmp_path / "shape.pt")
    fails(capsys, ["eval", str(tmp_path / "shape.pt")], name, "shape [3, 3]")
    ckpt = torch.load(policy_file, weights_only=True)
    ckpt["policy"]["state_dict"][name] = torch.full_like(ckpt["policy"]["state_dict"][name], float("nan"))
    torch.save(ckpt, tmp_path / "nan.pt")
    fails(capsys, ["eval", str(tmp_path / "nan.pt")], name, "NaN")


def test_out_of_range_values(capsys, policy_file, tmp_path):
    fails(capsys, ["eval", str(policy_file), "--episodes", "0"], "--episodes", ">= 1", code=2)
    fails(capsys, ["eval", str(policy_file), "--seed-base", "-1"], "--seed-base", ">= 0", code=2)
    fails(capsys, ["train", "--data", "x", "--out", str(tmp_path), "--lr", "nan"], "--lr", code=2)
    fails(capsys, ["record", "--skills", "turn_tap", "--demos", "-3", "--out", str(tmp_path)], "--demos", code=2)
    fails(capsys, ["record", "--skill", "turn_tap", "--episodes", "-3", "--out", str(tmp_path)], "--episodes", code=2)
    fails(capsys, ["train", "--data", "x", "--out", str(tmp_path), "--grad-clip", "-1"], "--grad-clip", ">= 0", code=2)
    fails(capsys, ["run", "recipes/quickstart.py", "--stop-after-stage", "-1"], "--stop-after-stage", code=2)


def test_malformed_results_and_datasets(capsys, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    doc = dict(scenario="B1-1N1", skills=["a", "b"], method="x",
               stages=[dict(new=["a"], learned=["a"], success=None)])
    (run / "results.json").write_text(json.dumps(doc))
    fails(capsys, ["report", str(run)], "results.json", "success")
    (run / "results.json").write_text("{")
    fails(capsys, ["report", str(run)], "results.json", "JSON")
    ds = synthetic_dataset(n=4).save(tmp_path / "ds")
    meta = json.loads((ds / "meta.json").read_text())
    (ds / "meta.json").write_text(json.dumps(dict(meta, samples=99)))
    fails(capsys, ["train", "--data", str(ds), "--out", str(tmp_path / "t"), "--steps", "1"], "99")


def test_nothing_is_overwritten_without_asking(capsys, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.md").write_text("keep")
    fails(capsys, ["record", "--skills", "turn_tap", "--demos", "1", "--out", str(out)], "notes.md")
    ds = synthetic_dataset(n=4).save(tmp_path / "ds")
    line = fails(capsys, ["record", "--skills", "turn_tap", "--demos", "1", "--out", str(ds)], "--overwrite")
    assert "--resume" not in line, "record cannot continue a dataset"
    fails(capsys, ["train", "--data", str(ds), "--out", str(out), "--steps", "1"], "notes.md")
    assert (out / "notes.md").read_text() == "keep"
    traj = tmp_path / "demos.h5"
    traj.write_bytes(b"theirs")
    fails(capsys, ["record", "--skills", "turn_tap", "--demos", "1", "--out", str(tmp_path / "new"),
                   "--trajectory", str(traj)], "demos.h5", "--overwrite")
    fails(capsys, ["record", "--skills", "turn_tap", "--demos", "1", "--out", str(tmp_path / "new"),
                   "--trajectory", str(tmp_path / "demos.hdf")], "ends in .h5")
    fails(capsys, ["record", "--skills", "turn_tap,open_drawer", "--demos", "1", "--out", str(tmp_path / "new")],
          "turn_tap,open_drawer", "one skill")
    assert traj.read_bytes() == b"theirs" and not (tmp_path / "new").exists()


def test_trajectory_files_that_cannot_be_imported(capsys, tmp_path):
    fails(capsys, ["import-trajectory", str(tmp_path / "none.h5"), "--out", str(tmp_path / "ds")], "none.h5")
    (tmp_path / "bad.h5").write_bytes(b"not hdf5")
    (tmp_path / "bad.json").write_text("{")
    fails(capsys, ["import-trajectory", str(tmp_path / "bad.h5"), "--out", str(tmp_path / "ds")], "bad.json", "not JSON")


def test_several_checkpoints_are_evaluated_as_one_ensemble(capsys, monkeypatch, tmp_path, policy_file):
    import imanip.evaluation as evaluation
    from imanip.evaluation.ensemble import PolicyEnsemble

    other = tmp_path / "other.pt"
    save_policy(make_policy("cpu", seed=1), other, skills=["turn_tap"])
    seen = {}

    def fake(module, skills, episodes, **kwargs):
        seen.update(module=module, skills=list(skills))
        row = dict(success=0.5, successes=1, episodes=2, seconds_per_episode=1.0, failures={}, by_variation=[],
                   seed_base=kwargs["seed_base"])
        return {"turn_tap": row, "_seconds": 2.0}

    monkeypatch.setattr(evaluation, "evaluate_skills", fake)
    assert main(["eval", str(policy_file), str(other), "--episodes", "2", "--json"]) == 0
    assert isinstance(seen["module"], PolicyEnsemble) and len(seen["module"].members) == 2
    assert seen["skills"] == ["turn_tap"]
    assert json.loads(capsys.readouterr().out)["turn_tap"]["success"] == 0.5


def test_an_ensemble_of_mismatched_checkpoints_is_refused(capsys, tmp_path, policy_file):
    coarse = tmp_path / "coarse.pt"
    save_policy(make_policy("cpu", seed=1, voxel_size=16), coarse, skills=["turn_tap"])
    fails(capsys, ["eval", str(policy_file), str(coarse)], str(coarse), "voxel_size")
    drawer = tmp_path / "drawer.pt"
    save_policy(make_policy("cpu", seed=1), drawer, skills=["open_drawer"])
    fails(capsys, ["eval", str(policy_file), str(drawer)], "different skills", "--skills")


def test_guidance_wraps_the_policy_and_its_settings_are_checked(capsys, monkeypatch, policy_file):
    import imanip.evaluation as evaluation
    from imanip.evaluation.guidance import InstructionGuidance

    seen = {}

    def fake(module, skills, episodes, **kwargs):
        seen["module"] = module
        row = dict(success=0.0, successes=0, episodes=1, seconds_per_episode=1.0, failures={}, by_variation=[],
                   seed_base=kwargs["seed_base"])
        return {"turn_tap": row, "_seconds": 1.0}

    monkeypatch.setattr(evaluation, "evaluate_skills", fake)
    assert main(["eval", str(policy_file), "--episodes", "1", "--guidance", "2", "--json"]) == 0
    capsys.readouterr()
    assert isinstance(seen["module"], InstructionGuidance) and seen["module"].weight == 2.0
    assert len(seen["module"].instructions["turn_tap"]) == 2
    fails(capsys, ["eval", str(policy_file), "--guidance", "-1"], "--guidance", "positive", code=2)
    fails(capsys, ["eval", str(policy_file), "--guidance", "1", "--plausibility", "2"], "plausibility", "(0, 1]")


def test_plausibility_needs_guidance(capsys, policy_file):
    fails(capsys, ["eval", str(policy_file), "--plausibility", "0.5"], "--plausibility", "--guidance")


def test_a_policy_damaged_inside_is_refused_at_load_without_its_sidecar(capsys, tmp_path, policy_file):
    raw = bytearray(policy_file.read_bytes())
    raw[len(raw) // 2: len(raw) // 2 + 24] = bytes(24)  # inside the weights: torch alone loads it
    bad = tmp_path / "policy.pt"  # no policy.json beside it
    bad.write_bytes(bytes(raw))
    fails(capsys, ["eval", str(bad)], str(bad), "CRC-32")


def test_a_nan_anywhere_in_a_policy_file_is_named(capsys, tmp_path, policy_file):
    ckpt = torch.load(policy_file, weights_only=True)
    ckpt["bounds"] = torch.tensor([0.0, 0.0, 0.0, float("nan"), 1.0, 1.0])
    torch.save(ckpt, tmp_path / "bounds.pt")
    fails(capsys, ["eval", str(tmp_path / "bounds.pt")], "bounds.pt", "/bounds", "NaN")


def test_a_sidecar_given_for_its_policy_is_named(capsys, tmp_path, policy_file):
    side = policy_file.with_suffix(".json")
    line = fails(capsys, ["eval", str(side)], str(side), "JSON", f"pass {policy_file}")
    assert "pickled" not in line
    (tmp_path / "results.json").write_text("{}")
    fails(capsys, ["eval", str(tmp_path / "results.json")], "results.json", "a JSON file, not a policy checkpoint")


def test_bad_ensembles_and_eval_settings_are_named(capsys, tmp_path, policy_file):
    fails(capsys, ["eval", str(policy_file), str(policy_file.parent / "." / policy_file.name)],
          "same policy file", policy_file.name)
    fails(capsys, ["eval", str(policy_file), "--videos", "2"], "--videos", "--video DIR")
    fails(capsys, ["eval", str(policy_file), "--skills", " , "], "--skills", "names no skill")


def test_an_out_of_range_set_value_fails_before_any_work(capsys, monkeypatch):
    import imanip.distributed

    def started(*args, **kwargs):
        raise AssertionError("the run started before its settings were checked")

    monkeypatch.setattr(imanip.distributed, "init_from_env", started)
    assert fails(capsys, ["run", "recipes/quickstart.py", "--set", "lr=-1"]) == "imanip run: lr must be > 0, got -1"
    for setting, needle in (("demos=-1", "demos must be >= 1, got -1"), ("steps=-1", "steps must be >= 0, got -1"),
                            ("mirror=nan", "mirror must lie in [0, 1]"), ("lr=inf", "lr must be > 0, got inf"),
                            ("keyframe_share=1.5", "keyframe_share must lie in (0, 1)"),
                            ("memory_fraction=2", "memory_fraction must lie in [0, 1]"),
                            ("distill_weight=nan", "distill_weight must be >= 0")):
        fails(capsys, ["run", "recipes/quickstart.py", "--set", setting], needle)


def test_a_finished_run_is_refused_with_both_ways_on(capsys, tmp_path):
    ds = synthetic_dataset(n=4).save(tmp_path / "ds")
    out = tmp_path / "train"
    out.mkdir()
    (out / "policy.pt").write_bytes(b"an earlier run's")
    fails(capsys, ["train", "--data", str(ds), "--out", str(out), "--steps", "1"],
          "policy.pt", "--resume to continue it", "--overwrite to replace it")
