"""The success table in the paper's layout: skills by stage, then Old, New and All."""

from __future__ import annotations

from .intervals import episodes_of, wilson_interval


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _rate(x, episodes) -> str:
    """A success rate in percent with its 95 % Wilson interval when the episodes are known."""
    if x is None or not episodes:
        return _pct(x)
    lo, hi = wilson_interval(float(x), episodes)
    return f"{100 * x:.1f} ({100 * lo:.0f}-{100 * hi:.0f})"


def success_table(doc: dict, intervals: bool = True) -> str:
    stages = doc["stages"]
    m = doc["metrics"]
    n = episodes_of(doc) if intervals else None
    head = ["skill", "Base"] + [f"Step {t}" for t in range(1, len(stages))] + ["Forgetting"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for skill in doc["skills"]:
        row = [skill]
        for st in stages:
            row.append(_rate(st["success"].get(skill), n) if skill in st["learned"] else "")
        row.append(_pct(m["forgetting_per_skill"].get(skill)))
        lines.append("| " + " | ".join(row) + " |")
    for name in ("old", "new", "all"):
        row = [f"**{name.capitalize()}**"] + [_pct(v) for v in m[name]] + [""]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def markdown_report(doc: dict) -> str:
    m = doc["metrics"]
    stages = doc["stages"]
    n = episodes_of(doc)
    counts = (f" Each rate is over {n} closed-loop episodes per skill, with its 95 % Wilson interval in "
              "parentheses." if n else " The episode count behind each rate is not recorded.")
    out = [
        f"# {doc.get('method', '?')} on {doc.get('scenario', '?')} (seed {doc.get('seed', '?')})",
        "",
        "Success rates in percent, per skill after each stage; Old = skills learned before the step, "
        "New = the step's new skills, All = every learned skill." + counts,
        "",
        success_table(doc),
        "",
        f"- Base: {_pct(m['base'])}",
        f"- Average over the incremental steps: Old {_pct(m['avg_old'])}, New {_pct(m['avg_new'])}, All {_pct(m['avg_all'])}",
        f"- Forgetting (mean): {_pct(m['forgetting'])}; backward transfer: {_pct(m['bwt'])}"
        + (f"; forward transfer: {_pct(m['fwt'])}" if m.get("fwt") is not None else ""),
    ]
    if any("seconds" in st for st in stages):
        out += ["", "| stage | new | trainable params | total params | steps | steps to plateau | seconds |",
                "|---|---|---|---|---|---|---|"]
        for t, st in enumerate(stages):
            out.append(
                f"| {t} | {', '.join(st['new'])} | {st.get('trainable_params', '-')} | {st.get('total_params', '-')} "
                f"| {st.get('steps', '-')} | {st.get('steps_to_plateau', '-')} | {st.get('seconds', '-')} |"
            )
    return "\n".join(out) + "\n"
