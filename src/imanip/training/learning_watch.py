"""Watching one training run learn: its curve and its offline probe, as ``imanip train`` reports them.

:class:`LearningWatch` is a trainer callback that changes no weight and draws from no
random stream. It reports (``emit`` receives one plain dict per report):

* ``{"curve": ...}`` every ``log_every`` steps and at the last: ``train_s``, the seconds
  spent in training steps (not in the probe), the mean of each loss term and of the
  gradient norm over the window, and the window's largest gradient norm;
* ``{"eval": ...}`` at each step of ``at`` and at the last: the pooled offline match
  (:mod:`imanip.evaluation.pooled`) on each of :func:`watch_sets`' sets that holds samples,
  and ``instruction``, whether the policy reads its instruction, on the keyframe
  observations. Under ``train.ema_decay`` that is the average's (what the stage ends on),
  with ``raw``: the last weights' held-out keyframe numbers beside it.

Curve and evaluations live in the trainer's checkpoint under ``"learning"`` (the key
``benchmarks/learning.py``'s checkpoints used, so they resume here), the open window with
them: a run stopped mid-window reports the same curve as one that was not.
"""

from __future__ import annotations

import time
from typing import Callable, Optional, Sequence

from ..evaluation.offline import keyframe_observations, subsample
from ..evaluation.pooled import pooled_instruction, pooled_match
from .callbacks import TrainerCallback

#: the loss terms a curve row averages, in its order (those a step reports)
CURVE_KEYS = ("loss", "loss_trans", "loss_rot", "loss_grip", "loss_collision", "loss_offset", "loss_contrast",
              "contrast_p", "grad_norm")
#: the probe's sets, in the order an evaluation reports them
SET_NAMES = ("train", "train_keyframes", "heldout", "heldout_keyframes")


def watch_sets(train: Sequence, heldout: Sequence = (), limit: int = 0, seed: int = 0) -> dict:
    """The probe's sets: every sample and the keyframe observations alone, of the training
    datasets and of the held-out ones, at most ``limit`` per dataset (a fixed choice by
    ``seed``; 0: all). Datasets recorded before keyframe marks have no keyframe set."""
    def keyframes(sets):
        return [k for k in (keyframe_observations(d, limit, seed) for d in sets) if k]

    return dict(train=[subsample(d, limit, seed) for d in train], heldout=[subsample(d, limit, seed) for d in heldout],
                train_keyframes=keyframes(train), heldout_keyframes=keyframes(heldout))


class LearningWatch(TrainerCallback):
    state_key = "learning"

    def __init__(self, module, sets: dict, at: Sequence[int] = (), log_every: int = 50,
                 emit: Optional[Callable[[dict], None]] = None):
        bad = [s for s in at if isinstance(s, bool) or not isinstance(s, int) or s < 1]
        if bad:
            # the probe runs after a step: there is no step 0 to run it after
            raise ValueError(f"probe steps must be integers >= 1, got {bad}")
        if log_every < 1:
            raise ValueError(f"log_every must be >= 1, got {log_every}")
        self.module, self.sets, self.at, self.log_every = module, sets, set(at), log_every
        self.emit = emit or (lambda row: None)
        self.curve, self.evals, self.window, self.train_s = [], [], [], 0.0
        self.begin()

    def state_dict(self) -> dict:
        return dict(curve=self.curve, evals=self.evals, window=self.window)

    def load_state_dict(self, state) -> None:
        state = state or {}
        self.curve, self.evals = list(state.get("curve", [])), list(state.get("evals", []))
        # checkpoints of benchmarks/learning.py kept no window: such a resume starts a fresh one
        self.window = list(state.get("window", []))
        self.train_s = self.curve[-1]["train_s"] if self.curve else 0.0

    def after_step(self, trainer, step: int, scalars: dict) -> None:
        self.train_s += time.perf_counter() - self.t0
        self.window.append(scalars)
        last = step == trainer.config.steps
        if step % self.log_every == 0 or last:
            self._curve_row(step)
        if (step in self.at or last) and step not in {e["step"] for e in self.evals}:
            self.evaluate(trainer, step)
            self.module.train()
        self.t0 = time.perf_counter()

    def begin(self) -> None:
        """Start the clock: call right before training, so loading data is not counted."""
        self.t0 = time.perf_counter()

    def _curve_row(self, step: int) -> None:
        row = dict(step=step, train_s=round(self.train_s, 1))
        for key in CURVE_KEYS:
            values = [w[key] for w in self.window if key in w]
            if values:
                row[key] = round(sum(values) / len(values), 4)
        row["grad_norm_max"] = round(max((w.get("grad_norm", 0.0) for w in self.window), default=0.0), 3)
        self.curve.append(row)
        self.window = []
        self.emit({"curve": row})

    def evaluate(self, trainer, step: int) -> None:
        module, sets = self.module, self.sets
        with trainer.averaged():
            row = dict(step=step, train_s=round(self.train_s, 1), train=pooled_match(module, sets["train"]))
            for name in SET_NAMES[1:]:
                if sets[name]:
                    row[name] = pooled_match(module, sets[name])
            if sets["train_keyframes"]:
                row["instruction"] = dict(train=pooled_instruction(module, sets["train_keyframes"]))
                if sets["heldout_keyframes"]:
                    row["instruction"]["heldout"] = pooled_instruction(module, sets["heldout_keyframes"])
        if trainer.average is not None and sets["heldout_keyframes"]:
            # the raw weights beside the average, on the numbers that decide between them
            row["raw"] = dict(heldout_keyframes=pooled_match(module, sets["heldout_keyframes"]),
                              instruction=dict(heldout=pooled_instruction(module, sets["heldout_keyframes"])))
        self.evals.append(row)
        self.emit({"eval": row})


__all__ = ["LearningWatch", "watch_sets", "CURVE_KEYS"]
