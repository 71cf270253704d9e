"""One step from a base policy file: the scenario and skill order it implies, bad input named."""

import json

import pytest

from imanip.new_skills import base_skills, new_skill_config


@pytest.fixture
def base(tmp_path):
    path = tmp_path / "base.pt"
    path.write_bytes(b"weights")  # only the sidecar is read
    path.with_suffix(".json").write_text(json.dumps({"skills": ["open_drawer", "turn_tap"]}))
    return path


def test_the_base_files_skills_come_first(base):
    cfg = new_skill_config({"base_policy": str(base), "new": "slide_block", "base_steps": 6000, "steps": 5})
    assert cfg["scenario"] == "B2-1N1" and cfg["skills"] == ["open_drawer", "turn_tap", "slide_block"]
    assert cfg["base_steps"] == 0 and cfg["steps"] == 5 and cfg["old"] == base_skills(base)
    named = new_skill_config({"base_policy": str(base), "new": ["slide_block", "close_jar"], "old": ["turn_tap"]})
    assert named["scenario"] == "B1-1N2" and named["skills"] == ["turn_tap", "slide_block", "close_jar"]


def test_bad_input_is_named(base, tmp_path):
    with pytest.raises(ValueError, match="need base_policy"):
        new_skill_config({"new": "slide_block"})
    with pytest.raises(FileNotFoundError, match="no such file"):
        new_skill_config({"base_policy": str(tmp_path / "none.pt"), "new": "slide_block"})
    with pytest.raises(ValueError, match="name the skills"):
        new_skill_config({"base_policy": str(base), "new": []})
    with pytest.raises(ValueError, match=r"\['turn_tap'\] are both old and new"):
        new_skill_config({"base_policy": str(base), "new": "turn_tap"})
    with pytest.raises(ValueError, match="no_such_skill"):
        new_skill_config({"base_policy": str(base), "new": "no_such_skill"})
    base.with_suffix(".json").write_text("{}")
    with pytest.raises(ValueError, match="names no skills"):
        new_skill_config({"base_policy": str(base), "new": "slide_block"})
