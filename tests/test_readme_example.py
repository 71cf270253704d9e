"""The README's Python example runs as written (only its budgets shrunk, its data synthetic)."""

import re
from pathlib import Path

import pytest

import imanip.experiment as experiment
from imanip.evaluation.offline import offline_evaluator
from synthetic_data import synthetic_dataset

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_readme_python_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no Python example"
    code = blocks[0]
    # The simulator-facing pieces are swapped for synthetic data and offline evaluation.
    made = {}

    def fake_prepare(skills, demos, data_dir, seed=0, keyframes="waypoints"):
        made.update({s: synthetic_dataset(n=8, seed=i, skill=s) for i, s in enumerate(skills)})
        return dict(made)

    monkeypatch.setattr(experiment, "prepare_datasets", fake_prepare)
    monkeypatch.setattr(experiment, "sim_evaluator", lambda episodes, **_: offline_evaluator(made))
    for budget in ("steps=800", "base_steps=2500", "warmup_steps=200"):
        assert budget in code, f"the example no longer says {budget}"
    code = code.replace("steps=800", "steps=2").replace("base_steps=2500", "base_steps=2")
    code = code.replace("warmup_steps=200", "warmup_steps=1").replace('"runs/mine"', repr(str(tmp_path / "mine")))
    monkeypatch.chdir(tmp_path)
    scope: dict = {"__name__": "__main__"}  # run as a script, its guard open
    exec(compile(code, "README.md", "exec"), scope)
    assert len(scope["doc"]["metrics"]["all"]) == 2
    assert (tmp_path / "mine" / "results.json").is_file()
