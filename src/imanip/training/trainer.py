"""One stage of training: the loop the continual learner calls once per stage.

It draws batches from a batch source, applies the batch transforms (:mod:`imanip.transforms`:
the mirror, PerAct's SE(3) motion, or any list given), sums the loss
modules' ``loss_*`` terms (the action loss, plus whatever a method adds: distillation,
EWC, ...), steps the optimiser under a warm-up + cosine schedule, shows a progress bar
with the loss and steps/s, logs scalars, and checkpoints everything needed to resume
mid-stage and reach the same result: model, optimiser, scheduler, sampler and RNG
states, the loss history.

Under ``torchrun`` (see :mod:`imanip.distributed`) the policy trains inside
``DistributedDataParallel``: ``batch_size`` is the global batch, each rank draws its
share from its own random stream (rank 0's is the one-process stream), gradients are
averaged, and checkpoints hold every rank's sampler and RNG states, written by rank 0.
"""

from __future__ import annotations

import contextlib
import math
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np
import torch

from .. import distributed as dist_utils
from ..observation import TCP_SLICE
from ..data.batches import BatchSource, to_policy_batch
from ..files import DataFileError, load_tensors, save_described
from .averaging import WeightAverage
from .callbacks import CallbackList, TrainerCallback
from .checkpoint import policy_state
from ..transforms import check_transforms, transforms_for
from ..objectives.soft_targets import check_sigma


@dataclass
class TrainConfig:
    steps: int = 1000
    batch_size: int = 4
    lr: float = 3e-4
    weight_decay: float = 1e-6
    optimizer: str = "adam"  # adam | adamw | sgd
    warmup_steps: int = 100
    schedule: str = "cosine"  # cosine | constant
    min_lr_fraction: float = 0.05
    #: the global gradient norm is clipped to this. With Adam, whose steps do not scale with
    #: the gradient, clipping mostly bounds the rare spike that would otherwise wreck the
    #: moment estimates: multi-task runs at batch 4 diverged after 3-5k steps with 10.0.
    grad_clip: Optional[float] = 1.0
    augment: bool = True
    translation_fraction: float = 0.125
    #: PerAct rotates the scene by up to 45 degrees. Here that kept the rotation head at
    #: chance on the five base skills (one bin 16% after 4000 steps, against 70% after 1500
    #: without it; docs/results.md): the skills' yaws vary little, and a rotated scene asks
    #: the network to read the rotation off the whole cloud. Translation only by default.
    max_yaw_deg: float = 0.0
    #: the chance that a sample is reflected left-to-right, with "left" and "right" swapped in
    #: its instruction (imanip.transforms.mirror; independent of ``augment``); 0: never
    mirror: float = 0.0
    #: the chance that a sample whose instruction names a colour trades that colour, in its
    #: image and its words, with another colour in the scene (imanip.transforms.colour_swap,
    #: the suite's palette); 0: never
    colour_swap: float = 0.0
    #: Gaussian targets for the translation (voxels) and rotation (bins) heads, read by the
    #: callers that build the stage's KeyframeActionLoss (imanip.objectives.soft_targets);
    #: 0: one-hot, as PerAct
    trans_sigma: float = 0.0
    rot_sigma: float = 0.0
    #: where ManiSkillEnv's low_dim keeps the end-effector xyz (moved with the scene); None: nowhere
    low_dim_position: Optional[tuple] = TCP_SLICE
    log_every: int = 25
    checkpoint_every: int = 250
    seed: int = 0
    progress: bool = True
    #: keep an exponential moving average of the trained weights with this decay and end
    #: the stage on it (imanip.training.averaging); None: the last step's weights
    ema_decay: Optional[float] = None
    #: DDP's find_unused_parameters: only for methods whose losses leave trainable
    #: parameters without a gradient in some steps (it costs a graph traversal per step)
    find_unused_parameters: bool = False

    def __post_init__(self):
        if self.steps < 0 or self.batch_size <= 0:
            raise ValueError(f"TrainConfig: steps must be >= 0 and batch_size > 0, got {self.steps}, {self.batch_size}")
        if self.optimizer not in ("adam", "adamw", "sgd"):
            raise ValueError(f"TrainConfig: optimizer must be adam, adamw or sgd, got {self.optimizer!r}")
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"TrainConfig: schedule must be cosine or constant, got {self.schedule!r}")
        for key in ("mirror", "colour_swap"):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise ValueError(f"TrainConfig: {key} is a probability in [0, 1], got {getattr(self, key)!r}")
        if not self.lr > 0 or self.weight_decay < 0:
            raise ValueError(f"TrainConfig: lr must be > 0 and weight_decay >= 0, got {self.lr!r}, {self.weight_decay!r}")
        if self.warmup_steps < 0 or not 0.0 <= self.min_lr_fraction <= 1.0:
            raise ValueError(f"TrainConfig: warmup_steps must be >= 0 and min_lr_fraction in [0, 1], "
                             f"got {self.warmup_steps!r}, {self.min_lr_fraction!r}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"TrainConfig: grad_clip must be > 0 or None, got {self.grad_clip!r}")
        if self.translation_fraction < 0 or self.max_yaw_deg < 0:
            raise ValueError(f"TrainConfig: translation_fraction and max_yaw_deg must be >= 0, "
                             f"got {self.translation_fraction!r}, {self.max_yaw_deg!r}")
        if self.log_every < 1 or self.checkpoint_every < 0:
            raise ValueError(f"TrainConfig: log_every must be >= 1 and checkpoint_every >= 0, "
                             f"got {self.log_every!r}, {self.checkpoint_every!r}")
        for key in ("trans_sigma", "rot_sigma"):
            check_sigma(getattr(self, key), f"TrainConfig: {key}")
        if self.ema_decay is not None and not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"TrainConfig: ema_decay must lie in (0, 1) or be None, got {self.ema_decay!r}")


@dataclass
class TrainResult:
    steps: int
    seconds: float
    final_loss: float
    steps_to_plateau: int
    history: list = field(repr=False, default_factory=list)
    #: steps taken by this call (fewer than ``steps`` after a resume)
    steps_run: int = 0


def steps_to_plateau(history: Sequence[float], window: int = 50, tolerance: float = 0.05) -> int:
    """The first step whose running mean loss is within ``tolerance`` of the last window's mean."""
    h = np.asarray(history, dtype=np.float64)
    if len(h) < 2 * window:
        return len(h)
    kernel = np.ones(window) / window
    running = np.convolve(h, kernel, mode="valid")
    final = running[-1]
    scale = max(abs(final), 1e-8)
    close = np.nonzero(np.abs(running - final) <= tolerance * scale + 1e-3)[0]
    return int(close[0] + window) if len(close) else len(h)


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def _rng_state() -> dict:
    """The process-wide generators as plain data (numpy's key array as a tensor)."""
    kind, key, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    return dict(torch=torch.get_rng_state(),
                numpy=dict(kind=str(kind), key=torch.from_numpy(key.astype(np.int64)), pos=int(pos),
                           has_gauss=int(has_gauss), cached=float(cached)),
                python=dict(version=int(version), internal=torch.tensor(internal, dtype=torch.int64),
                            gauss=None if gauss is None else float(gauss)))


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    p = state["python"]
    random.setstate((p["version"], tuple(int(x) for x in p["internal"].tolist()), p["gauss"]))


#: where checkpoints written before the transforms owned their streams kept them
_LEGACY_STREAM_KEYS = {"se3": "aug_generator", "mirror": "mirror_generator"}


def _transform_state(own: dict, key: str) -> dict:
    if "transforms" in own:
        return own["transforms"].get(key, {})
    legacy = own.get(_LEGACY_STREAM_KEYS.get(key, ""))
    return {} if legacy is None else {"generator": legacy}


class StageTrainer:
    """Trains ``module`` (a VoxelPolicyModule) for one stage.

    Args:
        module: the policy; only its parameters with ``requires_grad`` are optimised.
        losses: loss modules called on the batch in order; the first is usually the
            :class:`~imanip.objectives.KeyframeActionLoss` (which runs the policy); later
            ones read what it wrote. Every ``loss_*`` entry is summed (each module weights
            its own terms).
        sampler: a batch source (:mod:`imanip.data.batches`): ``sample(batch_size)`` -> rows
            carrying their ``instruction``, with ``state_dict``/``load_state_dict`` (and
            ``reseed`` for distributed runs).
        checkpoint: where to write the resumable state (None: no checkpoints).
        logger: a TorchRL logger (``log_scalar(name, value, step)``), optional.
        callbacks: :class:`~imanip.training.callbacks.TrainerCallback` objects called inside
            every step (before and after backward, after the update, after the step; see
            :mod:`imanip.training.callbacks`), their state kept in the checkpoint.
        lr_scales: ``{parameter group: multiplier}`` of the learning rate for the policy's
            groups (``VoxelPolicy.parameter_groups``) that learn at another rate than the rest
            (per-skill adapters, whose low-rank factors start at zero); None: one rate.
        transforms: the :class:`~imanip.transforms.BatchTransform` list applied to every
            batch in order (None: what ``config`` asks for, :func:`~imanip.transforms.transforms_for`);
            their streams are checkpointed under their ``state_key``.
    """

    def __init__(self, module, losses: Sequence, sampler, config: TrainConfig,
                 checkpoint: Optional[str | Path] = None, logger=None, tag: str = "train",
                 callbacks: Sequence[TrainerCallback] = (), transforms: Optional[Sequence] = None,
                 lr_scales: Optional[Mapping[str, float]] = None):
        self.module = module
        self.callbacks = CallbackList(callbacks)
        self.losses = list(losses)
        self.sampler = sampler
        self.config = config
        self.checkpoint = Path(checkpoint) if checkpoint else None
        self.logger = logger
        self.tag = tag
        cfg = module.policy.config
        self.bounds = cfg.scene_bounds
        self.voxel_size = cfg.voxel_size
        self.params = [p for p in module.parameters() if p.requires_grad]
        if not self.params:
            raise ValueError("StageTrainer: no trainable parameters (everything is frozen)")
        self.param_groups = self._param_groups(lr_scales or {})
        self.optimizer = self._make_optimizer()
        self.average = WeightAverage(self.params, config.ema_decay) if config.ema_decay else None
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, self._lr_factor)
        self.world = dist_utils.world_size()
        if config.batch_size % self.world:
            raise ValueError(f"StageTrainer: the global batch {config.batch_size} does not split over {self.world} ranks")
        self.local_batch = config.batch_size // self.world
        if not isinstance(sampler, BatchSource):
            missing = [m for m in ("__len__", "sample", "state_dict", "load_state_dict", "reseed")
                       if not callable(getattr(sampler, m, None))]
            raise TypeError(f"StageTrainer: the batch source {type(sampler).__name__} lacks {missing} "
                            f"(the BatchSource contract, imanip.data.batches)")
        if len(sampler) == 0:
            raise ValueError(f"StageTrainer: the batch source {type(sampler).__name__} holds no rows")
        if dist_utils.rank() > 0:
            sampler.reseed(dist_utils.rank_seed(config.seed))
        self.ddp = None
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel

            # Built after growth and freezing: DDP reduces exactly the parameters that
            # require gradients now, so frozen groups cost no communication.
            self.ddp = DistributedDataParallel(module.policy, find_unused_parameters=config.find_unused_parameters)
        self.transforms = check_transforms("StageTrainer", transforms if transforms is not None else transforms_for(
            config, self.bounds, self.voxel_size, cfg.proprio_dim, dist_utils.rank_seed(config.seed)))
        self.step = 0
        self.history: list[float] = []

    @property
    def checkpoint_interval(self) -> int:
        """``checkpoint_every``, but at least four checkpoints per stage: a short stage (the
        smoke budget trains 10 steps) is resumable mid-way too."""
        every = self.config.checkpoint_every
        return min(every, max(1, self.config.steps // 4)) if every else 0

    def _fused(self) -> dict:
        # One fused kernel over every parameter instead of the per-tensor Python loop PyTorch
        # picks on CPU (benchmarks/optimizer_step.py; what benchmarks/train_step.py's Adam
        # always used). Only for the devices and dtypes the fused kernel takes.
        ok = all(p.device.type in ("cpu", "cuda") and p.dtype in (torch.float32, torch.float16, torch.bfloat16)
                 and not p.is_sparse for p in self.params)
        return {"fused": True} if ok and len({p.device.type for p in self.params}) == 1 else {}

    def _param_groups(self, scales: Mapping[str, float]):
        """The trainable parameters as the optimiser's groups: one at the configured rate,
        and one per other multiplier in ``scales`` (parameters of the named policy groups)."""
        if not scales:
            return self.params
        table = self.module.policy.parameter_groups()
        unknown = sorted(set(scales) - set(table))
        bad = {g: v for g, v in scales.items() if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0)}
        if unknown or bad:
            raise ValueError(f"StageTrainer: lr_scales names unknown groups {unknown} (known: {sorted(table)})"
                             if unknown else f"StageTrainer: lr_scales must be finite and > 0, got {bad}")
        scale_of = {id(p): float(scales[g]) for g, members in table.items() if g in scales for _, p in members}
        by_scale: dict = {}
        for p in self.params:
            by_scale.setdefault(scale_of.get(id(p), 1.0), []).append(p)
        return [dict(params=ps, lr=self.config.lr * k) for k, ps in sorted(by_scale.items())]

    def _make_optimizer(self):
        c = self.config
        groups = self.param_groups
        if c.optimizer in ("adam", "adamw"):
            kind = torch.optim.Adam if c.optimizer == "adam" else torch.optim.AdamW
            fused = self._fused()
            try:
                return kind(groups, lr=c.lr, weight_decay=c.weight_decay, **fused)
            except (RuntimeError, TypeError):
                if not fused:
                    raise
                # a torch without the fused kernel for this device (CPU's came in 2.4)
                return kind(groups, lr=c.lr, weight_decay=c.weight_decay)
        return torch.optim.SGD(groups, lr=c.lr, momentum=0.9, weight_decay=c.weight_decay)

    def _load_optimizer(self, saved: dict) -> None:
        """The saved moments and steps, under the kernel this trainer chose: PyTorch would take
        the checkpoint's ``fused`` flag, which a torch or device without the fused kernel
        refuses at the first step."""
        chosen = [group.get("fused") for group in self.optimizer.param_groups]
        self.optimizer.load_state_dict(saved)
        for group, fused in zip(self.optimizer.param_groups, chosen):
            if "fused" not in group:
                continue
            group["fused"] = fused
            for p in group["params"]:
                step = self.optimizer.state.get(p, {}).get("step")
                if torch.is_tensor(step):
                    # the fused kernel keeps its step count on the parameter's device, the loop on the CPU
                    self.optimizer.state[p]["step"] = step.to(p.device if fused else "cpu", torch.float32)

    def _lr_factor(self, step: int) -> float:
        c = self.config
        if c.warmup_steps > 0 and step < c.warmup_steps:
            return (step + 1) / c.warmup_steps
        if c.schedule == "constant" or c.steps <= c.warmup_steps:
            return 1.0
        t = (step - c.warmup_steps) / max(1, c.steps - c.warmup_steps)
        return c.min_lr_fraction + (1 - c.min_lr_fraction) * 0.5 * (1 + math.cos(math.pi * min(t, 1.0)))

    # -- state ----------------------------------------------------------------------------
    def _rank_state(self) -> dict:
        # losses with random streams of their own (the instruction contrast) draw per rank
        losses = {f"loss_{i}": loss.trainer_state() for i, loss in enumerate(self.losses)
                  if hasattr(loss, "trainer_state")}
        return dict(sampler=self.sampler.state_dict(), rng=_rng_state(),
                    transforms={t.state_key: t.state_dict() for t in self.transforms}, **losses)

    def state_dict(self) -> dict:
        """The resumable state (a collective call when distributed: every rank must call it)."""
        state = dict(
            policy=policy_state(self.module),
            optimizer=self.optimizer.state_dict(),
            scheduler=self.scheduler.state_dict(),
            step=self.step,
            history=list(self.history),
            config=asdict(self.config),
            **self._rank_state(),
        )
        if self.world > 1:
            state["ranks"] = dist_utils.gather_objects(self._rank_state())
        if self.average is not None:
            state["average"] = self.average.state_dict()
        if self.callbacks:
            state["callbacks"] = self.callbacks.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.module.policy.load_state_dict(state["policy"]["state_dict"])
        self._load_optimizer(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step = int(state["step"])
        self.history = list(state["history"])
        if self.average is not None:
            if "average" in state:
                self.average.load_state_dict(state["average"])
            else:  # written without averaging: the average starts at the resumed weights
                self.average = WeightAverage(self.params, self.config.ema_decay)
        ranks = state.get("ranks", [state])
        if len(ranks) != self.world:
            raise ValueError(
                f"StageTrainer: the checkpoint was written by {len(ranks)} rank(s); resume it with {len(ranks)}, "
                f"not {self.world}"
            )
        own = ranks[dist_utils.rank()]
        self.sampler.load_state_dict(own["sampler"])
        for t in self.transforms:
            t.load_state_dict(_transform_state(own, t.state_key))
        _set_rng_state(own["rng"])
        for i, loss in enumerate(self.losses):
            if f"loss_{i}" in own and hasattr(loss, "load_trainer_state"):
                loss.load_trainer_state(own[f"loss_{i}"])
        self.callbacks.load_state_dict(state.get("callbacks") or {}, legacy=state.get("extra"))

    def averaged(self):
        """A context in which the module holds the averaged weights (the raw ones without
        ``ema_decay``): to evaluate mid-run what the stage would end on."""
        return self.average.applied() if self.average is not None else contextlib.nullcontext()

    def finish(self) -> None:
        """End the stage: with ``ema_decay`` the module takes the averaged weights, and the
        checkpoint is written (a later resume of this finished stage stays there)."""
        if self.average is not None:
            self.average.copy_to_params()
        self.save()

    def save(self) -> None:
        if self.checkpoint is not None:
            state = self.state_dict()
            if dist_utils.is_main():
                save_described(state, self.checkpoint, dict(
                    kind="imanip.trainer", tag=self.tag, step=self.step, config=state["config"],
                    growth_log=state["policy"]["growth_log"]))
            dist_utils.barrier()

    def try_resume(self) -> bool:
        if self.checkpoint is None or not self.checkpoint.is_file():
            return False
        state = load_tensors(self.checkpoint, "training checkpoint")
        try:
            self.load_state_dict(state)
        except (KeyError, TypeError, RuntimeError) as exc:
            first = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
            raise DataFileError(f"{self.checkpoint}: does not fit this training run ({first}); "
                                "it belongs to another configuration or is damaged") from None
        return True

    # -- loop -----------------------------------------------------------------------------
    def train_step(self) -> dict:
        batch = to_policy_batch(self.sampler.sample(self.local_batch), self.bounds, self.voxel_size)
        for transform in self.transforms:
            batch = transform(batch)
        terms = {}
        for loss in self.losses:
            out = loss(batch)
            for key, value in out.items():
                terms[key] = value
        total = sum(v for k, v in terms.items() if k.startswith("loss_"))
        calls, step = self.callbacks, self.step + 1
        calls.call("before_backward", self, step)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        calls.call("after_backward", self, step)
        grad_norm = None
        if self.config.grad_clip:
            grad_norm = torch.nn.utils.clip_grad_norm_(self.params, self.config.grad_clip)
        self.optimizer.step()
        calls.call("after_update", self, step)
        self.scheduler.step()
        if self.average is not None:
            self.average.update()
        scalars = {k: v.detach().float().reshape(()) for k, v in terms.items()} | {"loss": total.detach().float()}
        if self.world > 1:
            # The global batch's loss, identical on every rank (one small all-reduce).
            names = sorted(scalars)
            stacked = torch.stack([scalars[k] for k in names])
            torch.distributed.all_reduce(stacked)
            scalars = dict(zip(names, stacked / self.world))
        if grad_norm is not None:
            scalars["grad_norm"] = grad_norm  # before clipping; the same on every rank (averaged gradients)
        return {k: float(v) for k, v in scalars.items()}

    def fit(self, resume: bool = True, stop_after: Optional[int] = None) -> TrainResult:
        """Train to ``config.steps`` (resuming from the checkpoint when there is one).

        ``stop_after`` ends the call after that many steps of this call (to test resuming).
        """
        resumed = resume and self.try_resume()
        if not resumed and self.step == 0:
            # Dropout and anything else on the process-wide generators: derived from the
            # stage's seed, so a fresh stage and a resumed one draw the same numbers.
            seed_everything(dist_utils.rank_seed(self.config.seed) + 2)
        if self.ddp is not None:
            with self.module.running_through(self.ddp):
                return self._fit(stop_after)
        return self._fit(stop_after)

    def _fit(self, stop_after: Optional[int]) -> TrainResult:
        self.module.train()
        c = self.config
        main = dist_utils.is_main()
        bar = None
        if c.progress and main:
            from tqdm import tqdm

            bar = tqdm(total=c.steps, initial=self.step, desc=self.tag, unit="step", leave=False)
        t0 = time.perf_counter()
        start = self.step
        last = {}
        while self.step < c.steps:
            last = self.train_step()
            self.history.append(last["loss"])
            self.step += 1
            self.callbacks.call("after_step", self, self.step, last)
            # The last step is always logged: a short stage (smoke) leaves no empty log.
            if main and self.logger is not None and (self.step % c.log_every == 0 or self.step == c.steps):
                for key, value in last.items():
                    self.logger.log_scalar(f"{self.tag}/{key}", value, step=self.step)
            if bar is not None:
                bar.update(1)
                if self.step % 5 == 0:
                    rate = (self.step - start) / max(time.perf_counter() - t0, 1e-9)
                    bar.set_postfix(loss=f"{last['loss']:.3f}", sps=f"{rate:.1f}")
            if self.checkpoint_interval and self.step % self.checkpoint_interval == 0:
                self.save()
            if stop_after is not None and self.step - start >= stop_after:
                break
        if bar is not None:
            bar.close()
        if self.step >= c.steps:
            self.finish()
        self.module.eval()
        return TrainResult(
            steps=self.step,
            seconds=time.perf_counter() - t0,
            final_loss=float(np.mean(self.history[-50:])) if self.history else float("nan"),
            steps_to_plateau=steps_to_plateau(self.history),
            history=self.history,
            steps_run=self.step - start,
        )
