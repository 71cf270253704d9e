"""Replay: after each stage, keep exemplars of its skills; later stages mix them into batches.

The exemplars are chosen by a selector (:mod:`imanip.data.selectors`: temporal, herding,
hard, random, episode, reservoir) from per-sample statistics of the trained policy, of
which only those the selector ``needs`` are computed. The memory is a TensorDict replay
buffer (:class:`~imanip.data.memory.ReplayMemory`) saved in ``RUN/memory_<k>/`` beside the run
checkpoint.

The memory is drawn by the rules the stage's own data is drawn by (the learner's
``keyframe_share`` and ``arrival_radius``), and exemplars are chosen only among the samples
those rules ever draw: a demo-augmentation frame that already stands at its target teaches
"stay here", which in closed loop is "stuck" (docs/results.md, "Frames that stand at their
target"). ``pool="keyframes"`` chooses among the keyframe observations alone, the states a
rollout stands in.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Optional

import torch

from ... import distributed as dist_utils
from ...data.batches import MixedBatches, dataset_batches
from ...data.memory import ReplayMemory
from ...data.sampling import KeyframeSampler
from ...data.selectors import SELECTORS, SampleStats, make_selector
from ...files import DataFileError
from ...objectives.action_loss import KeyframeActionLoss
from .base import Plugin, StageContext


POOLS = ("all", "keyframes")


@dataclass
class Replay(Plugin):
    kind: ClassVar[str] = "replay"
    main_option: ClassVar[str] = "selector"

    #: exemplar selector name (see :data:`imanip.data.selectors.SELECTORS`)
    selector: str = "temporal"
    #: exemplars per keyframe index of each skill
    per_keyframe: int = 2
    #: share of each batch drawn from the memory
    memory_fraction: float = 0.5
    #: the samples exemplars are chosen from: "all" (every sample the stage draws) or
    #: "keyframes" (keyframe observations only)
    pool: str = "all"
    #: draw the memory and choose its exemplars by the stage's sampling rules (the learner's
    #: keyframe_share and arrival_radius); False: every sample may be chosen and the memory
    #: is drawn keyframe-balanced, uniformly within each keyframe index
    stage_rules: bool = True

    def __post_init__(self):
        if self.pool not in POOLS:
            raise ValueError(f"replay: pool must be one of {POOLS}, got {self.pool!r}")
        if self.selector not in SELECTORS:
            raise ValueError(f"replay: unknown selector {self.selector!r}; choose one of {sorted(SELECTORS)} or None")
        if self.per_keyframe < 1:
            raise ValueError(f"replay: per_keyframe must be >= 1, got {self.per_keyframe}")
        if not 0.0 <= self.memory_fraction <= 1.0:
            raise ValueError(f"replay: memory_fraction must lie in [0, 1], got {self.memory_fraction}")

    def start(self, config) -> None:
        self._keyframe_share = getattr(config, "keyframe_share", None) if self.stage_rules else None
        self._arrival_radius = getattr(config, "arrival_radius", None) if self.stage_rules else None
        self.memory = ReplayMemory(config.memory_capacity, seed=config.seed, sampler=self._sampler(config.seed))
        self._stats_batch = int(config.stats_batch)

    def _sampler(self, seed: int) -> KeyframeSampler:
        return KeyframeSampler(keyframe_share=self._keyframe_share, arrival_radius=self._arrival_radius, seed=seed)

    def batch_source(self, ctx: StageContext, source):
        if len(self.memory):
            return MixedBatches([source, self.memory], [1.0 - self.memory_fraction, self.memory_fraction])
        return source

    def after_training(self, ctx: StageContext) -> None:
        selector = make_selector(self.selector, per_keyframe=self.per_keyframe, seed=ctx.seed)
        for skill in ctx.stage.new:
            ds = ctx.datasets[skill]
            pool = self.candidates(ds)
            stats = sample_stats(ctx.module, ds.take(pool), self._stats_batch, needs=selector.needs)
            idx = pool[selector.select(stats)] if dist_utils.is_main() else None
            idx = dist_utils.broadcast_object(idx)
            rows = ds.data[idx]
            self.memory.add(rows, ds.instructions_for(rows.get("episode")), skill, ctx.skill_ids[skill])

    def candidates(self, dataset) -> torch.Tensor:
        """Indices of the dataset's samples exemplars may be chosen from (see the module)."""
        n = len(dataset)
        columns = dataset.data.keys(include_nested=True)
        keep = torch.ones(n, dtype=torch.bool)
        if self._arrival_radius is not None:
            keep &= ~self._sampler(0).arrived(dataset.data[:n], n)
        if self.pool == "keyframes":
            if "is_keyframe_obs" not in columns:
                raise ValueError(f"replay: pool='keyframes' needs 'is_keyframe_obs' in {dataset.skill}'s samples "
                                 "(datasets recorded before keyframe observations were marked lack it)")
            keep &= dataset.data["is_keyframe_obs"][:n].reshape(-1).bool()
        return torch.nonzero(keep).squeeze(-1)

    def stage_record(self, ctx: StageContext) -> dict:
        return dict(memory=self.memory.counts())

    # The memory of k completed stages goes to its own folder, written before run.pt names
    # it: a crash in between leaves run.pt pointing at the previous memory.
    def save(self, run_dir: Path, completed: int) -> dict:
        name = f"memory_{completed}"
        self.memory.save(Path(run_dir) / name)
        return dict(memory=name, size=len(self.memory))

    def load(self, run_dir: Path, state: Optional[dict]) -> None:
        if not state:
            return
        folder = Path(run_dir) / state["memory"]
        if not folder.exists():
            if state.get("size"):
                raise DataFileError(f"{run_dir}/run.pt: names the replay memory {folder.name}/, which is missing")
            return
        self.memory = ReplayMemory.load(folder, sampler=self._sampler(self.memory.seed))

    def committed(self, run_dir: Path, state: Optional[dict]) -> None:
        for old in Path(run_dir).glob("memory*"):
            if old.is_dir() and old.name != state["memory"]:
                shutil.rmtree(old, ignore_errors=True)


@torch.no_grad()
def sample_stats(module, dataset, batch_size: int = 8, needs: tuple = ("loss", "features")) -> SampleStats:
    """Per-sample action loss and pooled policy features over a skill's whole dataset
    (only those in ``needs``; the model runs once per batch either way)."""
    keyframe_idx = dataset.data["keyframe_idx"][:].clone()
    episode = dataset.data["episode"][:].clone()
    if not needs:
        return SampleStats(keyframe_idx=keyframe_idx, episode=episode)
    loss_fn = KeyframeActionLoss(module, reduction="none")
    cfg = module.policy.config
    module.eval()
    losses, feats = [], []
    for _, batch in dataset_batches(dataset, cfg.scene_bounds, cfg.voxel_size, batch_size):
        if "features" in needs:
            feats.append(module(batch.clone()).get("features").float())
        if "loss" in needs:
            out = loss_fn(batch)
            losses.append(sum(v for k, v in out.items() if k.startswith("loss_")).float())
    return SampleStats(keyframe_idx=keyframe_idx, episode=episode,
                       loss=torch.cat(losses) if losses else None, features=torch.cat(feats) if feats else None)
