"""Watching a stage learn: the new skills and the old ones, step by step, without a simulator.

:class:`StageProbe` is a plugin that measures and changes nothing. Appended to any method, it
reports while the stage trains (``emit`` receives one plain dict per report):

* ``{"curve": ...}`` every ``log_every`` steps: the mean of each loss term and of the
  gradient norm over the window, and ``replay_share``, the share of the window's batch rows
  that came from the skills learned before the stage (the replay memory, or the old skills'
  own data under joint training);
* ``{"eval": ...}`` at each step of ``at`` (0: before the first step) and at the stage's end:
  the offline action match (:func:`~imanip.evaluation.offline.action_match`) of **every**
  skill learned so far, on each named set of samples (held-out keyframe observations,
  say), so that forgetting shows at step 200 rather than after a closed-loop evaluation;
  ``drift``, how far each parameter group (and each part of the action decoder) has moved
  from where the stage started, as ``|theta - theta_0| / |theta_0|`` (parameters grown in
  the stage have no start: their norm is given instead); and ``buffers_changed``, the
  buffers (running statistics, the proprioception's standardisation) that differ from the
  stage's start.
  Under ``train.ema_decay`` the match and the drift are the averaged weights', the model the
  stage ends on (the raw weights are put back before training goes on).

The sets are ``{name: {skill: KeyframeDataset}}``. Evaluation runs the policy in eval mode
and restores its mode: no weight and no random stream is touched, so a probed run trains
exactly as an unprobed one.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, ClassVar, Mapping, Optional

import torch

from ..evaluation.offline import action_match
from .plugins.base import Plugin, StageContext

MATCH_KEYS = ("trans", "rot", "grip", "collision", "all", "position_error_m", "stays", "samples")


def parameter_parts(policy) -> dict[str, list]:
    """Named groups of parameters: the policy's groups (``parameter_groups``), and
    ``decoder.<part>`` for each top-level part of the action decoder."""
    parts = {g: list(members) for g, members in policy.parameter_groups().items()}
    for name, param in parts.get("decoder", []):
        child = name.split(".")[1] if name.count(".") >= 2 else name.split(".")[-1]
        parts.setdefault(f"decoder.{child}", []).append((name, param))
    return parts


def relative_drift(policy, start: Mapping[str, torch.Tensor]) -> dict:
    """Per part: ``|theta - theta_0| / |theta_0|`` over the part's parameters present at the
    start; parameters grown since are reported by their norm under ``grown_norm``."""
    out = {}
    for part, members in parameter_parts(policy).items():
        old = [(n, p) for n, p in members if n in start]
        grown = [p for n, p in members if n not in start]
        row = {}
        if old:
            diff = sum(float((p.detach().float() - start[n]).pow(2).sum()) for n, p in old)
            base = sum(float(start[n].pow(2).sum()) for n, _ in old)
            row["relative"] = round((diff ** 0.5) / max(base ** 0.5, 1e-12), 6)
            row["trainable"] = sum(p.numel() for _, p in old if p.requires_grad)
        if grown:
            row["grown_norm"] = round(sum(float(p.detach().float().pow(2).sum()) for p in grown) ** 0.5, 6)
            row["grown_trainable"] = sum(p.numel() for p in grown if p.requires_grad)
        if row:
            out[part] = row
    return out


class CountingSource:
    """A batch source that hands on another's batches and counts their rows per ``skill_id``."""

    def __init__(self, source):
        self.source = source
        self.counts: dict[int, int] = {}

    def __len__(self) -> int:
        return len(self.source)

    def sample(self, batch_size: int):
        batch = self.source.sample(batch_size)
        if "skill_id" in batch.keys():
            for sid in batch.get("skill_id").reshape(-1).tolist():
                self.counts[int(sid)] = self.counts.get(int(sid), 0) + 1
        return batch

    def take_counts(self) -> dict[int, int]:
        counts, self.counts = self.counts, {}
        return counts

    def reseed(self, seed: int) -> None:
        self.source.reseed(seed)

    def state_dict(self) -> dict:
        return self.source.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.source.load_state_dict(state)


@dataclass
class StageProbe(Plugin):
    kind: ClassVar[str] = "probe"

    #: steps at which every learned skill is matched offline (the stage's last step always is)
    at: tuple = (0,)
    #: steps per curve row
    log_every: int = 50
    #: samples per forward pass of the offline match
    batch: int = 16

    def __post_init__(self):
        self.at = tuple(int(s) for s in self.at)
        if any(s < 0 for s in self.at):
            raise ValueError(f"probe: steps in 'at' must be >= 0, got {list(self.at)}")
        if self.log_every < 1:
            raise ValueError(f"probe: log_every must be >= 1, got {self.log_every}")
        self._sets: dict = {}
        self._emit: Callable[[dict], None] = print

    def watch(self, sets: Mapping[str, Mapping], emit: Optional[Callable[[dict], None]] = None) -> "StageProbe":
        """Set the sample sets ``{name: {skill: dataset}}`` matched at each evaluation and
        where reports go (default: ``print``); returns the probe."""
        self._sets = {name: dict(per_skill) for name, per_skill in sets.items()}
        if emit is not None:
            self._emit = emit
        return self

    def start(self, config) -> None:
        self.rows: list[dict] = []

    def emit(self, row: dict) -> None:
        self.rows.append(row)
        self._emit(row)

    # -- hooks ----------------------------------------------------------------------------
    def before_stage(self, ctx: StageContext) -> None:
        policy = ctx.module.policy
        self._start = {n: p.detach().float().clone() for n, p in policy.named_parameters()}
        self._buffers = {n: b.detach().clone() for n, b in policy.named_buffers()}
        self._window: list[dict] = []
        self._t0 = time.perf_counter()
        self._eval_s = 0.0
        self._old_ids = {ctx.skill_ids[s] for s in ctx.stage.learned if s not in ctx.stage.new}
        self._source = None

    def batch_source(self, ctx: StageContext, source):
        # The last hook before the first step: the model is grown and frozen by now.
        self._source = CountingSource(source)
        if 0 in self.at and ctx.train.steps > 0:
            self._evaluate(ctx, 0)
        return self._source

    def after_step(self, ctx: StageContext, step: int, scalars: dict) -> None:
        self._window.append(scalars)
        last = step == ctx.train.steps
        if step % self.log_every == 0 or last:
            self._curve(ctx, step)
        if step in self.at or last:
            self._evaluate(ctx, step)

    # -- reports --------------------------------------------------------------------------
    def _curve(self, ctx: StageContext, step: int) -> None:
        row = dict(stage=ctx.stage.index, step=step, train_s=round(self._train_seconds(), 1))
        keys = sorted({k for w in self._window for k in w})
        for key in keys:
            values = [w[key] for w in self._window if key in w]
            row[key] = round(sum(values) / len(values), 4)
        counts = self._source.take_counts() if self._source is not None else {}
        total = sum(counts.values())
        if total:
            row["replay_share"] = round(sum(n for sid, n in counts.items() if sid in self._old_ids) / total, 4)
        self._window = []
        self.emit({"curve": row})

    def _train_seconds(self) -> float:
        return time.perf_counter() - self._t0 - self._eval_s

    def _evaluate(self, ctx: StageContext, step: int) -> None:
        t0 = time.perf_counter()
        module = ctx.module
        learned = list(ctx.stage.learned)
        row = dict(stage=ctx.stage.index, step=step, train_s=round(self._train_seconds(), 1))
        # under train.ema_decay the stage ends on the average: that is what is measured
        with ctx.averaged():
            for name, per_skill in self._sets.items():
                row[name] = {s: _rounded(action_match(module, per_skill[s], batch=self.batch))
                             for s in learned if s in per_skill}
            policy = module.policy
            row["drift"] = relative_drift(policy, self._start)
        row["buffers_changed"] = sorted(n for n, b in policy.named_buffers()
                                        if n in self._buffers and not torch.equal(b, self._buffers[n]))
        self._eval_s += time.perf_counter() - t0
        self.emit({"eval": row})


def probe_sets(datasets: Mapping, heldout: Optional[Mapping] = None, samples: int = 0, seed: int = 0) -> dict:
    """The probe's sample sets: ``train_keyframes`` (the training demos' keyframe
    observations) and, given held-out demos, ``heldout_keyframes``; at most ``samples`` per
    skill and set (0: all). Skills whose datasets predate keyframe marks are left out."""
    from ..evaluation.offline import keyframe_observations

    def sets(per_skill):
        picked = {s: keyframe_observations(d, samples, seed) for s, d in per_skill.items()}
        return {s: d for s, d in picked.items() if d is not None}

    out = {"train_keyframes": sets(datasets)}
    if heldout:
        out = {"heldout_keyframes": sets(heldout), **out}
    return out


class JsonlSink:
    """A probe's ``emit``: each report appended to ``path`` as one JSON line (a resumed run
    appends to the same file), and an evaluation summarised through ``log``."""

    def __init__(self, path: str | Path, log: Optional[Callable[[str], None]] = None):
        self.path = Path(path)
        self.log = log

        self._checked = False

    def _drop_cut_line(self) -> None:
        """A report cut off by a crash would run into the resumed run's first one."""
        text = self.path.read_bytes() if self.path.is_file() else b""
        if text and not text.endswith(b"\n"):
            self.path.write_bytes(text[: text.rfind(b"\n") + 1])

    def __call__(self, row: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if not self._checked:
            self._drop_cut_line()
            self._checked = True
        with self.path.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
        if self.log is not None and "eval" in row:
            ev = row["eval"]
            parts = []
            for name, per_skill in ev.items():
                if isinstance(per_skill, dict) and name.endswith("keyframes"):
                    parts.append(f"{name} " + ", ".join(f"{s} {m['all']:.2f}" for s, m in per_skill.items()))
            self.log(f"probe stage {ev['stage']} step {ev['step']}: " + "; ".join(parts))


def read_probe(path: str | Path) -> dict:
    """``{"curve": [...], "evals": [...]}`` from a probe's JSON lines, one row per (stage,
    step): a run resumed inside a stage reports its steps again, and the first report (made
    before the interruption, by the same deterministic training) is kept."""
    out: dict = {"curve": [], "evals": []}
    seen = set()
    path = Path(path)
    if not path.is_file():
        return out
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            raise ValueError(f"{path}: line {n} is not JSON (a report cut off by a crash? delete the line)") from None
        kind = "curve" if "curve" in row else "eval" if "eval" in row else None
        if kind is None:
            raise ValueError(f"{path}: line {n} is neither a curve nor an eval report (keys {sorted(row)})")
        body = row[kind]
        key = (kind, body.get("stage"), body.get("step"))
        if key in seen:
            continue
        seen.add(key)
        out["curve" if kind == "curve" else "evals"].append(body)
    return out


def _rounded(match: dict) -> dict:
    return {k: (round(float(match[k]), 4) if isinstance(match[k], float) else match[k]) for k in MATCH_KEYS if k in match}


__all__ = ["StageProbe", "CountingSource", "JsonlSink", "parameter_parts", "probe_sets", "read_probe", "relative_drift"]
