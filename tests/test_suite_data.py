import json

import pytest

from imanip.suite import Suite


def test_paper_suite_order():
    from imanip_envs.suites import PAPER

    assert PAPER.skills[:5] == ("close_jar", "open_drawer", "sweep_to_dustpan", "meat_off_grill", "turn_tap")
    assert len(PAPER) == 10 and PAPER.base == 5


def test_user_suite_from_json(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"name": "mine", "skills": ["open_drawer", "close_jar"], "base": 1}))
    suite = Suite.from_json(path)
    assert suite.skills == ("open_drawer", "close_jar")
    assert suite.reordered(["close_jar", "open_drawer"]).skills == ("close_jar", "open_drawer")


def test_bad_suites_are_refused(tmp_path):
    with pytest.raises(ValueError, match="listed twice"):
        Suite("x", ("a", "a"))
    with pytest.raises(ValueError, match="base must be"):
        Suite("x", ("a", "b"), base=3)
    with pytest.raises(ValueError, match="unknown skills"):
        Suite("x", ("open_drawer", "fly")).validate()
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"skills": ["a"]}))
    with pytest.raises(ValueError, match=r"missing key\(s\) \['name'\]"):
        Suite.from_json(path)


def test_horizon_classes():
    from imanip.envs.skill import horizon_class

    assert horizon_class(4.9) == "short" and horizon_class(5) == "medium"
    assert horizon_class(10) == "medium" and horizon_class(10.1) == "long"
