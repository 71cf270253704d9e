"""An experiment's settings, typed and checked when they are given.

Recipes and ``--set key=value`` still speak in plain dicts (``CONFIG``, ``BUDGETS``);
:meth:`ExperimentConfig.from_dict` turns one into this dataclass, whose ``__post_init__``
checks every name a user can get wrong (methods, selector, freezing policy, policy size,
logger, scenario form) and every range, listing the allowed values. Keys a recipe adds for
itself (``selectors``, ``orders``, ...) travel in ``extra``. A method option left at
``None`` keeps each method's own value. ``eval_cache`` keeps closed-loop results on disk,
by default beside the runs (``OUT/eval_cache``), so another process or method evaluating
the same policy reads them instead of simulating again.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from . import config_tree
from .continual.methods import PRESETS, preset
from .continual.plugins import PLUGINS, freeze_groups
from .continual.plugins.heads import HEAD_PARTS
from .continual.plugins.replay import POOLS
from .data.choices import VARIATION_ORDERS
from .data.selectors import SELECTORS
from .models.factory import SIZES

LOGGERS = ("csv", "tensorboard", "wandb", "none", "")
#: the evaluation cache's folder inside the experiment's OUT when ``eval_cache`` is ""
EVAL_CACHE = "eval_cache"


def _shown(value) -> str:
    """``-1.0`` as ``-1``: a range error quotes the number as it was typed."""
    return str(int(value)) if isinstance(value, float) and value.is_integer() else str(value)


def _finite(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


@dataclass
class ExperimentConfig:
    budget: str = "cpu"
    scenario: str = "B5-5N1"
    #: a suite name of the registered skill package, or a suite JSON file
    suite: str = "paper"
    #: overrides the suite's order when given
    skills: list[str] = field(default_factory=list)
    methods: list[str] = field(default_factory=lambda: ["imanip"])
    seeds: list[int] = field(default_factory=lambda: [0])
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
    steps: int = 1000
    base_steps: int = 2000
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
    episodes: int = 25
    max_keyframes: int = 25
    #: closed-loop fallback decoding over this many ranked keyframes (1: greedy, as PerAct;
    #: imanip.evaluation.candidates)
    candidates: int = 1
    policy: str = "cpu"
    #: a policy.pt trained on the base skills (`imanip train`): every method starts from it,
    #: and base_steps=0 skips base training (the methods then differ only from stage 1 on)
    base_policy: Optional[str] = None
    data_dir: str = "runs/data"
    logger: str = "csv"
    # Method options (None: each method's own value).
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
    #: share of each keyframe index's draws on its keyframe observations (None: uniform)
    keyframe_share: Optional[float] = None
    #: never draw demo-augmentation frames within this many metres of their target (None: all)
    arrival_radius: Optional[float] = None
    #: replace this experiment's earlier runs in --out (never anything else there)
    overwrite: bool = False
    #: rollout videos per skill per stage (RUN/videos/, and the logger)
    videos: int = 0
    #: where closed-loop results are kept across processes and methods (imanip.evaluation.cache):
    #: "" -> OUT/eval_cache, "none" -> in each process only, else that folder (runs may share one)
    eval_cache: str = ""
    #: the stage probe (imanip.continual.probe): the offline match of every skill learned so
    #: far at these steps of each stage (and at its end), on the training demos' keyframe
    #: observations and on ``probe_heldout_demos`` demos per skill from unseen seeds
    #: (``probe_heldout_seed`` on); rows in RUN/probe.jsonl and results.json's "probe".
    #: Empty: no probe. It measures and changes nothing, so it may differ on --resume.
    probe_at: list[int] = field(default_factory=list)
    probe_heldout_demos: int = 0
    probe_heldout_seed: int = 5000
    #: at most this many keyframe observations per skill and set (0: all)
    probe_samples: int = 0
    #: training steps per curve row (loss terms, gradient norm, replay share)
    probe_log_every: int = 50
    #: end every run once this stage is trained, evaluated and saved (a piece of a study;
    #: --resume continues it); None: run every stage
    stop_after_stage: Optional[int] = None
    #: TrainConfig fields beyond the flat ones above (``train.ema_decay=0.999``;
    #: imanip.config_tree)
    train: dict = field(default_factory=dict)
    #: PolicyConfig fields over the size's own (``policy.conv_norm=group``)
    policy_overrides: dict = field(default_factory=dict)
    #: keys a recipe defines for itself
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.skills, self.methods, self.seeds = list(self.skills), list(self.methods), list(self.seeds)
        unknown = [m for m in self.methods if m not in PRESETS]
        if unknown or not self.methods:
            raise ValueError(f"methods {unknown or '[]'}: choose from {sorted(PRESETS)}")
        if self.policy not in SIZES:
            raise ValueError(f"policy {self.policy!r}: choose one of {sorted(SIZES)}")
        if self.eval_cache is None:  # from_dict reads "" as unset: here that is the default folder
            self.eval_cache = ""
        if not isinstance(self.eval_cache, str):
            raise ValueError(f"eval_cache must be a folder path, \"\" (OUT/{EVAL_CACHE}) or \"none\", "
                             f"got {self.eval_cache!r}")
        if self.stop_after_stage is not None and (isinstance(self.stop_after_stage, bool)
                                                  or not isinstance(self.stop_after_stage, int)
                                                  or self.stop_after_stage < 0):
            raise ValueError(f"stop_after_stage must be a stage index >= 0, got {self.stop_after_stage!r}")
        if self.logger not in LOGGERS:
            raise ValueError(f"logger {self.logger!r}: choose one of csv, tensorboard, wandb, none")
        # the same form Scenario.parse accepts, checked before any demo is recorded
        if not re.fullmatch(r"B\d+-\d+N\d+", self.scenario):
            raise ValueError(f"scenario {self.scenario!r}: expected the form Bn-kNm (e.g. B5-5N1)")
        if self.selector not in (None, "none") and self.selector not in SELECTORS:
            raise ValueError(f"selector {self.selector!r}: choose one of {sorted(SELECTORS)} or none")
        if self.head_parts is not None and self.head_parts not in HEAD_PARTS:
            raise ValueError(f"head_parts {self.head_parts!r}: choose one of {sorted(HEAD_PARTS)}")
        if self.pool is not None and self.pool not in POOLS:
            raise ValueError(f"pool {self.pool!r}: choose one of {POOLS}")
        if self.variation_order not in VARIATION_ORDERS:
            raise ValueError(f"variation_order {self.variation_order!r}: choose {' or '.join(VARIATION_ORDERS)}")
        if self.freeze is not None:
            freeze_groups(self.freeze if "," not in self.freeze else tuple(self.freeze.split(",")))
        # _finite first: None and NaN fail it, where a bare comparison raises or passes.
        for key, low in (("demos", 1), ("variations_per_scene", 1), ("recovery", 0), ("steps", 0), ("base_steps", 0), ("batch_size", 1), ("warmup_steps", 0),
                         ("episodes", 1), ("max_keyframes", 1), ("videos", 0), ("candidates", 1)):
            value = getattr(self, key)
            if not _finite(value) or int(value) < low:
                raise ValueError(f"{key} must be >= {low}, got {_shown(value)}")
        if not (_finite(self.mirror) and 0.0 <= self.mirror <= 1.0):
            raise ValueError(f"mirror must lie in [0, 1] (a share of the samples), got {_shown(self.mirror)}")
        for key in ("trans_sigma", "rot_sigma"):
            value = getattr(self, key)
            if not (_finite(value) and value >= 0.0):
                raise ValueError(f"{key} must be >= 0 ({'voxels' if key == 'trans_sigma' else 'bins'}; 0: one-hot), "
                                 f"got {_shown(value)}")
        if not (_finite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be > 0, got {_shown(self.lr)}")
        if not self.seeds or any(not isinstance(s, int) for s in self.seeds):
            raise ValueError(f"seeds must be a non-empty list of integers, got {self.seeds}")
        for key, fallback in (("new_demos", "demos"), ("new_variations_per_scene", "variations_per_scene")):
            value = getattr(self, key)
            if value is not None and not (_finite(value) and value >= 1):
                raise ValueError(f"{key} must be >= 1 (or none: {fallback}'s value), got {_shown(value)}")
        if self.adapter_targets is not None:
            from .continual.plugins.adapters import adapter_targets

            adapter_targets(self.adapter_targets)
        for key, low in (("per_keyframe", 1), ("prompt_length", 0), ("extend_dim", 0), ("contrast_samples", 1),
                         ("adapter_rank", 0)):
            value = getattr(self, key)
            if value is not None and not (_finite(value) and value >= low):
                raise ValueError(f"{key} must be >= {low} (or none: the method's own), got {_shown(value)}")
        if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in self.probe_at):
            raise ValueError(f"probe_at must list training steps >= 0, got {self.probe_at}")
        self.probe_at = sorted(set(self.probe_at))
        for key, low in (("probe_heldout_demos", 0), ("probe_heldout_seed", 0), ("probe_samples", 0),
                         ("probe_log_every", 1)):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{key} must be an int >= {low}, got {value!r}")
        if self.probe_heldout_demos and not self.probe_at:
            raise ValueError("probe_heldout_demos is set but probe_at is empty: name the steps the probe "
                             "matches at (probe_at=0,200,400; the stage's end is always one)")
        if self.adapter_lr_scale is not None and not (_finite(self.adapter_lr_scale) and self.adapter_lr_scale > 0):
            raise ValueError(f"adapter_lr_scale must be > 0 (or none: the method's own), got {_shown(self.adapter_lr_scale)}")
        if self.arrival_radius is not None and not (_finite(self.arrival_radius) and self.arrival_radius > 0):
            raise ValueError(f"arrival_radius must be > 0 metres (or unset), got {_shown(self.arrival_radius)}")
        for key in ("distill_weight", "contrast_weight"):
            value = getattr(self, key)
            if value is not None and not (_finite(value) and value >= 0):
                raise ValueError(f"{key} must be >= 0 (or none: the method's own), got {_shown(value)}")
        # Replay and the batch sampler check these again, the sampler only once training starts.
        share = self.memory_fraction
        if share is not None and not (_finite(share) and 0 <= share <= 1):
            raise ValueError(f"memory_fraction must lie in [0, 1] (or unset), got {_shown(share)}")
        share = self.keyframe_share
        if share is not None and not (_finite(share) and 0 < share < 1):
            raise ValueError(f"keyframe_share must lie in (0, 1) (or unset), got {_shown(share)}")
        # The open sections, each checked by its owner: any key there is one of its fields.
        self.train, self.policy_overrides = dict(self.train or {}), dict(self.policy_overrides or {})
        for section, values in (("train", self.train), ("policy", self.policy_overrides)):
            for name in values:
                config_tree.place(f"{section}.{name}")
        config_tree.check_owner("train", self.train, lambda: self.train_config(0))
        config_tree.check_owner("policy", self.policy_overrides, self.policy_config)

    def train_config(self, seed: int):
        """The stage training configuration of one run (seed ``seed``)."""
        from .training.trainer import TrainConfig

        return TrainConfig(steps=self.steps, batch_size=self.batch_size, lr=self.lr, warmup_steps=self.warmup_steps,
                           augment=self.augment, mirror=self.mirror, trans_sigma=self.trans_sigma,
                           rot_sigma=self.rot_sigma, seed=int(seed), **self.train)

    def policy_config(self):
        """The policy size with the overrides (the workspace and low_dim come from the demos)."""
        return SIZES[self.policy](**self.policy_overrides).validate()

    def tree(self) -> dict:
        """The resolved configuration, section by section: every field of every part, as a
        run uses it (``imanip run --print-config``; each run folder keeps it as config.json)."""
        flat = self.to_dict()
        out = {}
        for section, names in config_tree.SECTIONS.items():
            out[section] = {name: flat[key] for name, key in names.items()}
        train = dataclasses.asdict(self.train_config(self.seeds[0]))
        train.pop("seed")
        out["train"] = train
        policy = dataclasses.asdict(self.policy_config())
        for name, source in config_tree.OWNED_ELSEWHERE["policy"].items():
            policy[name] = f"from {source}"
        out["policy"] = dict(size=self.policy, **policy)
        out["method"]["resolved"] = {m: method_from(self, m).spec() for m in self.methods}
        if self.extra:
            out["extra"] = dict(self.extra)
        return json_ready(out)

    @classmethod
    def field_types(cls) -> dict:
        hints = typing.get_type_hints(cls)
        return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.name != "extra"}

    @classmethod
    def from_dict(cls, data: dict) -> "ExperimentConfig":
        if isinstance(data, cls):
            return data
        data = config_tree.unfold(data)
        types = cls.field_types()
        optional = {k for k, kind in types.items() if type(None) in typing.get_args(kind)}
        # An empty string leaves an option unset; a number is always a number, range-checked
        # (no sentinel: "the method's own value" is None, written `--set key=none`).
        known = {k: (None if v == "" and k in optional else v) for k, v in data.items() if k in types}
        names = set(types)
        for key in ("base_policy",):
            if known.get(key) == "":
                known[key] = None
        extra = dict(data.get("extra", {}), **{k: v for k, v in data.items() if k not in names and k != "extra"})
        return cls(**known, extra=extra)

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "extra"}
        return dict(out, **self.extra)

    def eval_cache_dir(self, out) -> Optional[Path]:
        """The folder closed-loop results are kept in for an experiment written to ``out``
        (None: ``eval_cache`` is "none")."""
        if self.eval_cache == "none":
            return None
        return Path(self.eval_cache) if self.eval_cache else Path(out) / EVAL_CACHE

    def method_options(self) -> dict:
        """The method options that were set, as ``Method.configure`` takes them."""
        out = {}
        for key in ("per_keyframe", "prompt_length", "extend_dim", "distill_weight", "memory_fraction", "selector",
                    "pool", "skill_heads", "head_parts", "own_growth", "adapter_rank", "adapter_alpha",
                    "adapter_targets", "adapter_lr_scale", "contrast_weight", "contrast_samples"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.freeze is not None:
            out["freeze"] = self.freeze if "," not in self.freeze else tuple(self.freeze.split(","))
        return out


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
