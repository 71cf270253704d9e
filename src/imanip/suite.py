"""Suites: ordered lists of skills, defined as data.

A suite is a name and an ordered list of skill names, optionally with the number of
base skills its default scenario starts with. Suites are plain data: build one in Python
(``Suite("mine", ["open_drawer", "slide_block"])``), or load it from a JSON file
``{"name": ..., "skills": [...], "base": n}`` — no library code changes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from .files import read_json
from .registry import skills


@dataclass(frozen=True)
class Suite:
    name: str
    skills: tuple[str, ...]
    base: Optional[int] = None
    description: str = field(default="", compare=False)

    def __post_init__(self):
        object.__setattr__(self, "skills", tuple(self.skills))
        if not self.skills:
            raise ValueError(f"suite {self.name!r}: needs at least one skill")
        dupes = sorted({s for s in self.skills if self.skills.count(s) > 1})
        if dupes:
            raise ValueError(f"suite {self.name!r}: skills listed twice: {dupes}")
        if self.base is not None and not 0 < self.base <= len(self.skills):
            raise ValueError(f"suite {self.name!r}: base must be in [1, {len(self.skills)}], got {self.base}")

    def __len__(self) -> int:
        return len(self.skills)

    def validate(self, known: Optional[set[str]] = None) -> "Suite":
        """Check every skill exists (in ``known``, or in the installed skill suite)."""
        if known is None:
            known = set(skills().classes)
        unknown = [s for s in self.skills if s not in known]
        if unknown:
            raise ValueError(f"suite {self.name!r}: unknown skills {unknown}; known: {sorted(known)}")
        return self

    def reordered(self, order: list[str], name: Optional[str] = None) -> "Suite":
        if sorted(order) != sorted(self.skills):
            raise ValueError(f"suite {self.name!r}: an order must list exactly its skills {list(self.skills)}")
        return Suite(name or f"{self.name}-reordered", tuple(order), self.base)

    @classmethod
    def from_json(cls, path: str | Path) -> "Suite":
        data = read_json(path, "suite", required=("name", "skills"))
        return cls(data["name"], tuple(data["skills"]), data.get("base"), data.get("description", ""))

    def to_json(self) -> str:
        return json.dumps(dict(name=self.name, skills=list(self.skills), base=self.base, description=self.description))
