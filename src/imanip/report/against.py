"""Every row of a study against one reference row, Old and New apart, after the last stage.

An ablation's rows are read against the row without the parts (the paper's R1), a replay
comparison's against its own strategy (temporal): the question is whether each row keeps
the old skills, or learns the new one, better than the reference on the same episodes.
Old pools the old skills' episodes, New the new skills', over the training seeds both rows
completed; the interval and McNemar's p are :func:`.paired.paired_difference`'s.
"""

from __future__ import annotations

from .claims import Episodes
from .paired import _p, paired_difference
from .study import fmt, is_complete, spread


def _cells(ep: Episodes, which: str) -> list:
    """The last stage's episodes of its new skills, or of the skills learned before it."""
    last = len(ep.new) - 1
    names = ep.new[last] if which == "new" else [s for s in ep.learned[last] if s not in ep.new[last]]
    return [bool(x) for s in names for x in ep.success[last, ep.skills.index(s)]]


def against_reference(groups: dict, reference: str) -> list[dict]:
    """``groups``: ``{row: [runs]}`` (:func:`.study.method_groups`); one result per other row."""
    if reference not in groups:
        raise ValueError(f"--against {reference!r}: no such row among {sorted(groups)}")
    ref = {r["seed"]: r for r in groups[reference] if is_complete(r)}
    rows = []
    for name, runs in groups.items():
        mine = {r["seed"]: r for r in runs if is_complete(r)}
        seeds = sorted(set(mine) & set(ref))
        row = dict(row=name, reference=reference, seeds=seeds,
                   old=spread(r["metrics"]["old"][-1] for r in mine.values()),
                   new=spread(r["metrics"]["new"][-1] for r in mine.values()))
        if name != reference and seeds:
            pairs = [(Episodes.of(mine[s]), Episodes.of(ref[s])) for s in seeds]
            for which in ("old", "new"):
                row[f"{which}_test"] = paired_difference([x for a, _ in pairs for x in _cells(a, which)],
                                                         [x for _, b in pairs for x in _cells(b, which)])
        rows.append(row)
    return rows


def against_table(rows: list[dict], labels: dict | None = None) -> str:
    labels = labels or {}
    ref = labels.get(rows[0]["reference"], rows[0]["reference"]) if rows else ""
    lines = [f"| row | seeds | Old | New | Old − {ref}, pts [95 % CI] | McNemar p (Old) | New − {ref}, pts [95 % CI] "
             "| McNemar p (New) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = [labels.get(r["row"], r["row"]), ",".join(str(s) for s in r["seeds"]) or "none paired",
                 fmt(r["old"]), fmt(r["new"])]
        for which in ("old", "new"):
            t = r.get(f"{which}_test")
            if t is None:
                cells += ["(reference)" if r["row"] == r["reference"] else "", ""]
            else:
                lo, hi = t["ci"]
                cells += [f"{100 * t['diff']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]",
                          f"{_p(t['mcnemar_p'])} ({t['a_only']}/{t['b_only']})"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "After the last stage; Old and New: the mean of the seeds' runs [lowest, highest]; the differences "
              "pool the episodes of every training seed both rows completed (discordant: this row only / the "
              "reference only)."]
    return "\n".join(lines)


__all__ = ["against_reference", "against_table"]
