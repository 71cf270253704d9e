"""An experiment's settings: one typed configuration of sections, checked when it is built.

:class:`ExperimentConfig` is the sections of :mod:`imanip.config_sections` (data, train,
policy, learner, method, eval, probe, run), each a dataclass that checks its own fields.
Recipes and ``--set key=value`` speak in flat keys (``steps``, ``probe_at``) or dotted ones
(``train.steps``); :meth:`ExperimentConfig.from_dict` places each where it lives and
:meth:`ExperimentConfig.to_dict` gives the flat form back (what results files and stored
runs hold, so runs written before the sections existed resume unchanged). Keys a recipe adds
for itself (``selectors``, ``new``, ...) travel in ``extra``. A method option left at
``None`` keeps each method's own value.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from . import config_tree
from .config_sections import (EVAL_CACHE, LOGGERS, SECTION_TYPES, DataSection, EvalSection,  # noqa: F401 (re-exported)
                              LearnerSection, MethodSection, PolicySection, ProbeSection, RunSection, TrainSection)
from .continual.methods import preset
from .continual.plugins import PLUGINS


@dataclass
class ExperimentConfig:
    data: DataSection = field(default_factory=DataSection)
    train: TrainSection = field(default_factory=TrainSection)
    policy: PolicySection = field(default_factory=PolicySection)
    learner: LearnerSection = field(default_factory=LearnerSection)
    method: MethodSection = field(default_factory=MethodSection)
    eval: EvalSection = field(default_factory=EvalSection)
    probe: ProbeSection = field(default_factory=ProbeSection)
    run: RunSection = field(default_factory=RunSection)
    #: keys a recipe defines for itself
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        # The open sections, each checked by its owner: any key there is one of its fields.
        for section, values in (("train", self.train.other), ("policy", self.policy.overrides)):
            for name in values:
                config_tree.place(f"{section}.{name}")
        config_tree.check_owner("train", self.train.other, lambda: self.train_config(0))
        config_tree.check_owner("policy", self.policy.overrides, self.policy_config)

    def value(self, key: str):
        """The value of a flat key (``steps``, ``probe_at``, ``policy``), or of a recipe's own."""
        if key in config_tree.FLAT:
            section, name = config_tree.FLAT[key]
            return getattr(getattr(self, section), name)
        return self.extra[key]

    def train_config(self, seed: int):
        """The stage training configuration of one run (seed ``seed``): built here only."""
        return self.train.train_config(seed)

    def policy_config(self):
        """The policy size with the overrides (the workspace and low_dim come from the demos)."""
        return self.policy.policy_config()

    def tree(self) -> dict:
        """The resolved configuration, section by section: every field of every part, as a
        run uses it (``imanip run --print-config``; each run folder keeps it as config.json)."""
        out = {section: {name: self.value(key) for name, key in names.items()}
               for section, names in config_tree.SECTIONS.items()}
        train = dataclasses.asdict(self.train_config(self.learner.seeds[0]))
        train.pop("seed")
        out["train"] = train
        policy = dataclasses.asdict(self.policy_config())
        for name, source in config_tree.OWNED_ELSEWHERE["policy"].items():
            policy[name] = f"from {source}"
        out["policy"] = dict(size=self.policy.size, **policy)
        out["method"]["resolved"] = {m: method_from(self, m).spec() for m in self.method.methods}
        if self.extra:
            out["extra"] = dict(self.extra)
        return json_ready(out)

    @classmethod
    def field_types(cls) -> dict:
        """Flat key -> its field's type."""
        return dict(config_tree.FLAT_TYPES)

    @classmethod
    def from_dict(cls, data: dict) -> "ExperimentConfig":
        """Flat keys, dotted keys and section dicts (``train={...}``) -> the configuration."""
        if isinstance(data, cls):
            return data
        data = config_tree.unfold(data)
        types = cls.field_types()
        optional = {k for k, kind in types.items() if type(None) in typing.get_args(kind)}
        # An empty string leaves an option unset; a number is always a number, range-checked
        # (no sentinel: "the method's own value" is None, written `--set key=none`).
        sections: dict = {name: {} for name in SECTION_TYPES}
        for key, value in data.items():
            if key in types:
                section, name = config_tree.FLAT[key]
                sections[section][name] = None if value == "" and key in optional else value
        extra = dict(data.get("extra", {}), **{k: v for k, v in data.items() if k not in types and k != "extra"})
        return cls(**{name: SECTION_TYPES[name](**values) for name, values in sections.items()}, extra=extra)

    def to_dict(self) -> dict:
        """The flat form: every key with its value, the recipe's own keys after them."""
        return dict({key: self.value(key) for key in config_tree.FLAT}, **self.extra)

    def eval_cache_dir(self, out) -> Optional[Path]:
        """The folder closed-loop results are kept in for an experiment written to ``out``
        (None: ``eval_cache`` is "none")."""
        cache = self.eval.eval_cache
        if cache == "none":
            return None
        return Path(cache) if cache else Path(out) / EVAL_CACHE

    def method_options(self) -> dict:
        """The method options that were set, as ``Method.configure`` takes them."""
        return self.method.options()


def method_from(cfg, name: str):
    """The preset ``name`` with the experiment's method options applied (checked now, not mid-run).

    An experiment's options apply to every method it runs: main options switch their
    plugin on (or off); a plugin's own options (say ``per_keyframe``) apply to the methods
    that have the plugin once the main options are applied, so ``selector`` on finetune
    brings ``per_keyframe`` along, while ``per_keyframe`` alone adds no replay."""

    changes = ExperimentConfig.from_dict(cfg).method_options()
    mains = {c.main_option for c in PLUGINS.values()}
    # main options first, so the options of a plugin they switch on apply to it too
    method = preset(name).configure(**{k: v for k, v in changes.items() if k in mains})
    present = method.options()
    return method.configure(**{k: v for k, v in changes.items() if k not in mains and k in present})


def json_ready(value):
    """Tuples as lists, recursively (a tree printed as JSON reads back equal)."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


def coerce(key: str, text: str, default):
    """``--set key=text`` as the type of the experiment field ``key`` (a recipe's own key: the
    type of its ``default``), by the one coercion every ``key=value`` goes through
    (:func:`~imanip.config_tree.coerce_field`)."""
    kind = ExperimentConfig.field_types().get(key)
    if kind is None:
        kind = config_tree.kind_of(default)
    return config_tree.coerce_field(key, text, kind)


#: budget presets of the paper-experiment recipes (a recipe may override them); the
#: quickstart's smoke budget is the same, its cpu budget smaller (two base skills)
SMOKE_BUDGET = dict(demos=1, base_steps=10, steps=5, batch_size=2, warmup_steps=2, episodes=1, max_keyframes=4)
#: how batches are drawn outside the smoke budget: half of each keyframe index's draws on
#: its keyframe observation, and never a frame that already stands at its target
#: (docs/results.md, "Frames that stand at their target")
KEYFRAME_SAMPLING = dict(keyframe_share=0.5, arrival_radius=0.03)
#: the study's cpu budget trains without SE(3) augmentation, as the shared base policy
#: (docs/results/base5.json) was trained: its shifts, even of one voxel, kept the
#: instruction from being grounded (docs/results.md, "Reading the instruction" and "Even a
#: small shift"). At 20 demos per skill, 20 scenes did better closed loop than 10 scenes in
#: two variations (47.2 % against 39.2 %), so the demos stay one variation per scene. The
#: quickstart's cpu budget trains without it too (base stage 50 % / 80 %, against 40 % / 60 %
#: with it).
NO_AUGMENTATION = dict(augment=False)
STUDY_BUDGETS = {
    "smoke": SMOKE_BUDGET,
    "cpu": dict(demos=20, base_steps=6000, steps=2000, batch_size=4, warmup_steps=200, episodes=25,
                **KEYFRAME_SAMPLING, **NO_AUGMENTATION),
    "paper": dict(demos=20, base_steps=100_000, steps=100_000, batch_size=1, lr=0.002, episodes=25, policy="paper",
                  **KEYFRAME_SAMPLING),
}

#: The paper's studies (main table, ablation, replay) at the cpu budget: every method starts
#: from the shared base policy of the paper's five base skills (trained once, its command and
#: checksum in docs/results/base5.json), so the base stage trains nothing and its closed loop is
#: simulated once for all methods. 800 steps per incremental stage: on B5-1N1 the new skill's
#: held-out match stops rising by 400 steps under finetune and still rises to 800 under the
#: skill heads (docs/results.md, "The main table"). The stage probe runs throughout (the
#: training and held-out keyframe match of every skill at 0, 200, 400 and 800 steps).
SHARED_BASE = "docs/results/policies/base5.pt"
STUDY_FROM_SHARED_BASE = dict(STUDY_BUDGETS["cpu"], base_policy=SHARED_BASE, base_steps=0, steps=800,
                              probe_at=[0, 200, 400], probe_heldout_demos=5)

#: every key an experiment understands, with its default (recipes add their own on top)
EXPERIMENT_KEYS = ExperimentConfig().to_dict()
