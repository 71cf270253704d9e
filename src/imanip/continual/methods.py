"""Continual methods as lists of plugins: replay, growth, freezing, regularisation.

A :class:`Method` is a name and configured plugins (:mod:`imanip.continual.plugins`); the
learner calls their hooks stage by stage. Presets rebuild the paper's methods and the usual
baselines; options are changed by name, whichever plugin owns them::

    m = preset("imanip")                       # the paper's iManip
    m = m.configure(selector="herding")        # ... with herding replay instead
    m = m.configure(distill_weight=0)          # ... without distillation (plugin removed)
    m = Method("mine", (Replay("random"), MyPlugin(0.1)))   # a new method: plugins only
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .plugins import (
    EWC, FREEZE_POLICIES, PLUGINS, Distillation, Extension, Freeze, JointTraining, LwF, Plugin, Prompts, Replay,
    SkillAdapters, SkillHeads, check_hooks,
)

#: values of a plugin's main option that mean "without this plugin"
OFF = (None, 0, 0.0, "none", "", False)


@dataclass(frozen=True)
class Method:
    name: str
    plugins: tuple = ()

    def __post_init__(self):
        plugins = tuple(self.plugins)
        bad = [p for p in plugins if not isinstance(p, Plugin)]
        if bad:
            raise TypeError(f"method {self.name}: plugins must be Plugin instances, got {[type(p).__name__ for p in bad]}")
        for p in plugins:
            check_hooks(p)
        kinds = [p.kind for p in plugins if p.kind]
        twice = sorted({k for k in kinds if kinds.count(k) > 1})
        if twice:
            raise ValueError(f"method {self.name}: plugin(s) {twice} given twice")
        object.__setattr__(self, "plugins", plugins)

    def plugin(self, kind: str):
        """The plugin of this ``kind``, or None."""
        return next((p for p in self.plugins if p.kind == kind), None)

    def option(self, name: str, default: Any = None) -> Any:
        """An option's value, whichever plugin owns it (``default`` when none does)."""
        for p in self.plugins:
            if name in p.option_names():
                return getattr(p, name)
        return default

    def options(self) -> dict:
        """Every option of every plugin, by name (the method's flat view)."""
        out = {}
        for p in self.plugins:
            out.update(p.options())
        return out

    def configure(self, **changes) -> "Method":
        """A copy with options changed by name. A plugin's main option (``selector``,
        ``distill_weight``, ``prompt_length``, ...) set to ``None``/0/"none" removes it, and set
        on a method without it adds it with its other options at their defaults."""
        plugins = list(self.plugins)
        for key, value in changes.items():
            if key == "name":
                continue
            owner = next((i for i, p in enumerate(plugins) if key in p.option_names()), None)
            if owner is not None:
                p = plugins[owner]
                if key == p.main_option and _off(value):
                    plugins.pop(owner)
                else:
                    plugins[owner] = dataclasses.replace(p, **{key: _as_option(value)})
                continue
            cls = next((c for c in PLUGINS.values() if c.main_option == key), None)
            if cls is not None:
                if not _off(value):
                    plugins.append(cls(**{key: _as_option(value)}))
                continue
            owners = sorted(c.kind for c in PLUGINS.values() if key in c.option_names())
            if owners:
                raise ValueError(f"method {self.name}: option {key!r} belongs to the {'/'.join(owners)} plugin, which "
                                 f"this method does not use (switch it on with "
                                 f"{'/'.join(PLUGINS[o].main_option for o in owners)}=...)")
            known = sorted({n for c in PLUGINS.values() for n in c.option_names()})
            raise ValueError(f"method {self.name}: unknown option {key!r}; the options are {known}")
        return Method(changes.get("name", self.name), tuple(plugins))

    def spec(self) -> dict:
        """Plain data: the name and every plugin with its options."""
        return dict(name=self.name, plugins=[p.spec() for p in self.plugins])


def _off(value) -> bool:
    return any(value is v or (type(value) is type(v) and value == v) for v in OFF)


def _as_option(value):
    return tuple(value) if isinstance(value, list) else value


def finetune() -> Method:
    return Method("finetune")


def joint() -> Method:
    return Method("joint", (JointTraining(),))


def er() -> Method:
    return Method("er", (Replay("random"),))


def tib() -> Method:
    """The paper's traditional incremental baseline: herding replay (iCaRL) + distillation (EEIL)."""
    return Method("tib", (Replay("herding"), Distillation(0.01)))


def ewc() -> Method:
    return Method("ewc", (EWC(100.0),))


def lwf() -> Method:
    return Method("lwf", (LwF(1.0),))


def imanip_method() -> Method:
    """iManip: temporal replay (2 per keyframe), Extendable PerceiverIO (prompts 16, d_new 8),
    encoder and old PerceiverIO frozen, distillation with lambda_dis = 0.01."""
    return Method("imanip", (Replay("temporal", per_keyframe=2), Prompts(16), Extension(8),
                             Freeze("encoder+perceiver"), Distillation(0.01)))


def imanip_heads() -> Method:
    """iManip with a decoder of its own per new skill (beyond the paper, plugins/heads.py): the
    shared decoder, which iManip leaves trainable and through which a shared base forgets,
    is frozen from the first incremental stage on, and the stage's prompts and W_Q/W_K columns
    are read by the new skill's samples only: the old skills' outputs stay bit-identical (its
    replay and distillation then train nothing an old skill reads)."""
    return Method("imanip_heads", imanip_method().plugins + (SkillHeads(),))


def heads() -> Method:
    """iManip's growth and freezing with a decoder per new skill, without replay or distillation
    (beyond the paper): under per-skill heads, which own the stage's prompts and W_Q/W_K columns,
    no trainable parameter is read by an old skill's samples, so both would only cost the new
    skill (half of each batch, a teacher's forward pass). Measured on B2-1N1: the old skills as with imanip_heads, steps 2.4x faster
    (docs/lab/2026-12-20-what-the-new-skill-needs.md)."""
    return Method("heads", (Prompts(16), Extension(8), Freeze("encoder+perceiver"), SkillHeads()))


def heads_contrast() -> Method:
    """``heads`` where each new skill gets its own copy of the voxel encoder, the word
    embeddings and the decoder, trained with the instruction contrast (beyond the paper:
    the same observation under another of the skill's instructions must not lead to the
    demonstrated action). It needs demos that show each scene under several instructions
    (``new_variations_per_scene``); with one instruction per scene the contrast switches
    itself off. Measured on B2-1N1 with 60 such demos: docs/results.md, "The continual stage"."""
    return heads().configure(name="heads_contrast", head_parts="encoder+language+decoder", contrast_weight=1.0)


def adapters() -> Method:
    """Per-skill low-rank adapters on the frozen base (beyond the paper, plugins/adapters.py):
    each new skill a rank-4 update of every encoder and decoder layer, read by its rows only,
    learning at 3x the stage's rate. Chosen as the study's own method on B5-1N1 by the
    new skill on the held-out seeds 200000+ (docs/results.md, "Per-skill adapters")."""
    return Method("adapters", (SkillAdapters(),))


def r1() -> Method:
    return Method("r1")


def r2() -> Method:
    return Method("r2", (Replay("temporal"),))


def r3() -> Method:
    return imanip_method().configure(name="r3", distill_weight=0)


PRESETS = {
    "finetune": finetune, "joint": joint, "er": er, "tib": tib, "ewc": ewc, "lwf": lwf,
    "imanip": imanip_method, "imanip_heads": imanip_heads, "heads": heads,
    "heads_contrast": heads_contrast, "adapters": adapters, "r1": r1, "r2": r2, "r3": r3,
}


def preset(name: str) -> Method:
    if name not in PRESETS:
        raise ValueError(f"unknown method {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]()


__all__ = ["Method", "PRESETS", "preset", "FREEZE_POLICIES"]
