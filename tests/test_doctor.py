import json
import os
import subprocess
import sys

from imanip.doctor import PACKAGES, run_checks


def _doctor(env=None):
    return subprocess.run(
        [sys.executable, "-m", "imanip.cli", "doctor", "--json"], capture_output=True, text=True, env=env
    )


def test_doctor_reports_versions_and_render_device():
    report = run_checks()
    assert report.ok, report.problems
    assert set(report.versions) == set(PACKAGES)
    assert all(report.versions.values())
    assert report.render.device


def test_doctor_cli_json_exit_zero():
    out = _doctor()
    assert out.returncode == 0, out.stdout + out.stderr
    data = json.loads(out.stdout)
    assert data["render_ok"] is True and data["problems"] == []
    assert data["versions"]["numpy"].startswith("1.")


def test_doctor_names_the_fix_when_vulkan_is_missing(tmp_path):
    env = dict(os.environ)
    # Point the Vulkan loader at a driver list with no driver in it.
    env["VK_ICD_FILENAMES"] = env["VK_DRIVER_FILES"] = str(tmp_path / "none.json")
    out = _doctor(env)
    assert out.returncode == 1
    problems = json.loads(out.stdout)["problems"]
    assert any("Vulkan" in p and "mesa-vulkan-drivers" in p for p in problems), problems


def test_simulator_commands_fail_with_one_sentence(tmp_path):
    env = dict(os.environ)
    env["VK_ICD_FILENAMES"] = env["VK_DRIVER_FILES"] = str(tmp_path / "none.json")
    out = subprocess.run([sys.executable, "-m", "imanip.cli", "smoke"], capture_output=True, text=True, env=env)
    assert out.returncode == 2
    assert "Vulkan" in out.stderr and "Traceback" not in out.stderr
