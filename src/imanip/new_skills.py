"""One incremental step from a trained base policy: the scenario ``B<n>-1N<m>`` it implies.

The continual findings that compare methods on a new skill (B5-1N1 from the shared base)
need no base training: the base policy file names the skills it was trained on (its JSON
sidecar's ``skills``), the experiment adds ``new`` after them. :func:`new_skill_config`
turns the experiment keys ``new`` (and optionally ``old``) into the scenario, the skill
order and ``base_steps=0``, checked before anything is recorded; ``recipes/new_skill.py``
runs it through :func:`~imanip.experiment.run_experiment` like every other recipe.
"""

from __future__ import annotations

from pathlib import Path

from .files import read_json, sidecar
from .registry import skills as registered


def base_skills(path: str | Path) -> list[str]:
    """The skills a policy file was trained on, from its sidecar (else from the file itself)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"base_policy {path}: no such file")
    side = sidecar(path)
    if side.is_file():
        return list(read_json(side, "policy sidecar").get("skills") or [])
    from .training.checkpoint import load_policy

    return list(load_policy(path)[1].get("skills") or [])


def _names(value, key: str) -> list[str]:
    if isinstance(value, str):
        value = value.split(",")
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"{key} must list skill names, got {value!r}")
    return [str(v).strip() for v in value if str(v).strip()]


def new_skill_config(cfg: dict) -> dict:
    """``cfg`` with ``scenario``, ``skills`` and ``base_steps`` set from ``base_policy``,
    ``new`` and ``old`` (default: the base file's skills); the other keys as given."""
    if not cfg.get("base_policy"):
        raise ValueError("new skills need base_policy: a policy file trained on the old skills (imanip train)")
    new = _names(cfg.get("new", []), "new")
    if not new:
        raise ValueError("new: name the skills of the incremental stage (new=slide_block)")
    old = _names(cfg.get("old", []), "old") or base_skills(cfg["base_policy"])
    if not old:
        raise ValueError(f"{cfg['base_policy']} names no skills in its sidecar: give old=skill,skill")
    both = sorted(set(old) & set(new))
    if both:
        raise ValueError(f"skills {both} are both old and new")
    registered().check(old + new)
    return dict(cfg, old=old, new=new, skills=old + new, scenario=f"B{len(old)}-1N{len(new)}", base_steps=0)
