"""The skill suite the library works with, passed in rather than imported everywhere.

A suite package (``imanip_envs`` ships with the project) registers its tasks with
ManiSkill when imported and exposes ``SKILLS`` (name -> skill class), ``env_id(name)``,
``suites.SUITES`` and, optionally, ``colors.COLORS`` (its palette). The library asks
:func:`skills` for them; the command line fills the registry (:func:`use_suite`) before it
runs anything, and a Python user may register their own package or nothing at all (the first
question then loads the default package).

    from imanip import registry
    registry.use_suite("my_skills")   # a package laid out like imanip_envs
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Optional

DEFAULT_SUITE_PACKAGE = "imanip_envs"


@dataclass
class SkillPackage:
    """The installed skill package: what the library needs of it (its skills' classes and
    environment ids, and the suites it declares, each a :class:`~imanip.suite.Suite`)."""

    package: str
    #: skill name -> its SkillEnv class
    classes: dict = field(default_factory=dict)
    #: skill name -> its registered environment id
    env_ids: dict = field(default_factory=dict)
    #: suite name -> Suite (ordered skill lists)
    suites: dict = field(default_factory=dict)
    #: colour word -> the (r, g, b, a) albedo its scenes paint objects of that colour with
    #: (``<package>.colors.COLORS``, optional; read by imanip.transforms.colour_swap)
    colors: dict = field(default_factory=dict)

    def env_id(self, skill: str) -> str:
        """The registered id of a skill name (ids are accepted as they are)."""
        if skill in self.env_ids.values():
            return skill
        if skill not in self.env_ids:
            raise KeyError(f"unknown skill {skill!r}; known skills: {', '.join(sorted(self.env_ids))}")
        return self.env_ids[skill]

    def skill_class(self, skill: str):
        if skill not in self.classes:
            raise KeyError(f"unknown skill {skill!r}; known skills: {', '.join(sorted(self.classes))}")
        return self.classes[skill]

    def check(self, names, what: str = "skills") -> None:
        unknown = [s for s in names if s not in self.classes]
        if unknown:
            raise ValueError(f"{what} {unknown} are not in the suite; known: {sorted(self.classes)}")


_current: Optional[SkillPackage] = None


def use_suite(package: str = DEFAULT_SUITE_PACKAGE) -> SkillPackage:
    """Import a suite package (registering its tasks) and make it the library's suite."""
    global _current
    try:
        module = importlib.import_module(package)
    except ImportError as exc:
        raise ValueError(f"skill suite package {package!r} cannot be imported ({exc})") from exc
    for name in ("SKILLS", "ENV_IDS"):
        if not hasattr(module, name):
            raise ValueError(f"skill suite package {package!r} has no {name}")
    _current = SkillPackage(package, dict(module.SKILLS), dict(module.ENV_IDS),
                            _optional_table(package, "suites", "SUITES"), _optional_table(package, "colors", "COLORS"))
    return _current


def _optional_table(package: str, module: str, name: str) -> dict:
    """``<package>.<module>.<name>`` as a dict, or {} where the suite does not declare it."""
    try:
        return dict(getattr(importlib.import_module(f"{package}.{module}"), name))
    except (ImportError, AttributeError):
        return {}


def skills() -> SkillPackage:
    """The registered suite (the default package, loaded once, when none was registered)."""
    return _current if _current is not None else use_suite()
