"""Environment checks: versions, the Vulkan render device, CUDA.

SAPIEN needs a Vulkan device even for state-only simulation, and a missing or too
old driver shows up as a segfault deep in the renderer. The probe therefore runs in
a child process, and its verdict is cached for the life of this process, so every
simulator command pays for it once and fails with one clear sentence.
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import subprocess
import sys
from dataclasses import dataclass, field

PACKAGES = ["torch", "torchrl", "tensordict", "mani_skill", "sapien", "mplib", "numpy", "gymnasium"]

VULKAN_FIX = (
    "install Mesa >= 23 lavapipe (software Vulkan): on Debian 12 run `scripts/setup.sh` as root, "
    "or `apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1` after adding the "
    "bookworm-backports suite; on other systems install your distribution's mesa-vulkan-drivers "
    "or a GPU Vulkan driver"
)

# Runs in a child process: it must survive a renderer crash in the parent's stead.
_PROBE = r"""
import json, sys
out = {}
try:
    import sapien
    sys_ = sapien.render.RenderSystem()
    d = sys_.device
    out["ok"] = True
    out["device"] = getattr(d, "name", str(d))
except Exception as e:  # noqa: BLE001 - reported, not swallowed
    out["ok"] = False
    out["error"] = f"{type(e).__name__}: {e}"
print("IMANIP_PROBE" + json.dumps(out))
"""


class SimulatorUnavailable(RuntimeError):
    """The simulator cannot run here; the message says how to fix it."""


@dataclass
class RenderCheck:
    ok: bool
    device: str | None = None
    error: str | None = None

    def sentence(self) -> str:
        if self.ok:
            return f"Vulkan render device: {self.device}"
        return f"no usable Vulkan render device ({self.error}); fix: {VULKAN_FIX}"


@dataclass
class Report:
    python: str
    versions: dict[str, str | None]
    render: RenderCheck
    cuda: bool
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        return {
            "python": self.python,
            "versions": self.versions,
            "render_device": self.render.device,
            "render_ok": self.render.ok,
            "cuda": self.cuda,
            "problems": self.problems,
        }


def runtime_dir() -> str:
    """Give SAPIEN an XDG_RUNTIME_DIR (it warns on every start without one)."""
    path = os.environ.get("XDG_RUNTIME_DIR")
    if not path or not os.path.isdir(path):
        path = os.path.join("/tmp", f"imanip-runtime-{os.getuid()}")
        os.makedirs(path, mode=0o700, exist_ok=True)
        os.environ["XDG_RUNTIME_DIR"] = path
    return path


def package_version(name: str) -> str | None:
    try:
        from importlib.metadata import version

        dist = {"mani_skill": "mani-skill"}.get(name, name)
        return version(dist)
    except Exception:  # noqa: BLE001
        try:
            return getattr(importlib.import_module(name), "__version__", "unknown")
        except Exception:  # noqa: BLE001
            return None


def probe_rendering(timeout: float = 60.0) -> RenderCheck:
    runtime_dir()
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=os.environ.copy(),
        )
    except subprocess.TimeoutExpired:
        return RenderCheck(ok=False, error=f"render probe timed out after {timeout:.0f} s")
    for line in proc.stdout.splitlines():
        if line.startswith("IMANIP_PROBE"):
            data = json.loads(line[len("IMANIP_PROBE"):])
            return RenderCheck(ok=bool(data.get("ok")), device=data.get("device"), error=data.get("error"))
    tail = (proc.stderr or "").strip().splitlines()[-1:] or [f"exit code {proc.returncode}"]
    return RenderCheck(ok=False, error=f"render probe crashed: {tail[0]}")


def cuda_available() -> bool:
    try:
        import torch

        return bool(torch.cuda.is_available())
    except Exception:  # noqa: BLE001
        return False


def run_checks() -> Report:
    versions = {name: package_version(name) for name in PACKAGES}
    problems = []
    for name, ver in versions.items():
        if ver is None:
            problems.append(f"{name} is not installed; fix: run scripts/setup.sh (or `pip install -e .`)")
    np_ver = versions.get("numpy")
    if np_ver and np_ver.split(".")[0].isdigit() and int(np_ver.split(".")[0]) >= 2:
        problems.append(
            f"numpy {np_ver} is installed but mplib 0.1.1 segfaults with numpy 2; fix: pip install 'numpy<2'"
        )
    render = probe_rendering() if versions.get("sapien") else RenderCheck(False, error="sapien missing")
    if not render.ok:
        problems.append(render.sentence())
    return Report(
        python=platform.python_version(),
        versions=versions,
        render=render,
        cuda=cuda_available(),
        problems=problems,
    )


_SIM_CHECK: RenderCheck | None = None


def ensure_simulator() -> None:
    """Raise :class:`SimulatorUnavailable` once, clearly, if SAPIEN cannot render here."""
    global _SIM_CHECK
    if os.environ.get("IMANIP_SKIP_RENDER_CHECK") == "1":
        runtime_dir()
        return
    if _SIM_CHECK is None:
        _SIM_CHECK = probe_rendering()
    if not _SIM_CHECK.ok:
        raise SimulatorUnavailable(_SIM_CHECK.sentence())


def format_report(report: Report) -> str:
    lines = [f"python      {report.python}"]
    for name, ver in report.versions.items():
        lines.append(f"{name:<11} {ver or 'MISSING'}")
    lines.append(f"render      {report.render.device if report.render.ok else 'UNAVAILABLE'}")
    lines.append(f"cuda        {'yes' if report.cuda else 'no'}")
    if report.problems:
        lines.append("")
        lines.extend(f"problem: {p}" for p in report.problems)
    else:
        lines.append("all checks passed")
    return "\n".join(lines)
