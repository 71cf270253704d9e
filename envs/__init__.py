"""The imanip skill suite: ManiSkill3 tasks with variations, instructions and scripted experts.

Importing the package registers every skill with gymnasium/ManiSkill under
``imanip/<Name>-v1``. Every module of this package that defines a
:class:`~imanip.envs.skill.SkillEnv` subclass with a ``skill_name`` is a skill: adding a
skill is adding a file. :data:`SKILLS` maps skill names to their classes, and
:func:`env_id` a skill name to its registered id.
"""

from __future__ import annotations

import importlib
import pkgutil

from imanip.envs.skill import SkillEnv

SKILLS: dict[str, type] = {}
ENV_IDS: dict[str, str] = {}


def _discover() -> None:
    from mani_skill.utils.registration import REGISTERED_ENVS

    for info in pkgutil.iter_modules(__path__):
        module = importlib.import_module(f"{__name__}.{info.name}")
        for obj in vars(module).values():
            if (
                isinstance(obj, type)
                and issubclass(obj, SkillEnv)
                and obj.__module__ == module.__name__
                and obj.skill_name
            ):
                SKILLS[obj.skill_name] = obj
    for env_id, spec in REGISTERED_ENVS.items():
        for name, cls in SKILLS.items():
            if spec.cls is cls:
                ENV_IDS[name] = env_id


def env_id(skill: str) -> str:
    """The registered id of a skill name (ids are accepted as they are)."""
    if skill in ENV_IDS.values():
        return skill
    if skill not in ENV_IDS:
        raise KeyError(f"unknown skill {skill!r}; known skills: {', '.join(sorted(ENV_IDS))}")
    return ENV_IDS[skill]


_discover()
