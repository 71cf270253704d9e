"""What ``imanip train`` measures beside training when asked: the probe, held-out demos, closed loop, summary.

:class:`ReportOptions` holds the settings (``imanip train --probe-at/--heldout-demos/--episodes/
--summary ...``); :func:`heldout_datasets` finds the held-out demos, recorded from seeds the
training demos never used; :func:`learning_summary` is the results file: the last probe's
numbers at the top level (``train``, ``heldout``, ``train_keyframes``, ``heldout_keyframes``,
``instruction``, ``raw``), ``closed_loop`` with its detail, the policy file and its hash,
timings, the command, the curve and every evaluation. It is the document
``benchmarks/learning.py --out`` wrote, key for key (the published ``docs/results/*.json``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

#: the ``imanip train`` option of each field, for the errors
OPTION = dict(probe_at="--probe-at", probe_samples="--probe-samples", log_every="--log-every",
              heldout_demos="--heldout-demos", heldout_seed="--heldout-seed", episodes="--episodes",
              raw_episodes="--raw-episodes", max_keyframes="--max-keyframes", eval_workers="--eval-workers",
              candidates="--candidates")


@dataclass
class ReportOptions:
    #: steps after which the probe runs (the last step always does)
    probe_at: Sequence[int] = ()
    #: at most this many samples per dataset and set (0: all)
    probe_samples: int = 300
    #: steps per curve row
    log_every: int = 50
    #: held-out dataset folders, or ``heldout_demos`` per skill recorded into ``data_dir``
    heldout: Sequence[str] = ()
    heldout_demos: int = 0
    heldout_seed: int = 5000
    data_dir: str = "runs/data"
    #: closed-loop episodes per skill at the end, on the last weights and (under EMA) the raw ones
    episodes: int = 0
    raw_episodes: int = 0
    max_keyframes: int = 25
    eval_workers: int = 0
    candidates: int = 1
    #: where the summary goes (None: the run folder's learning.json)
    summary: Optional[str] = None
    #: the command line that made the run, kept in the summary
    command: str = ""
    probe_steps: tuple = field(init=False, default=())

    def __post_init__(self):
        for key, low in (("probe_samples", 0), ("log_every", 1), ("heldout_demos", 0), ("heldout_seed", 0),
                         ("episodes", 0), ("raw_episodes", 0), ("max_keyframes", 1), ("eval_workers", 0),
                         ("candidates", 1)):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{OPTION[key]} must be an integer >= {low}, got {value!r}")
        bad = [s for s in self.probe_at if isinstance(s, bool) or not isinstance(s, int) or s < 1]
        if bad:
            raise ValueError(f"--probe-at: the probe runs after a step, so its steps are integers >= 1; got {bad}")
        self.probe_steps = tuple(sorted(set(self.probe_at)))
        if self.heldout and self.heldout_demos:
            raise ValueError(f"--heldout-data and --heldout-demos both name the held-out demos "
                             f"({list(self.heldout)} and {self.heldout_demos} per skill): give one")

    def check(self, train) -> None:
        """What the training configuration must allow (checked before any demo is read)."""
        if self.raw_episodes and train.ema_decay is None:
            raise ValueError("--raw-episodes compares the raw weights with their average: set train.ema_decay too")
        late = [s for s in self.probe_steps if s > train.steps]
        if late:
            raise ValueError(f"--probe-at {','.join(map(str, late))}: past the run's last step {train.steps}")

    def summary_path(self, out: Path) -> Path:
        return Path(self.summary) if self.summary else out / "learning.json"


def heldout_datasets(options: ReportOptions, skills: Sequence[str]) -> list:
    """The held-out datasets: the folders given (each of a training skill), else
    ``heldout_demos`` per skill from the demo cache, recorded on first use from
    ``heldout_seed`` on (seeds the training demos, recorded from 0, do not reach)."""
    from ..data.dataset import KeyframeDataset

    if options.heldout:
        held = [KeyframeDataset.load(d) for d in options.heldout]
        foreign = sorted({d.skill for d in held} - set(skills))
        if foreign:
            raise ValueError(f"--heldout-data holds skills the run does not train: {foreign} (trained: {list(skills)})")
        return held
    if not options.heldout_demos:
        return []
    from ..data.demo_cache import prepare_datasets

    recorded = prepare_datasets(list(skills), options.heldout_demos, options.data_dir, seed=options.heldout_seed)
    return [recorded[s] for s in skills]


def learning_summary(watch, options: ReportOptions, module, skills, policy_file: Optional[Path],
                     raw=None, average: bool = False) -> dict:
    """The results document once the run has reached its last step (see the module's text).
    ``raw``: the :class:`~imanip.training.raw_weights.RawWeights` that kept the last step's
    weights when the run ends on their ``average``."""
    from ..evaluation.closed_loop import closed_loop
    from ..files import sha256

    summary = {k: v for k, v in watch.evals[-1].items() if k not in ("step", "train_s")}
    loop = dict(max_keyframes=options.max_keyframes, workers=options.eval_workers, candidates=options.candidates)
    if average and options.raw_episodes:
        with raw.applied():
            rates, detail = closed_loop(module, skills, options.raw_episodes, **loop)
        summary.setdefault("raw", {}).update(closed_loop=rates, closed_loop_detail=detail)
    if policy_file is not None:
        # the results file names the policy it measured, so a shared base can be checked
        summary.update(policy=str(policy_file), policy_sha256=sha256(policy_file))
    if options.episodes:
        summary["closed_loop"], summary["closed_loop_detail"] = closed_loop(module, skills, options.episodes, **loop)
    steps, train_s = watch.curve[-1]["step"], watch.train_s
    summary.update(steps=steps, train_seconds=round(train_s, 1), steps_per_s=round(steps / max(train_s, 1e-9), 3),
                   command=options.command, curve=watch.curve, evals=watch.evals)
    return summary


__all__ = ["ReportOptions", "heldout_datasets", "learning_summary"]
