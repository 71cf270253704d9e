"""Paired differences between methods, episode by episode.

Runs of different methods on one scenario are evaluated on the same fixed seeds, so the
episode on seed ``s`` of method A and the one on seed ``s`` of method B share a scene. Most
of the noise in a success rate over 10-25 episodes is which scenes happened to be easy;
pairing cancels it, so a paired difference is resolved with far fewer episodes than two
independent rates would need. Only the discordant pairs (one method succeeds, the other
fails) carry information about which method is better, which is what McNemar's test uses.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

from ..files import DataFileError
from .intervals import wilson_interval


def _mcnemar_exact(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p: a binomial test with p = 1/2 on the discordant pairs."""
    m = a_only + b_only
    if m == 0:
        return 1.0
    tail = sum(math.comb(m, i) for i in range(min(a_only, b_only) + 1))
    # Integer numerator and denominator: true division stays exact to rounding for any m.
    return min(1.0, 2 * tail / 2**m)


def _newcombe(both: int, a_only: int, b_only: int, neither: int, z: float) -> tuple[float, float]:
    """Newcombe's (1998) method 10 for a paired difference: square-and-add of the two Wilson intervals."""
    n = both + a_only + b_only + neither
    p1, p2 = (both + a_only) / n, (both + b_only) / n
    l1, u1 = wilson_interval(p1, n, z)
    l2, u2 = wilson_interval(p2, n, z)
    margins = (both + a_only) * (b_only + neither) * (both + b_only) * (a_only + neither)
    phi = 0.0
    if margins:
        # The correlation of the two rates, continuity-corrected towards 0 when positive, as
        # Newcombe specifies; with b = c = 0 it stays below 1, so the interval keeps a width.
        cross = both * neither - a_only * b_only
        phi = (cross - n / 2 if cross > n / 2 else min(cross, 0)) / math.sqrt(margins)
    diff = p1 - p2
    lower = diff - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    upper = diff + math.sqrt(max(0.0, (p2 - l2) ** 2 - 2 * phi * (p2 - l2) * (u1 - p1) + (u1 - p1) ** 2))
    return max(-1.0, lower), min(1.0, upper)


def _as_bools(xs: Sequence, name: str) -> list[bool]:
    out = []
    for i, x in enumerate(xs):
        if isinstance(x, bool) or (isinstance(x, int) and x in (0, 1)):
            out.append(bool(x))
        else:
            raise ValueError(f"paired_difference: {name}[{i}] must be a success flag (bool), got {x!r}")
    return out


def paired_difference(a: Sequence[bool], b: Sequence[bool], z: float = 1.96) -> dict:
    """Success of A minus success of B over paired episodes (``a[i]`` and ``b[i]`` share a seed).

    The interval (``z`` = 1.96: 95 %) is the normal approximation for the mean of the paired
    differences d_i = a_i - b_i: diff ± z·sd(d)/√n with the n - 1 sample standard deviation.
    When every d_i is equal (no discordant pairs, or all of one sign, or n = 1) that standard
    error is 0 and the interval would claim certainty from a handful of episodes; there,
    Newcombe's method 10 (Stat. Med. 17:2635, 1998) replaces it: it combines the Wilson
    intervals of the two rates (the ones :mod:`.intervals` reports) through their
    correlation, stays inside [-1, 1] and keeps a width at 0 discordant pairs, with coverage
    close to nominal at small n in Newcombe's comparison. ``ci_method`` says which was used.

    ``a_only`` and ``b_only`` count the discordant pairs; ``mcnemar_p`` is McNemar's exact
    two-sided p-value on them (1.0 when there are none).
    """
    a, b = _as_bools(a, "a"), _as_bools(b, "b")
    if len(a) != len(b):
        raise ValueError(f"paired_difference: a and b must pair up, got {len(a)} and {len(b)} episodes")
    n = len(a)
    if n == 0:
        raise ValueError("paired_difference: no paired episodes")
    both = sum(x and y for x, y in zip(a, b))
    a_only = sum(x and not y for x, y in zip(a, b))
    b_only = sum(y and not x for x, y in zip(a, b))
    neither = n - both - a_only - b_only
    diff = (a_only - b_only) / n
    # n(n-1)·var(d) in integers, so "every d_i equal" is an exact zero, not a rounding accident.
    spread = n * (a_only + b_only) - (a_only - b_only) ** 2 if n > 1 else 0
    if spread > 0:
        se = math.sqrt(spread / (n * (n - 1)) / n)
        ci, method = (max(-1.0, diff - z * se), min(1.0, diff + z * se)), "wald"
    else:
        ci, method = _newcombe(both, a_only, b_only, neither, z), "newcombe"
    return dict(n=n, rate_a=(both + a_only) / n, rate_b=(both + b_only) / n, diff=diff, ci=list(ci),
                ci_method=method, a_only=a_only, b_only=b_only, mcnemar_p=_mcnemar_exact(a_only, b_only))


# -- runs -----------------------------------------------------------------------------------

def _episodes(doc: dict, t: int, skill: str, missing: list) -> Optional[dict]:
    """``{episode seed: (variation or None, success)}`` of one run's stage and skill.

    None, with the reason noted in ``missing``, when the run did not keep them."""
    where = f"{doc['path']}: stage {t} outcomes"
    outcomes = doc["stages"][t].get("outcomes") or {}
    if not isinstance(outcomes, dict):
        raise DataFileError(f"{where} must map skill -> episode lists, got {type(outcomes).__name__}")
    rec = outcomes.get(skill)
    if rec is None:
        _note(missing, doc["path"], t, skill, "no per-episode outcomes")
        return None
    where += f"[{skill!r}]"
    if not isinstance(rec, dict):
        raise DataFileError(f"{where} must be an object of episode lists, got {type(rec).__name__}")
    if "seed" not in rec:
        _note(missing, doc["path"], t, skill, "outcomes without 'seed': its episodes cannot be matched")
        return None
    seeds, success, variation = rec["seed"], rec.get("success"), rec.get("variation")
    for key, xs in (("seed", seeds), ("success", success), ("variation", variation)):
        if xs is None and key == "variation":
            continue
        if not isinstance(xs, list) or len(xs) != len(seeds):
            got = f"{len(xs)} entries" if isinstance(xs, list) else repr(xs)
            raise DataFileError(f"{where}[{key!r}] must be a list with one entry per seed "
                                f"({len(seeds) if isinstance(seeds, list) else '?'}), got {got}")
    episodes = {}
    for i, s in enumerate(seeds):
        if isinstance(s, bool) or not isinstance(s, int):
            raise DataFileError(f"{where}['seed'][{i}] must be an integer, got {s!r}")
        if s in episodes:
            raise DataFileError(f"{where}: seed {s} appears twice; each evaluation seed is one episode")
        ok = success[i]
        if not (isinstance(ok, bool) or (isinstance(ok, int) and ok in (0, 1))):
            raise DataFileError(f"{where}['success'][{i}] must be a bool, got {ok!r}")
        episodes[s] = (None if variation is None else variation[i], bool(ok))
    return episodes


def _note(missing: list, path, stage, skill, reason: str) -> None:
    entry = dict(path=path, stage=stage, skill=skill, reason=reason)
    if entry not in missing:  # a run compared with several methods is reported once
        missing.append(entry)


def _same_stage(da: dict, db: dict, t: int) -> None:
    for key in ("new", "learned"):
        got_a, got_b = da["stages"][t][key], db["stages"][t][key]
        if set(got_a) != set(got_b):
            raise DataFileError(f"{db['path']}: stage {t} {key!r} is {got_b}, but {da['path']} (same scenario "
                                f"{da['scenario']!r}) has {got_a}; paired episodes need the same stages")


def _pair_runs(da: dict, db: dict, acc: dict, missing: list) -> None:
    """Add the paired episodes of two runs (same scenario and seed) to ``acc[stage]``."""
    short, long_ = sorted((da, db), key=lambda d: len(d["stages"]))
    for t in range(len(short["stages"]), len(long_["stages"])):
        _note(missing, short["path"], t, None, f"no stage {t} to pair with {long_['path']}'s (a run that stopped early?)")
    for t in range(len(short["stages"])):
        _same_stage(da, db, t)
        cells = acc.setdefault(t, dict(stage=da["stages"][t], skills={}))["skills"]
        in_b = db["stages"][t]["success"]
        for skill in da["stages"][t]["success"]:
            if skill not in in_b:
                continue
            ea, eb = _episodes(da, t, skill, missing), _episodes(db, t, skill, missing)
            if ea is None or eb is None:
                continue
            shared = [s for s in sorted(ea) if s in eb]
            # The same seed asking for another instruction is another episode.
            clash = [s for s in shared if None not in (ea[s][0], eb[s][0]) and ea[s][0] != eb[s][0]]
            if clash:
                _note(missing, db["path"], t, skill,
                      f"seeds {clash} ask for other variations than in {da['path']}; left unpaired")
            shared = [s for s in shared if s not in clash]
            if not shared:
                _note(missing, db["path"], t, skill, f"no evaluation seed in common with {da['path']}")
                continue
            cell = cells.setdefault(skill, dict(a=[], b=[], seeds=set()))
            cell["a"] += [ea[s][1] for s in shared]
            cell["b"] += [eb[s][1] for s in shared]
            cell["seeds"].add(da["seed"])


def _row(scenario, t, skill, skills, ma, mb, cells: list, pooled: bool) -> dict:
    a = [x for c in cells for x in c["a"]]
    b = [x for c in cells for x in c["b"]]
    seeds = sorted(set().union(*(c["seeds"] for c in cells)))
    return dict(scenario=scenario, stage=t, skill=skill, pooled=pooled, skills=skills, a=ma, b=mb, seeds=seeds,
                **paired_difference(a, b))


def paired_comparison(docs: list[dict]) -> dict:
    """Every pair of methods within a scenario, compared episode by episode.

    ``docs`` are runs as :func:`.compare.load_run` returns them. Methods pair in the order
    they are first given, each with every later one: A is the earlier, so with one's own
    method first a positive difference means it is better. A method's runs pair with the
    other method's run of the same ``seed`` (its training seed), and within those, episodes
    pair by evaluation seed (and variation, where both runs record it); the episodes of all
    matched seeds pool into one row per stage and skill, and into an ``old`` row (the
    skills learned before the stage) and a ``new`` row (the stage's new skills) per stage.
    Two runs with the same scenario, method and seed are refused: one of them would be
    silently dropped or counted twice.

    Returns ``{"rows": [...], "missing": [...]}``; ``missing`` names the file, stage and
    skill (None for a whole run) of everything that could not be paired, and why.
    """
    by_scenario: dict = {}
    for d in docs:
        runs = by_scenario.setdefault(d["scenario"], {}).setdefault(d["method"], {})
        if d["seed"] in runs:
            raise ValueError(f"{runs[d['seed']]['path']} and {d['path']} are both method {d['method']!r} seed "
                             f"{d['seed']} on {d['scenario']!r}; pairing needs one run per method and seed")
        runs[d["seed"]] = d
    rows, missing = [], []
    for scenario, methods in by_scenario.items():
        names = list(methods)
        for i, ma in enumerate(names):
            for mb in names[i + 1:]:
                ra, rb = methods[ma], methods[mb]
                for mine, theirs, other in ((ra, rb, mb), (rb, ra, ma)):
                    for seed, d in mine.items():
                        if seed not in theirs:
                            _note(missing, d["path"], None, None, f"no {other!r} run with seed {seed} to pair with")
                acc: dict = {}
                for seed in sorted(set(ra) & set(rb)):
                    _pair_runs(ra[seed], rb[seed], acc, missing)
                for t in sorted(acc):
                    stage, cells = acc[t]["stage"], acc[t]["skills"]
                    for skill, cell in cells.items():
                        rows.append(_row(scenario, t, skill, [skill], ma, mb, [cell], pooled=False))
                    old = [k for k in stage["learned"] if k not in stage["new"] and k in cells]
                    new = [k for k in stage["new"] if k in cells]
                    for name, skills in (("old", old), ("new", new)):
                        if skills:
                            rows.append(_row(scenario, t, name, skills, ma, mb, [cells[k] for k in skills],
                                             pooled=True))
    return dict(rows=rows, missing=missing)


# -- table ----------------------------------------------------------------------------------

def _p(p: float) -> str:
    return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


def paired_table(result: dict) -> str:
    """The rows of :func:`paired_comparison` as a markdown table, percentage points throughout."""
    head = ("| scenario | stage | skill | A | B | n | A % | B % | diff (pts) | 95 % CI (pts) | discordant A/B "
            "| McNemar p |")
    lines = [head, "|" + "---|" * 12]
    fallback = False
    for r in result["rows"]:
        skill = f"**{r['skill'].capitalize()}**" if r["pooled"] else r["skill"]
        lo, hi = r["ci"]
        mark = "*" if r["ci_method"] == "newcombe" else ""
        fallback = fallback or bool(mark)
        lines.append(
            f"| {r['scenario']} | {r['stage']} | {skill} | {r['a']} | {r['b']} | {r['n']} | {100 * r['rate_a']:.1f} "
            f"| {100 * r['rate_b']:.1f} | {100 * r['diff']:+.1f} | {100 * lo:+.1f} to {100 * hi:+.1f}{mark} "
            f"| {r['a_only']}/{r['b_only']} | {_p(r['mcnemar_p'])} |"
        )
    notes = []
    if fallback:
        notes.append("\\* every paired difference is the same (e.g. no discordant pairs), so the normal interval "
                     "has no width: Newcombe's method 10 (from the two Wilson intervals) instead.")
    for m in result["missing"]:
        where = ("" if m["stage"] is None else f" stage {m['stage']}") + ("" if m["skill"] is None else f" {m['skill']}")
        notes.append(f"- not paired: {m['path']}{where}: {m['reason']}")
    return "\n".join(lines + ([""] + notes if notes else []))
