"""``imanip train``'s report options: what it measures beside training, and the run-length controls.

Kept apart from :mod:`imanip.cli` so the command's parser stays readable; every option here
is off by default, and ``imanip train`` without them trains exactly as before.
"""

from __future__ import annotations

import argparse
import shlex

#: the report's options (imanip.training.learning_report.ReportOptions' fields); giving any turns the report on
REPORT_KEYS = ("probe_at", "probe_samples", "log_every", "heldout", "heldout_demos", "heldout_seed", "data_dir",
               "episodes", "raw_episodes", "max_keyframes", "eval_workers", "candidates", "summary")


def _steps(text: str) -> list[int]:
    """``500,1000,1500`` -> the steps, each an integer >= 1."""
    try:
        steps = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated steps, got {text!r}") from None
    if not steps or min(steps) < 1:
        raise argparse.ArgumentTypeError(f"steps are integers >= 1 (the probe runs after a step), got {text!r}")
    return steps


def add_training_extras(p, count, weight) -> None:
    """What ``imanip train`` trains on and how long this call runs."""
    p.add_argument("--demos", type=count(1), default=0, metavar="N",
                   help="train on the first N demos of each dataset (default: every one)")
    p.add_argument("--drop-recovery", action="store_true", help="train without the datasets' recovery samples")
    p.add_argument("--instruction-contrast", type=weight, default=0.0, metavar="WEIGHT",
                   help="weight of the instruction contrast (imanip.objectives.instruction_contrast: the target's "
                        "unlikelihood under another instruction of the skill; 0: off)")
    p.add_argument("--contrast-samples", type=count(0), default=0, metavar="N",
                   help="contrast at most N samples of each batch (0: all)")
    p.add_argument("--stop-at", type=count(1), default=None, metavar="STEP",
                   help="end this call after STEP of the full schedule, checkpointed; --resume continues it "
                        "(default: train to --steps)")
    p.add_argument("--threads", type=count(0), default=0, help="torch threads (0: torch's default)")


def add_report_options(p, count) -> None:
    g = p.add_argument_group("learning report", "the curve and the offline probe (OUT/learning.jsonl as it runs), "
                             "held-out demos, closed loop and the summary; any of these turns it on")
    g.add_argument("--probe-at", type=_steps, default=None, metavar="STEPS",
                   help="comma-separated steps after which the probe matches the policy offline on the training "
                        "and held-out demos and their keyframe observations, with the instruction test "
                        "(default: only the last step)")
    g.add_argument("--probe-samples", type=count(0), default=None, metavar="N",
                   help="at most N samples per dataset and set (0: all; default 300)")
    g.add_argument("--log-every", type=count(1), default=None, metavar="STEPS",
                   help="steps per curve row (default 50)")
    g.add_argument("--heldout-data", dest="heldout", nargs="+", default=None, metavar="DIR",
                   help="held-out dataset folders of the trained skills (default: none)")
    g.add_argument("--heldout-demos", type=count(0), default=None, metavar="N",
                   help="record N held-out demos per skill into --data-dir, from --heldout-seed on (0, the default: none)")
    g.add_argument("--heldout-seed", type=count(0), default=None, metavar="SEED",
                   help="the held-out demos' first seed, past the training demos' (default 5000)")
    g.add_argument("--data-dir", default=None, metavar="DIR", help="the demo cache (default runs/data)")
    g.add_argument("--episodes", type=count(0), default=None, metavar="N",
                   help="closed-loop episodes per skill at the end, on the evaluation seeds (default: none)")
    g.add_argument("--raw-episodes", type=count(0), default=None, metavar="N",
                   help="under train.ema_decay, also N episodes per skill on the last raw weights (default: none)")
    g.add_argument("--max-keyframes", type=count(1), default=None, metavar="N",
                   help="keyframe actions a closed-loop episode may take (default 25)")
    g.add_argument("--eval-workers", type=count(0), default=None, metavar="N",
                   help="closed-loop processes (0: one per core; default 0)")
    g.add_argument("--candidates", type=count(1), default=None, metavar="K",
                   help="closed-loop fallback decoding over K ranked keyframes (default 1: greedy)")
    g.add_argument("--summary", default=None, metavar="FILE",
                   help="write the summary JSON here (default OUT/learning.json)")


def report_options(args):
    """The :class:`~imanip.training.learning_report.ReportOptions` the command line asks for,
    or None when it asks for no report."""
    given = {k: getattr(args, k) for k in REPORT_KEYS if getattr(args, k) is not None}
    if not given:
        return None
    from .training.learning_report import ReportOptions

    command = "imanip " + shlex.join(getattr(args, "argv", []))
    return ReportOptions(**given, command=command)


__all__ = ["add_report_options", "add_training_extras", "report_options", "REPORT_KEYS"]
