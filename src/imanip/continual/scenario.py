"""Skill-incremental scenarios: ``Bn-kNm`` (n base skills, then k steps of m new skills)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable, Optional, Sequence

_SPEC = re.compile(r"^B(\d+)-(\d+)N(\d+)$")


@dataclass(frozen=True)
class Stage:
    index: int  # 0 is the base stage
    new: tuple[str, ...]
    learned: tuple[str, ...]  # every skill learned up to and including this stage

    @property
    def old(self) -> tuple[str, ...]:
        return tuple(s for s in self.learned if s not in self.new)


@dataclass(frozen=True)
class Scenario:
    spec: str
    skills: tuple[str, ...]  # the order the skills are learned in
    base: int
    steps: int
    per_step: int

    @classmethod
    def parse(cls, spec: str, skills: Sequence[str], known: Optional[Iterable[str]] = None) -> "Scenario":
        """``Scenario.parse("B5-5N1", suite.skills)``; impossible specs are refused with the
        reason, and with ``known`` (the suite's skill names) so are skills it lacks."""
        m = _SPEC.match(spec.strip())
        if not m:
            raise ValueError(f"scenario {spec!r}: expected the form Bn-kNm, e.g. B5-5N1")
        n, k, mm = (int(x) for x in m.groups())
        skills = tuple(skills)
        if n < 1:
            raise ValueError(f"scenario {spec!r}: needs at least one base skill")
        if k > 0 and mm < 1:
            raise ValueError(f"scenario {spec!r}: each step needs at least one new skill")
        if known is not None:
            known = set(known)
            unknown = [s for s in skills if s not in known]
            if unknown:
                raise ValueError(f"scenario {spec!r}: unknown skill(s) {unknown}; known: {sorted(known)}")
        dupes = sorted({s for s in skills if skills.count(s) > 1})
        if dupes:
            raise ValueError(f"scenario {spec!r}: skills listed twice: {dupes}")
        need = n + k * mm
        if need > len(skills):
            raise ValueError(f"scenario {spec!r} needs {need} skills and the suite has {len(skills)}")
        return cls(spec.strip(), skills[:need], n, k, mm)

    @property
    def stages(self) -> list[Stage]:
        out = [Stage(0, self.skills[: self.base], self.skills[: self.base])]
        for i in range(self.steps):
            lo = self.base + i * self.per_step
            new = self.skills[lo : lo + self.per_step]
            out.append(Stage(i + 1, new, self.skills[: lo + self.per_step]))
        return out

    def __len__(self) -> int:
        return 1 + self.steps
