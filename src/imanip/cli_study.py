"""``imanip study``: a study's table, its claims and its figure from run folders.

Kept apart from :mod:`imanip.cli` (which only registers it) so that the command's options
and the reading of its reference files stay in one place.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .files import DataFileError, read_json


def add_study_command(sub, command) -> None:
    p = command(sub, "study", "a study's table, the paper's claims and the figure",
                "Runs of several methods and training seeds on one scenario: per method, Old / All after each "
                "step (mean of the seeds and their range), the averages, forgetting, BWT, parameters and "
                "CPU-hours, the paper's rows beside them; then each claim tested on paired episodes.",
                "imanip study docs/results/study/main/*_seed* --ours adapters --label adapters=ours "
                "--zero-shot docs/results/study/zero_shot.json --figure docs/results/study/main/study.png")
    p.add_argument("runs", nargs="+", help="run folders (or results.json files) of one scenario")
    p.add_argument("--ours", default=None, metavar="METHOD",
                   help="the method whose own claims are tested too (keeps the base skills, reaches joint "
                        "training, reaches the single-skill ceilings; default: none)")
    p.add_argument("--label", action="append", default=[], metavar="METHOD=NAME",
                   help="print METHOD as NAME (repeatable; default: the method's own name)")
    p.add_argument("--zero-shot", default=None, metavar="FILE",
                   help="imanip eval --json of the base policy on the new skills: the reference a new skill is "
                        "learned against (default: that claim is left out)")
    p.add_argument("--ceilings", nargs="+", default=None, metavar="FILE",
                   help="imanip eval --json files of each new skill trained alone (the single-skill ceilings; "
                        "default: that claim is left out)")
    p.add_argument("--by", choices=("method", "folder"), default="method",
                   help="what makes a row: the run's method, or the folder holding its run folder (a recipe that "
                        "runs one method under several settings, e.g. recipes/replay_methods.py)")
    p.add_argument("--against", default=None, metavar="ROW",
                   help="also compare every row with this one after the last stage, Old and New apart, on "
                        "paired episodes (default: no such table)")
    p.add_argument("--figure", default=None, metavar="PNG",
                   help="write the figure here: Old / All per step, or for a one-step scenario Old and New per "
                        "row with each seed's interval (default: no figure)")
    p.add_argument("--json", action="store_true", help="print the table rows and the claims as one JSON object")
    p.set_defaults(func=cmd_study)


def _reference(paths) -> dict:
    """Per-skill outcomes of one or more ``imanip eval --json`` files, merged."""
    merged: dict = {}
    for path in paths:
        doc = read_json(Path(path), "evaluation file")
        skills = {k: v for k, v in doc.items() if isinstance(v, dict) and "per_episode" in v}
        if not skills:
            raise DataFileError(f"{path}: no skill with per-episode outcomes (expected the output of "
                                "imanip eval --json)")
        for skill, rec in skills.items():
            if skill in merged:
                raise DataFileError(f"{path}: {skill!r} is also in an earlier reference file; give each skill once")
            merged[skill] = rec
    return merged


def cmd_study(args) -> int:
    from .cli import _fail
    from .report.against import against_reference, against_table
    from .report.claims import claims_table, study_claims
    from .report.compare import load_run
    from .report.study import method_groups, study_summary, study_table

    labels = {}
    for pair in args.label:
        method, sep, name = pair.partition("=")
        if not sep or not method or not name:
            return _fail("study", ValueError(f"--label {pair!r}: expected METHOD=NAME"))
        labels[method] = name
    try:
        docs = [load_run(p) for p in args.runs]
        if args.by == "folder":
            for d in docs:  # .../<row>/<method>_seed<k>/results.json
                d["method"] = Path(d["path"]).parent.parent.name
        groups = method_groups(docs)
        against = against_reference(groups, args.against) if args.against else None
        if args.ours is not None and args.ours not in groups:
            raise ValueError(f"--ours {args.ours!r}: no run of that method among {sorted(groups)}")
        zero_shot = _reference([args.zero_shot]) if args.zero_shot else None
        ceilings = _reference(args.ceilings) if args.ceilings else None
        rows = study_summary(docs)
        claims = study_claims(groups, zero_shot=zero_shot, ceilings=ceilings, ours=args.ours, labels=labels)
    except (FileNotFoundError, ValueError) as exc:
        return _fail("study", exc)
    if args.figure:
        from .report.study_plot import write_rows_figure, write_study_figure

        one_step = max(len(d["stages"]) for d in docs) == 2
        written = (write_rows_figure if one_step else write_study_figure)(docs, args.figure, labels)
        print(f"imanip study: wrote {written}", file=sys.stderr)
    if args.json:
        print(json.dumps(dict(rows=rows, claims=claims, against=against)))
    else:
        print(study_table(rows, labels))
        if against is not None:
            print()
            print(against_table(against, labels))
        if claims:
            print()
            print(claims_table(claims))
    return 0


__all__ = ["add_study_command", "cmd_study"]
