import json
import subprocess
import sys

import pytest

import imanip_envs


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "imanip.cli", *args], capture_output=True, text=True)


@pytest.mark.slow
def test_skills_json_lists_every_skill():
    out = _cli("skills", "--json", "--measure", "0")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert {r["name"] for r in rows} == set(imanip_envs.SKILLS)
    for r in rows:
        assert {"name", "variation_types", "variation_count", "instruction_templates", "horizon", "mean_keyframes"} <= set(r)


@pytest.mark.slow
@pytest.mark.sim
def test_skills_measures_mean_keyframes(simulator):
    out = _cli("skills", "--json", "--measure", "1")
    rows = {r["name"]: r for r in json.loads(out.stdout)}
    assert rows["open_drawer"]["mean_keyframes"] >= 3


@pytest.mark.slow
@pytest.mark.sim
def test_record_prints_one_json_line(simulator, tmp_path):
    out = _cli("record", "--skill", "open_drawer", "--episodes", "1", "--out", str(tmp_path / "ds"), "--seed", "3")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout.strip().splitlines()[-1])
    assert {"skill", "attempted", "succeeded", "keyframes_mean", "seconds"} <= set(data)
    assert data["succeeded"] == 1 and (tmp_path / "ds" / "meta.json").is_file()


@pytest.mark.slow
def test_record_refuses_an_unknown_skill(tmp_path):
    out = _cli("record", "--skill", "fly", "--episodes", "1", "--out", str(tmp_path / "ds"))
    assert out.returncode == 1
    assert "unknown skill 'fly'" in out.stderr and "Traceback" not in out.stderr
