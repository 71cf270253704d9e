"""The sections of an experiment's configuration, each a dataclass that checks its own fields.

:class:`~imanip.experiment_config.ExperimentConfig` is these sections. Every field has one
flat key, its name unless its ``metadata["flat"]`` says otherwise (``policy.size`` is
``policy``, ``probe.at`` is ``probe_at``): the keys recipes and ``--set`` have always used,
and the ones stored runs were written with. The dotted keys (``train.steps``), the flags
(``--steps``) and the types ``--set`` coerces to all come from these fields
(:mod:`imanip.config_tree`); nothing keeps a second list of them.
"""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass, field, fields
from typing import Optional

LOGGERS = ("csv", "tensorboard", "wandb", "none", "")
#: the evaluation cache's folder inside the experiment's OUT when ``eval_cache`` is ""
EVAL_CACHE = "eval_cache"


def flat_key(f) -> str:
    """The flat key of a section's field: its name unless ``metadata["flat"]`` names another."""
    return f.metadata.get("flat", f.name)


def _shown(value) -> str:
    """``-1.0`` as ``-1``: a range error quotes the number as it was typed."""
    return str(int(value)) if isinstance(value, float) and value.is_integer() else str(value)


def _finite(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _at_least(obj, keys, low_of):
    for key in keys:
        value, low = getattr(obj, key), low_of(key)
        if not _finite(value) or int(value) < low:
            raise ValueError(f"{key} must be >= {low}, got {_shown(value)}")


@dataclass
class DataSection:
    #: a suite name of the registered skill package, or a suite JSON file
    suite: str = "paper"
    #: overrides the suite's order when given
    skills: list[str] = field(default_factory=list)
    demos: int = 20
    #: record each scene in this many variations (same layout, another instruction)
    variations_per_scene: int = 1
    #: demos of each skill learned after the base stage, and their variations per scene
    #: (None: ``demos`` and ``variations_per_scene``): a new skill may be shown more scenes,
    #: or each scene under more instructions, than the base skills' replay needs
    new_demos: Optional[int] = None
    new_variations_per_scene: Optional[int] = None
    #: each scene's variation: "drawn" by its seed, or "cycled" (seed % count, every one named)
    variation_order: str = "drawn"
    #: recovery samples recorded per keyframe of every demo (imanip.data.recovery; 0: none)
    recovery: int = 0
    data_dir: str = "runs/data"

    def __post_init__(self):
        from .data.choices import VARIATION_ORDERS

        self.skills = list(self.skills)
        if self.variation_order not in VARIATION_ORDERS:
            raise ValueError(f"variation_order {self.variation_order!r}: choose {' or '.join(VARIATION_ORDERS)}")
        _at_least(self, ("demos", "variations_per_scene", "recovery"), lambda k: 0 if k == "recovery" else 1)
        for key, fallback in (("new_demos", "demos"), ("new_variations_per_scene", "variations_per_scene")):
            value = getattr(self, key)
            if value is not None and not (_finite(value) and value >= 1):
                raise ValueError(f"{key} must be >= 1 (or none: {fallback}'s value), got {_shown(value)}")


@dataclass
class TrainSection:
    steps: int = 1000
    batch_size: int = 4
    lr: float = 1e-3
    warmup_steps: int = 100
    augment: bool = True
    #: the share of training samples reflected left-to-right, "left"/"right" swapped in
    #: their instruction (imanip.transforms.mirror); 0: none
    mirror: float = 0.0
    #: Gaussian targets of the translation head (voxels) and the rotation head (bins);
    #: 0: one-hot (imanip.objectives.soft_targets)
    trans_sigma: float = 0.0
    rot_sigma: float = 0.0
    #: TrainConfig fields beyond the ones above (``train.ema_decay=0.999``), checked by TrainConfig
    other: dict = field(default_factory=dict, metadata={"flat": "train", "open": True})

    def __post_init__(self):
        self.other = dict(self.other or {})
        _at_least(self, ("steps", "batch_size", "warmup_steps"), lambda k: 1 if k == "batch_size" else 0)
        if not (_finite(self.mirror) and 0.0 <= self.mirror <= 1.0):
            raise ValueError(f"mirror must lie in [0, 1] (a share of the samples), got {_shown(self.mirror)}")
        for key in ("trans_sigma", "rot_sigma"):
            value = getattr(self, key)
            if not (_finite(value) and value >= 0.0):
                raise ValueError(f"{key} must be >= 0 ({'voxels' if key == 'trans_sigma' else 'bins'}; 0: one-hot), "
                                 f"got {_shown(value)}")
        if not (_finite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be > 0, got {_shown(self.lr)}")

    def train_config(self, seed: int):
        """The stage training configuration of one run (seed ``seed``)."""
        from .training.trainer import TrainConfig

        return TrainConfig(steps=self.steps, batch_size=self.batch_size, lr=self.lr, warmup_steps=self.warmup_steps,
                           augment=self.augment, mirror=self.mirror, trans_sigma=self.trans_sigma,
                           rot_sigma=self.rot_sigma, seed=int(seed), **self.other)


def train_section(values: dict) -> TrainSection:
    """TrainConfig fields by name -> the section that builds the TrainConfig (``imanip train``'s
    flags and ``--set train.*`` go through the one place an experiment's do)."""
    named = {f.name for f in fields(TrainSection) if not f.metadata.get("open")}
    return TrainSection(**{k: v for k, v in values.items() if k in named},
                        other={k: v for k, v in values.items() if k not in named})


@dataclass
class PolicySection:
    size: str = field(default="cpu", metadata={"flat": "policy"})
    #: PolicyConfig fields over the size's own (``policy.conv_norm=group``), checked by PolicyConfig
    overrides: dict = field(default_factory=dict, metadata={"flat": "policy_overrides", "open": True})

    def __post_init__(self):
        from .models.factory import SIZES

        self.overrides = dict(self.overrides or {})
        if self.size not in SIZES:
            raise ValueError(f"policy {self.size!r}: choose one of {sorted(SIZES)}")

    def policy_config(self):
        """The policy size with the overrides (the workspace and low_dim come from the demos)."""
        from .models.factory import SIZES

        return SIZES[self.size](**self.overrides).validate()


@dataclass
class LearnerSection:
    scenario: str = "B5-5N1"
    base_steps: int = 2000
    #: a policy.pt trained on the base skills (`imanip train`): every method starts from it,
    #: and base_steps=0 skips base training (the methods then differ only from stage 1 on)
    base_policy: Optional[str] = None
    #: share of each keyframe index's draws on its keyframe observations (None: uniform)
    keyframe_share: Optional[float] = None
    #: never draw demo-augmentation frames within this many metres of their target (None: all)
    arrival_radius: Optional[float] = None
    #: end every run once this stage is trained, evaluated and saved (a piece of a study;
    #: --resume continues it); None: run every stage
    stop_after_stage: Optional[int] = None
    seeds: list[int] = field(default_factory=lambda: [0])

    def __post_init__(self):
        self.seeds = list(self.seeds)
        if self.base_policy == "":
            self.base_policy = None
        # the same form Scenario.parse accepts, checked before any demo is recorded
        if not re.fullmatch(r"B\d+-\d+N\d+", self.scenario):
            raise ValueError(f"scenario {self.scenario!r}: expected the form Bn-kNm (e.g. B5-5N1)")
        if self.stop_after_stage is not None and (isinstance(self.stop_after_stage, bool)
                                                  or not isinstance(self.stop_after_stage, int)
                                                  or self.stop_after_stage < 0):
            raise ValueError(f"stop_after_stage must be a stage index >= 0, got {self.stop_after_stage!r}")
        _at_least(self, ("base_steps",), lambda k: 0)
        if not self.seeds or any(not isinstance(s, int) for s in self.seeds):
            raise ValueError(f"seeds must be a non-empty list of integers, got {self.seeds}")
        if self.arrival_radius is not None and not (_finite(self.arrival_radius) and self.arrival_radius > 0):
            raise ValueError(f"arrival_radius must be > 0 metres (or unset), got {_shown(self.arrival_radius)}")
        # The batch sampler checks it again once training starts.
        share = self.keyframe_share
        if share is not None and not (_finite(share) and 0 < share < 1):
            raise ValueError(f"keyframe_share must lie in (0, 1) (or unset), got {_shown(share)}")


@dataclass
class MethodSection:
    """The methods to run and the options they share (None: each method's own value)."""

    methods: list[str] = field(default_factory=lambda: ["imanip"])
    per_keyframe: Optional[int] = None
    prompt_length: Optional[int] = None
    extend_dim: Optional[int] = None
    distill_weight: Optional[float] = None
    memory_fraction: Optional[float] = None
    selector: Optional[str] = None
    #: the samples replay chooses exemplars from: "all" or "keyframes" (keyframe observations)
    pool: Optional[str] = None
    #: a decoder of its own for each new skill, chosen by the instruction (plugins/heads.py)
    skill_heads: Optional[bool] = None
    #: what each new skill's head copies: "decoder" or "encoder+decoder" (plugins/heads.py)
    head_parts: Optional[str] = None
    #: under heads, the stage's prompts and W_Q/W_K columns are read by its new skills only
    #: (plugins/heads.py; false: by every skill, as the paper has it)
    own_growth: Optional[bool] = None
    #: per-skill low-rank adapters (plugins/adapters.py): rank (switches them on), scale, targets
    adapter_rank: Optional[int] = None
    adapter_alpha: Optional[float] = None
    adapter_targets: Optional[str] = None
    adapter_lr_scale: Optional[float] = None
    freeze: Optional[str] = None
    #: the instruction contrast's weight and contrasted samples per batch
    #: (imanip.objectives.instruction_contrast; a weight switches it on for any method)
    contrast_weight: Optional[float] = None
    contrast_samples: Optional[int] = None

    def __post_init__(self):
        from .continual.methods import PRESETS
        from .continual.plugins import freeze_groups
        from .continual.plugins.heads import HEAD_PARTS
        from .continual.plugins.replay import POOLS
        from .data.selectors import SELECTORS

        self.methods = list(self.methods)
        unknown = [m for m in self.methods if m not in PRESETS]
        if unknown or not self.methods:
            raise ValueError(f"methods {unknown or '[]'}: choose from {sorted(PRESETS)}")
        if self.selector not in (None, "none") and self.selector not in SELECTORS:
            raise ValueError(f"selector {self.selector!r}: choose one of {sorted(SELECTORS)} or none")
        if self.head_parts is not None and self.head_parts not in HEAD_PARTS:
            raise ValueError(f"head_parts {self.head_parts!r}: choose one of {sorted(HEAD_PARTS)}")
        if self.pool is not None and self.pool not in POOLS:
            raise ValueError(f"pool {self.pool!r}: choose one of {POOLS}")
        if self.freeze is not None:
            freeze_groups(self.freeze if "," not in self.freeze else tuple(self.freeze.split(",")))
        if self.adapter_targets is not None:
            from .continual.plugins.adapters import adapter_targets

            adapter_targets(self.adapter_targets)
        for key, low in (("per_keyframe", 1), ("prompt_length", 0), ("extend_dim", 0), ("contrast_samples", 1),
                         ("adapter_rank", 0)):
            value = getattr(self, key)
            if value is not None and not (_finite(value) and value >= low):
                raise ValueError(f"{key} must be >= {low} (or none: the method's own), got {_shown(value)}")
        if self.adapter_lr_scale is not None and not (_finite(self.adapter_lr_scale) and self.adapter_lr_scale > 0):
            raise ValueError(f"adapter_lr_scale must be > 0 (or none: the method's own), got {_shown(self.adapter_lr_scale)}")
        for key in ("distill_weight", "contrast_weight"):
            value = getattr(self, key)
            if value is not None and not (_finite(value) and value >= 0):
                raise ValueError(f"{key} must be >= 0 (or none: the method's own), got {_shown(value)}")
        # Replay checks it again.
        share = self.memory_fraction
        if share is not None and not (_finite(share) and 0 <= share <= 1):
            raise ValueError(f"memory_fraction must lie in [0, 1] (or unset), got {_shown(share)}")

    def options(self) -> dict:
        """The method options that were set, as ``Method.configure`` takes them."""
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name not in ("methods", "freeze") and getattr(self, f.name) is not None}
        if self.freeze is not None:
            out["freeze"] = self.freeze if "," not in self.freeze else tuple(self.freeze.split(","))
        return out


@dataclass
class EvalSection:
    episodes: int = 25
    max_keyframes: int = 25
    #: closed-loop fallback decoding over this many ranked keyframes (1: greedy, as PerAct;
    #: imanip.evaluation.candidates)
    candidates: int = 1
    #: rollout videos per skill per stage (RUN/videos/, and the logger)
    videos: int = 0
    #: where closed-loop results are kept across processes and methods (imanip.evaluation.cache):
    #: "" -> OUT/eval_cache, "none" -> in each process only, else that folder (runs may share one)
    eval_cache: str = ""

    def __post_init__(self):
        if self.eval_cache is None:  # read as unset: the default folder
            self.eval_cache = ""
        if not isinstance(self.eval_cache, str):
            raise ValueError(f"eval_cache must be a folder path, \"\" (OUT/{EVAL_CACHE}) or \"none\", "
                             f"got {self.eval_cache!r}")
        _at_least(self, ("episodes", "max_keyframes", "candidates", "videos"), lambda k: 0 if k == "videos" else 1)


def _probe(name: str, default, **kw):
    return field(default=default, metadata={"flat": f"probe_{name}"}, **kw)


@dataclass
class ProbeSection:
    """The stage probe (imanip.continual.probe): the offline match of every skill learned so
    far at these steps of each stage (and at its end), on the training demos' keyframe
    observations and on ``heldout_demos`` demos per skill from unseen seeds (``heldout_seed``
    on); rows in RUN/probe.jsonl and results.json's "probe". Empty ``at``: no probe. It
    measures and changes nothing, so it may differ on --resume."""

    at: list[int] = field(default_factory=list, metadata={"flat": "probe_at"})
    heldout_demos: int = _probe("heldout_demos", 0)
    heldout_seed: int = _probe("heldout_seed", 5000)
    #: at most this many keyframe observations per skill and set (0: all)
    samples: int = _probe("samples", 0)
    #: training steps per curve row (loss terms, gradient norm, replay share)
    log_every: int = _probe("log_every", 50)

    def __post_init__(self):
        if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in self.at):
            raise ValueError(f"probe_at must list training steps >= 0, got {self.at}")
        self.at = sorted(set(self.at))
        for f in fields(self)[1:]:
            value, low = getattr(self, f.name), 1 if f.name == "log_every" else 0
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{flat_key(f)} must be an int >= {low}, got {value!r}")
        if self.heldout_demos and not self.at:
            raise ValueError("probe_heldout_demos is set but probe_at is empty: name the steps the probe "
                             "matches at (probe_at=0,200,400; the stage's end is always one)")


@dataclass
class RunSection:
    budget: str = "cpu"
    logger: str = "csv"
    #: replace this experiment's earlier runs in --out (never anything else there)
    overwrite: bool = False

    def __post_init__(self):
        if self.logger not in LOGGERS:
            raise ValueError(f"logger {self.logger!r}: choose one of csv, tensorboard, wandb, none")


#: section name -> its dataclass, in the order the tree prints them
SECTION_TYPES = {"data": DataSection, "train": TrainSection, "policy": PolicySection, "learner": LearnerSection,
                 "method": MethodSection, "eval": EvalSection, "probe": ProbeSection, "run": RunSection}
