import importlib
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _package_dirs(root: Path, prefix: str):
    for init in sorted(root.rglob("__init__.py")):
        rel = init.parent.relative_to(root)
        if "__pycache__" in rel.parts:
            continue
        yield ".".join((prefix, *rel.parts)) if rel.parts else prefix


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = set(_package_dirs(ROOT / "src" / "imanip", "imanip")) | set(_package_dirs(ROOT / "envs", "imanip_envs"))
    assert found - listed == set(), "add these packages to [tool.setuptools] packages"
    assert listed - found == set(), "listed packages without a folder"


def test_imports():
    for name in ["imanip", "imanip.envs", "imanip.doctor", "imanip.cli", "imanip_envs"]:
        importlib.import_module(name)


def test_console_script_is_installed():
    exe = shutil.which("imanip") or str(Path(sys.executable).parent / "imanip")
    out = subprocess.run([exe, "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "doctor" in out.stdout
