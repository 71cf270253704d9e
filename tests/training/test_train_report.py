"""``imanip train``'s learning report is benchmarks/learning.py's, number for number and bit for bit.

The pinned file (tests/benchmarks/data/learning_golden.json) is what the old script, with
its own fit loop, resume and probe, printed for these settings before it became a client
of ``imanip train``: the summary and the sha256 of the trained weights. Weights are
bit-identical only on the torch build and kind of CPU they were pinned on (its ``hardware``);
elsewhere the numbers are compared to within float32 rounding and the resumed run against an
uninterrupted one of the same machine.
"""

import hashlib
import json
from pathlib import Path

import pytest
import torch
from synthetic_data import grounded_dataset

from imanip.cli import main
from imanip.hardware import hardware
from imanip.training import load_policy

GOLDEN = json.loads((Path(__file__).parents[1] / "benchmarks" / "data" / "learning_golden.json").read_text())
#: what differs between two runs of one configuration: timings, paths and the command
VARYING = {"train_s", "train_seconds", "steps_per_s", "command", "policy", "policy_sha256"}


#: whether this machine is the one the file was pinned on (another ISA rounds differently)
PINNED_HERE = {k: hardware()[k] for k in GOLDEN["hardware"]} == GOLDEN["hardware"]


def _close(a, b):
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return a == pytest.approx(b, rel=1e-3, abs=1e-5)
    return a == b


def _as_pinned(summary, weights_sha):
    """Equal to the pinned run: bit for bit where it was pinned, to rounding elsewhere."""
    if PINNED_HERE:
        return _steady(summary) == GOLDEN["summary"] and weights_sha == GOLDEN["weights_sha256"]
    return _close(_steady(summary), GOLDEN["summary"])


def _steady(doc):
    if isinstance(doc, dict):
        return {k: _steady(v) for k, v in doc.items() if k not in VARYING}
    if isinstance(doc, list):
        return [_steady(v) for v in doc]
    return doc


def _weights_sha(path):
    h = hashlib.sha256()
    for name, value in load_policy(path)[0].policy.state_dict().items():
        h.update(name.encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    return grounded_dataset(n=8, seed=0).save(root / "train"), grounded_dataset(n=8, seed=5).save(root / "held")


def _train(data, out, *extra):
    train, held = data
    # the old script's settings: --steps 6 --eval-at 2 --log-every 2 --lr 1e-3 --warmup 1 --seed 3
    # --eval-samples 6 --ema 0.5 --checkpoint-every 2, its held-out demos the second set
    return main(["train", "--data", str(train), "--out", str(out), "--steps", "6", "--probe-at", "2",
                 "--log-every", "2", "--threads", "1", "--lr", "1e-3", "--warmup-steps", "1", "--seed", "3",
                 "--heldout-data", str(held), "--probe-samples", "6", "--set", "train.ema_decay=0.5",
                 "--set", "train.checkpoint_every=2", *extra])


def test_a_run_gives_the_old_scripts_weights_and_probe_numbers(data, tmp_path, capsys):
    assert _train(data, tmp_path / "run") == 0
    result = json.loads(capsys.readouterr().out.splitlines()[-1])
    summary = json.loads(Path(result["summary"]).read_text())
    assert result["summary"] == str(tmp_path / "run" / "learning.json")
    assert _as_pinned(summary, _weights_sha(tmp_path / "run" / "policy.pt"))
    assert summary["policy"] == str(tmp_path / "run" / "policy.pt") and summary["command"].startswith("imanip train")
    # each report was written as it came, after the run's setup
    lines = [json.loads(line) for line in (tmp_path / "run" / "learning.jsonl").read_text().splitlines()]
    assert list(lines[0]) == ["run"] and lines[0]["run"]["heldout_samples"] == 8
    assert [row["eval"]["step"] for row in lines if "eval" in row] == [2, 6]


def test_a_run_stopped_and_resumed_continues_exactly(data, tmp_path, capsys):
    out = tmp_path / "run"
    # stopped inside a curve window (rows every 2 steps) and between two checkpoints
    assert _train(data, out, "--stop-at", "3") == 0
    stopped = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert stopped["stopped_at"] == 3 and "summary" not in stopped and not (out / "policy.pt").exists()
    assert _train(data, out, "--resume", "--stop-at", "3") == 0  # nothing left to do before step 3
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["steps_run"] == 0
    assert _train(data, out, "--resume") == 0
    result = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert result["resumed_at"] == 3 and result["steps_run"] == 3
    resumed = json.loads(Path(result["summary"]).read_text())
    assert _as_pinned(resumed, _weights_sha(out / "policy.pt"))
    # and bit for bit the uninterrupted run of this machine
    assert _train(data, tmp_path / "whole") == 0
    whole = json.loads(Path(json.loads(capsys.readouterr().out.splitlines()[-1])["summary"]).read_text())
    assert _steady(resumed) == _steady(whole)
    assert _weights_sha(out / "policy.pt") == _weights_sha(tmp_path / "whole" / "policy.pt")


def test_report_options_are_checked_before_any_demo_is_read(tmp_path, capsys):
    absent = str(tmp_path / "absent")
    for extra, message in ((["--raw-episodes", "2"], "--raw-episodes compares the raw weights"),
                           (["--heldout-data", absent, "--heldout-demos", "3"], "give one"),
                           (["--contrast-samples", "2"], "give --instruction-contrast"),
                           (["--set", "train.mirror=0.5", "--set", "train.mirror=0.1"], "train.mirror is given twice")):
        assert main(["train", "--data", absent, "--out", str(tmp_path / "o"), *extra]) == 1
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--data", absent, "--out", str(tmp_path / "o"), "--probe-at", "0,5"])
    assert "integers >= 1" in capsys.readouterr().err


def test_the_closed_loop_measures_the_average_and_the_raw_weights(data, tmp_path, capsys, monkeypatch):
    import imanip.evaluation

    seen = []

    def evaluate_skills(module, skills, episodes, **options):
        # what the simulator would roll out: the first parameter, to tell the two models apart
        seen.append((episodes, next(module.parameters()).detach().clone(), options))
        return {"_seconds": 1.0, **{s: dict(success=0.5, successes=1, episodes=episodes, failures=[1]) for s in skills}}

    monkeypatch.setattr(imanip.evaluation, "evaluate_skills", evaluate_skills)
    train, _ = data
    assert main(["train", "--data", str(train), "--out", str(tmp_path / "run"), "--steps", "2", "--threads", "1",
                 "--set", "train.ema_decay=0.5", "--episodes", "3", "--raw-episodes", "1", "--candidates", "2",
                 "--summary", str(tmp_path / "summary.json")]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["closed_loop"] == {"toy": 0.5} and summary["raw"]["closed_loop"] == {"toy": 0.5}
    assert summary["closed_loop_detail"]["toy"] == dict(successes=1, episodes=3, failures=[1])
    (raw_n, raw_w, options), (n, final_w, _) = seen
    assert (raw_n, n) == (1, 3) and options["candidates"] == 2 and options["workers"] >= 1
    # the raw weights were put back after their episodes: the saved policy is the average
    assert not torch.equal(raw_w, final_w)
    saved = next(load_policy(tmp_path / "run" / "policy.pt")[0].parameters())
    assert torch.equal(saved, final_w)
    # a probe step past the run is refused before training
    assert main(["train", "--data", str(train), "--out", str(tmp_path / "late"), "--steps", "2",
                 "--probe-at", "5"]) == 1
    assert "--probe-at 5: past the run's last step 2" in capsys.readouterr().err
