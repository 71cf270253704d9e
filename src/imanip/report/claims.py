"""Claims about a study's metrics, tested on paired episodes.

A claim compares one metric of a run (the All-average over the steps, the base skills'
forgetting, ...) between two methods. Every run of a study is evaluated on the same
evaluation seeds, so a run's success matrix is a table of episodes ``(stage, skill, seed)``
and two methods' runs of one training seed pair up episode by episode.

The difference of the metric (A minus B, the mean over the training seeds both methods
completed) gets a 95 % interval from a paired bootstrap over the evaluation seeds: one draw
of 25 seeds with replacement is applied to every stage, skill and training seed at once, so
the dependence of one scene's episodes across stages and methods stays in the draw. McNemar's
exact test on the pooled discordant episodes of the cells the metric reads is given beside it
(it treats those episodes as independent, which they are not quite: the same scene recurs
across stages). A claim is *confirmed* when the interval lies on the claimed side of 0 and
McNemar's p is below 0.05, *refuted* when the interval lies on the other side, and
*undecided* otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ..files import DataFileError
from .paired import paired_difference
from .study import base_forgetting as run_forgetting, fmt, is_complete, spread

RESAMPLES = 2000


@dataclass(frozen=True)
class Episodes:
    """One run's outcomes as an array ``success[stage, skill, seed]`` (NaN where not learned)."""

    skills: list
    seeds: list
    success: np.ndarray
    base: list  # the base stage's skills
    new: list  # per stage, its new skills
    learned: list  # per stage, the skills learned by its end

    @classmethod
    def of(cls, doc: dict) -> "Episodes":
        skills, stages = list(doc["skills"]), doc["stages"]
        seeds = None
        for t, st in enumerate(stages):
            for skill in st["learned"]:
                rec = (st.get("outcomes") or {}).get(skill)
                if not rec or "seed" not in rec:
                    raise DataFileError(f"{doc['path']}: stage {t} {skill!r} has no per-episode outcomes with seeds; "
                                        "a claim needs every episode")
                got = sorted(int(s) for s in rec["seed"])
                seeds = got if seeds is None else seeds
                if got != seeds:
                    raise DataFileError(f"{doc['path']}: stage {t} {skill!r} was evaluated on seeds {got[:3]}... "
                                        f"({len(got)}), the run's other skills on {seeds[:3]}... ({len(seeds)})")
        arr = np.full((len(stages), len(skills), len(seeds or [])), np.nan)
        col = {s: i for i, s in enumerate(seeds or [])}
        for t, st in enumerate(stages):
            for skill in st["learned"]:
                rec = st["outcomes"][skill]
                for s, ok in zip(rec["seed"], rec["success"]):
                    arr[t, skills.index(skill), col[int(s)]] = float(bool(ok))
        return cls(skills, seeds or [], arr, list(stages[0]["new"]), [list(st["new"]) for st in stages],
                   [list(st["learned"]) for st in stages])

    def cells(self, which: Callable[["Episodes"], list]) -> list:
        """The episodes (flattened) of the ``(stage, skill)`` cells ``which`` names."""
        return [bool(x) for t, j in which(self) for x in self.success[t, j]]


# -- metrics of a resampled success array (draws, stages, skills) ------------------------------

def all_average(ep: Episodes, rates: np.ndarray) -> np.ndarray:
    """The mean over the steps after the base of the mean over the learned skills."""
    with np.errstate(all="ignore"):
        return np.nanmean(rates[:, 1:, :], axis=2).mean(axis=1)


def new_average(ep: Episodes, rates: np.ndarray) -> np.ndarray:
    cols = [[ep.skills.index(s) for s in ep.new[t]] for t in range(1, rates.shape[1])]
    return np.stack([rates[:, t + 1, c].mean(axis=1) for t, c in enumerate(cols)], axis=1).mean(axis=1)


def base_forgetting(ep: Episodes, rates: np.ndarray) -> np.ndarray:
    """The base skills' best success before the last stage less their last, averaged."""
    cols = [ep.skills.index(s) for s in ep.base]
    best = rates[:, :-1, cols].max(axis=1)
    return (best - rates[:, -1, cols]).mean(axis=1)


def all_cells(ep: Episodes) -> list:
    return [(t, ep.skills.index(s)) for t in range(1, ep.success.shape[0]) for s in ep.learned[t]]


def new_cells(ep: Episodes) -> list:
    return [(t, ep.skills.index(s)) for t in range(1, ep.success.shape[0]) for s in ep.new[t]]


def final_base_cells(ep: Episodes) -> list:
    return [(ep.success.shape[0] - 1, ep.skills.index(s)) for s in ep.base]


#: metric name -> (its function of a resampled array, the cells McNemar's test reads)
METRICS = {"all_average": (all_average, all_cells), "new_average": (new_average, new_cells),
           "base_forgetting": (base_forgetting, final_base_cells)}


def _draws(count: int, resamples: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, count, size=(resamples, count))


def paired_metric(runs_a: list[dict], runs_b: list[dict], metric: str, resamples: int = RESAMPLES,
                  seed: int = 0) -> dict:
    """Metric of A minus metric of B over the training seeds both completed, with the paired
    bootstrap's 95 % interval and McNemar's p on the metric's cells (see the module)."""
    fn, cells = METRICS[metric]
    by_a = {r["seed"]: r for r in runs_a}
    by_b = {r["seed"]: r for r in runs_b}
    shared = sorted(s for s in set(by_a) & set(by_b) if is_complete(by_a[s]) and is_complete(by_b[s]))
    if not shared:
        return dict(metric=metric, seeds=[], diff=None)
    pairs = [(Episodes.of(by_a[s]), Episodes.of(by_b[s])) for s in shared]
    seeds = pairs[0][0].seeds
    for a, b in pairs:
        if a.seeds != seeds or b.seeds != seeds or a.skills != b.skills:
            raise DataFileError(f"{metric}: the runs were evaluated on other seeds or skills; they do not pair")
    draws = _draws(len(seeds), resamples, seed)

    def value(ep: Episodes) -> float:
        return float(fn(ep, ep.success.mean(axis=2)[None])[0])

    def resampled(ep: Episodes) -> np.ndarray:  # (resamples,): the metric on each draw of seeds
        return fn(ep, ep.success[:, :, draws].mean(axis=3).transpose(2, 0, 1))

    va, vb = [value(a) for a, _ in pairs], [value(b) for _, b in pairs]
    boot = np.mean([resampled(a) - resampled(b) for a, b in pairs], axis=0)
    test = paired_difference([x for a, _ in pairs for x in a.cells(cells)],
                             [x for _, b in pairs for x in b.cells(cells)])
    return dict(metric=metric, seeds=shared, a=float(np.mean(va)), b=float(np.mean(vb)),
                diff=float(np.mean(va) - np.mean(vb)),
                ci=[float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))], episodes=test["n"],
                a_only=test["a_only"], b_only=test["b_only"], mcnemar_p=test["mcnemar_p"])


def verdict(test: dict, sign: int = 1) -> str:
    """``sign`` +1: the claim is A's metric above B's; -1: below."""
    if test.get("diff") is None:
        return "not run"
    lo, hi = (sign * x for x in test["ci"])
    lo, hi = min(lo, hi), max(lo, hi)
    if lo > 0 and test["mcnemar_p"] < 0.05:
        return "confirmed"
    if hi < 0:
        return "refuted"
    return "undecided"


def new_skill_against(runs: list[dict], reference: dict) -> list[dict]:
    """Per step, the new skill's episodes (every seed of the method) paired with ``reference``'s
    on the same evaluation seeds: ``imanip eval --json`` of another policy on the new skills
    (the base before any training on them, or each skill's single-skill ceiling)."""
    rows = []
    steps = max(len(r["stages"]) for r in runs)
    for t in range(1, steps):
        a, b, skills = [], [], []
        for r in runs:
            if t >= len(r["stages"]):
                continue
            st = r["stages"][t]
            for skill in st["new"]:
                ref = reference.get(skill)
                if not isinstance(ref, dict) or "per_episode_seed" not in ref:
                    raise DataFileError(f"reference outcomes: none of {skill!r} with per-episode seeds "
                                        "(expected imanip eval --json)")
                before = dict(zip(ref["per_episode_seed"], ref["per_episode"]))
                rec = st["outcomes"][skill]
                for s, ok in zip(rec["seed"], rec["success"]):
                    if s in before:
                        a.append(bool(ok))
                        b.append(bool(before[s]))
                skills.append(skill)
        if a:
            rows.append(dict(step=t, skill=sorted(set(skills)), **paired_difference(a, b)))
    return rows


def learned(row: dict) -> str:
    """A step's new skill against the base before it: ``learned`` when the paired interval lies
    above 0, ``not learned`` when not one episode succeeds, ``undecided`` otherwise."""
    if row["ci"][0] > 0:
        return "learned"
    return "not learned" if row["rate_a"] == 0 else "undecided"


# -- the paper's claims ---------------------------------------------------------------------

def _pct(x) -> str:
    return f"{100 * x:.1f} %"


def _pts(test: dict) -> str:
    lo, hi = test["ci"]
    return f"{100 * test['diff']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"


def _p(test: dict) -> str:
    p = test["mcnemar_p"]
    return (f"{p:.3f}" if p >= 0.001 else f"{p:.1e}") + f" ({test['a_only']}/{test['b_only']})"


def _metric_claim(claim, paper, groups, a, b, metric, sign, labels) -> Optional[dict]:
    if a not in groups or b not in groups:
        return None
    test = paired_metric(groups[a], groups[b], metric)
    la, lb = labels.get(a, a), labels.get(b, b)
    if test["diff"] is None:
        return dict(claim=claim, paper=paper, ours=f"no complete run of both {la} and {lb}", diff="", p="",
                    verdict="not run")
    seeds = ",".join(str(s) for s in test["seeds"])
    return dict(claim=claim, paper=paper, ours=f"{la} {_pct(test['a'])}, {lb} {_pct(test['b'])} (seeds {seeds})",
                diff=_pts(test), p=_p(test), verdict=verdict(test, sign), test=test)


def _targets(groups: dict, ours: str, ceilings: Optional[dict], labels: dict) -> list[dict]:
    """The targets set for our method: met or missed on the point estimate (the mean of the
    seeds), with the paired test beside it where there is one; a miss says by how much."""
    name, rows = labels.get(ours, ours), []
    f = spread(run_forgetting(r) for r in groups[ours] if is_complete(r))
    if f is not None:
        rows.append(dict(claim=f"target: {name} forgets <= 3 pts of the base skills after the last step", paper="",
                         ours=f"{fmt(f, points=True)} pts", diff="", p="",
                         verdict="met" if f["mean"] <= 0.03 else f"missed by {100 * (f['mean'] - 0.03):.1f} pts"))
    joint = _metric_claim(f"target: {name}'s All-average >= joint training's", "", groups, ours, "joint",
                          "all_average", +1, labels)
    if joint is not None and "test" in joint:
        d = joint["test"]["diff"]
        joint["verdict"] = "met" if d >= 0 else f"missed by {-100 * d:.1f} pts"
        rows.append(joint)
    if ceilings is not None:
        steps = new_skill_against(groups[ours], ceilings)
        if steps:
            a = sum(t["rate_a"] for t in steps) / len(steps)
            b = sum(t["rate_b"] for t in steps) / len(steps)
            per = "; ".join(f"{t['skill'][0]} {_pct(t['rate_a'])} vs {_pct(t['rate_b'])} ({_pts(t)}, p {_p(t)})"
                            for t in steps)
            rows.append(dict(claim=f"target: {name}'s New-average >= the mean of the single-skill ceilings", paper="",
                             ours=f"{_pct(a)} vs {_pct(b)}: {per}", diff="", p="",
                             verdict="met" if a >= b else f"missed by {100 * (b - a):.1f} pts"))
    return rows


def study_claims(groups: dict, zero_shot: Optional[dict] = None, ceilings: Optional[dict] = None,
                 ours: Optional[str] = None, labels: Optional[dict] = None) -> list[dict]:
    """The paper's B5-5N1 claims (and, with ``ours``, the claims made for our method) over the
    methods present in ``groups`` (:func:`.study.method_groups`)."""
    labels = labels or {}
    rows = [
        _metric_claim("iManip's All-average is above TIB's", "45.5 % vs 22.5 % (P-TIB)", groups, "imanip", "tib",
                      "all_average", +1, labels),
        _metric_claim("TIB's All-average is above finetune's", "22.5 % vs 5.9 % (PerAct)", groups, "tib", "finetune",
                      "all_average", +1, labels),
        _metric_claim("iManip forgets the base skills less than finetune", "base skills after step 5: iManip 45.6 % "
                      "of 56.0 %; PerAct's Old 1.3 % of 44.0 %", groups, "imanip", "finetune", "base_forgetting", -1,
                      labels),
    ]
    if zero_shot is not None:
        for method in ("imanip", ours):
            if method not in groups:
                continue
            steps = new_skill_against(groups[method], zero_shot)
            if not steps:
                continue
            per = "; ".join(f"{t['skill'][0]} {_pct(t['rate_a'])} vs {_pct(t['rate_b'])}: {learned(t)} "
                            f"({_pts(t)}, p {_p(t)})" for t in steps)
            states = [learned(t) for t in steps]
            state = "confirmed" if all(s == "learned" for s in states) else \
                "refuted" if "not learned" in states else "undecided"
            rows.append(dict(claim=f"{labels.get(method, method)} learns the new skill at each step (against the "
                             "base policy on the same seeds)", paper="iManip New 52, 32, 64, 16, 12 %", ours=per,
                             diff="", p="", verdict=state, steps=steps))
    if ours is not None and ours in groups:
        rows += _targets(groups, ours, ceilings, labels)
    return [r for r in rows if r is not None]


def claims_table(rows: list[dict]) -> str:
    lines = ["| claim | paper (RLBench) | ours | paired difference, pts [95 % CI] | McNemar p (discordant A/B) "
             "| verdict |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['claim']} | {r['paper']} | {r['ours']} | {r['diff']} | {r['p']} | **{r['verdict']}** |")
    lines += ["", "Differences: A minus B, the mean over the training seeds both completed; the interval is a paired "
              "bootstrap over the evaluation seeds (2,000 draws, one draw for every stage, skill and training seed); "
              "McNemar's exact p on the pooled episodes the metric reads. Confirmed: the interval on the claimed side "
              "of 0 and p < 0.05; refuted: on the other side; otherwise undecided. A target is met or missed on the "
              "mean of the seeds."]
    return "\n".join(lines)


__all__ = ["Episodes", "METRICS", "RESAMPLES", "claims_table", "learned", "new_skill_against", "paired_metric",
           "study_claims", "verdict"]
