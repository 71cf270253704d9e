"""The skill suite is passed in: a package registered by name is what the library sees."""

import sys
import types

import pytest

from imanip import registry
from imanip.cli import main


@pytest.fixture
def fake_suite(monkeypatch):
    from imanip.suite import Suite

    pkg = types.ModuleType("fake_skills")
    pkg.SKILLS = {"poke": object, "prod": object}
    pkg.ENV_IDS = {"poke": "fake/Poke-v1", "prod": "fake/Prod-v1"}
    suites = types.ModuleType("fake_skills.suites")
    suites.SUITES = {"pair": Suite("pair", ("prod", "poke"), base=1)}
    monkeypatch.setitem(sys.modules, "fake_skills", pkg)
    monkeypatch.setitem(sys.modules, "fake_skills.suites", suites)
    monkeypatch.setattr(registry, "_current", None)
    yield registry.use_suite("fake_skills")
    registry._current = None


def test_a_registered_package_is_the_suite_everywhere(fake_suite):
    from imanip.experiment import skill_order

    assert registry.skills() is fake_suite
    assert fake_suite.env_id("poke") == "fake/Poke-v1" and fake_suite.env_id("fake/Prod-v1") == "fake/Prod-v1"
    assert skill_order({"suite": "pair"}) == ["prod", "poke"]
    with pytest.raises(ValueError, match=r"\['open_drawer'\] are not in the suite"):
        skill_order({"skills": ["open_drawer"]})
    with pytest.raises(KeyError, match="known skills: poke, prod"):
        fake_suite.env_id("open_drawer")


def test_a_package_that_is_not_a_suite_is_named(capsys, monkeypatch):
    monkeypatch.setattr(registry, "_current", None)
    with pytest.raises(ValueError, match="'no_such_pkg' cannot be imported"):
        registry.use_suite("no_such_pkg")
    monkeypatch.setitem(sys.modules, "half_suite", types.ModuleType("half_suite"))
    with pytest.raises(ValueError, match="has no SKILLS"):
        registry.use_suite("half_suite")
    assert main(["--suite-package", "no_such_pkg", "skills"]) == 1
    assert "no_such_pkg" in capsys.readouterr().err


def test_the_library_imports_no_suite_until_asked():
    import subprocess

    code = ("import sys, imanip.suite, imanip.experiment, imanip.continual, imanip.evaluation, imanip.data.recording; "
            "print('imanip_envs' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
