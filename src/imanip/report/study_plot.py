"""A study's figure: Old and All after each step, one colour per method, every seed drawn."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from .paper import paper_rows
from .study import method_groups


def write_study_figure(docs: list[dict], path: str | Path, labels: Optional[dict] = None,
                       paper: bool = True) -> Path:
    """Two panels (Old, All) over Base, Step 1, ...: each seed's run as a thin line, the
    seeds' mean as a thick one; the paper's iManip dotted, for scale only (another suite)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = labels or {}
    groups = method_groups(docs)
    steps = max(len(d["stages"]) for d in docs)
    x = np.arange(steps)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (method, runs) in enumerate(groups.items()):
        colour = colours[i % len(colours)]
        for ax, key in zip(axes, ("old", "all")):
            curves = []
            for r in runs:
                # Old at the base is the base itself: every skill there is "old" for the next step
                ys = [r["metrics"]["all"][0] if t == 0 else r["metrics"][key][t] for t in range(len(r["stages"]))]
                ys = [np.nan if y is None else 100 * y for y in ys]
                ys += [np.nan] * (steps - len(ys))
                curves.append(ys)
                ax.plot(x, ys, color=colour, linewidth=0.8, alpha=0.45, marker=".", markersize=4)
            mean = np.nanmean(np.array(curves), axis=0) if len(curves) > 1 else np.array(curves[0])
            seeds = ",".join(str(r["seed"]) for r in runs)
            ax.plot(x, mean, color=colour, linewidth=2.2, marker="o", markersize=5,
                    label=f"{labels.get(method, method)} (seeds {seeds})")
    if paper:
        ref = paper_rows(docs[0]["scenario"]).get("imanip")
        if ref:
            for ax, key in zip(axes, ("old", "all")):
                ys = [ref["base"]] + ref[key]
                ax.plot(np.arange(len(ys)), ys, color="grey", linestyle=":", linewidth=1.5,
                        label="paper's iManip (RLBench, 100k GPU iterations)")
    names = ["Base"] + [f"Step {t}" for t in range(1, steps)]
    for ax, title in zip(axes, ("Old skills", "All learned skills")):
        ax.set_xticks(x, names)
        ax.set_title(f"{title} (thin: one seed; thick: mean)", fontsize=10)
        ax.set_ylim(-3, 70)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success (%)")
    axes[1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.suptitle(f"{docs[0]['scenario']}: 25 episodes per skill and stage", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def write_rows_figure(docs: list[dict], path: str | Path, labels: Optional[dict] = None) -> Path:
    """For a one-step study (an ablation, a replay comparison): Old and New after the stage,
    one line of the figure per row, each seed's run as a point with its 95 % Wilson interval
    over the pooled episodes, the seeds' mean as a bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .against import _cells
    from .claims import Episodes
    from .intervals import wilson_interval

    labels = labels or {}
    groups = method_groups(docs)
    names = list(groups)
    fig, axes = plt.subplots(1, 2, figsize=(10, 0.9 + 0.45 * len(names)), sharey=True)
    for ax, which in zip(axes, ("old", "new")):
        for i, name in enumerate(names):
            rates = []
            runs = groups[name]
            for k, r in enumerate(runs):
                flags = _cells(Episodes.of(r), which)
                rate = sum(flags) / len(flags)
                lo, hi = wilson_interval(rate, len(flags))
                y = i + (k - (len(runs) - 1) / 2) * 0.18
                ax.errorbar(100 * rate, y, xerr=[[100 * (rate - lo)], [100 * (hi - rate)]], fmt="o", markersize=4,
                            capsize=2, color=f"C{k}", label=f"seed {r['seed']}" if i == 0 else None)
                rates.append(rate)
            ax.plot([100 * sum(rates) / len(rates)] * 2, [i - 0.3, i + 0.3], color="k", linewidth=2)
        ax.set_title(f"{'Old' if which == 'old' else 'New'} skills after the stage (bars: 95 % Wilson; black: mean)",
                     fontsize=9)
        ax.set_xlim(-2, 102)
        ax.grid(alpha=0.3, axis="x")
        ax.set_xlabel("success (%)")
    axes[0].set_yticks(range(len(names)), [labels.get(n, n) for n in names])
    axes[0].invert_yaxis()
    axes[1].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{docs[0]['scenario']}: every row's seeds", fontsize=10, y=1.08)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


__all__ = ["write_rows_figure", "write_study_figure"]
