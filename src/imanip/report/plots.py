"""Plots of one run: the success matrix, Old/New/All by stage, per-skill curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .intervals import episodes_of, wilson_interval


def _matrix(doc):
    skills = doc["skills"]
    mat = np.full((len(doc["stages"]), len(skills)), np.nan)
    for t, st in enumerate(doc["stages"]):
        for j, s in enumerate(skills):
            if s in st["learned"] and s in st["success"]:
                mat[t, j] = st["success"][s]
    return mat


#: line styles and markers cycled so that lines which coincide stay distinguishable
_STYLES = [("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"), ("-", "v"), ("--", "P"), (":", "X"), ("-.", "*")]


def _offsets(count: int, width: float = 0.12) -> np.ndarray:
    """Small horizontal shifts, so equal values at one stage are drawn side by side."""
    return np.linspace(-width, width, count) if count > 1 else np.zeros(1)


def write_plots(doc: dict, folder: str | Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    skills, stages = doc["skills"], doc["stages"]
    labels = ["Base"] + [f"Step {t}" for t in range(1, len(stages))]
    mat = _matrix(doc)
    n = episodes_of(doc)
    episodes_note = f", {n} episodes per rate" if n else ""
    paths = []

    def save(fig, name):
        paths.append(folder / name)
        # bbox "tight": long skill names and titles are never cut.
        fig.savefig(paths[-1], dpi=120, bbox_inches="tight")
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(2.0 + 0.8 * len(skills), 1.8 + 0.5 * len(stages)))
    im = ax.imshow(100 * mat, vmin=0, vmax=100, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(skills)), skills, rotation=40, ha="right")
    ax.set_yticks(range(len(stages)), labels)
    ax.set_xlabel("skill")
    ax.set_ylabel("after stage")
    for t in range(mat.shape[0]):
        for j in range(mat.shape[1]):
            if not np.isnan(mat[t, j]):
                ax.text(j, t, f"{100 * mat[t, j]:.0f}", ha="center", va="center", color="w" if mat[t, j] < 0.6 else "k")
    fig.colorbar(im, ax=ax, label="success (%)")
    ax.set_title(f"{doc.get('method')} on {doc.get('scenario')}: success (%){episodes_note}", fontsize=10)
    save(fig, "success_matrix.png")

    m = doc["metrics"]
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    x = np.arange(len(stages))
    for (name, dx), (ls, mk) in zip(zip(("old", "new", "all"), _offsets(3)), _STYLES):
        ys = [np.nan if v is None else 100 * v for v in m[name]]
        ax.plot(x + dx, ys, linestyle=ls, marker=mk, label=name.capitalize())
    ax.set_xticks(x, labels)
    ax.set_ylabel("success (%)")
    ax.set_ylim(-3, 103)
    ax.legend(title="skills", fontsize=8)
    ax.set_title(f"Old / New / All by stage{episodes_note}", fontsize=10)
    save(fig, "old_new_all.png")

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for j, (s, dx) in enumerate(zip(skills, _offsets(len(skills), 0.2))):
        ls, mk = _STYLES[j % len(_STYLES)]
        ys = 100 * mat[:, j]
        err = None
        if n:
            bounds = [wilson_interval(v, n) if not np.isnan(v) else (np.nan, np.nan) for v in mat[:, j]]
            err = np.array([[100 * (v - lo), 100 * (hi - v)] for v, (lo, hi) in zip(mat[:, j], bounds)]).T
        ax.errorbar(x + dx, ys, yerr=err, linestyle=ls, marker=mk, markersize=4, capsize=2, label=s)
    ax.set_xticks(x, labels)
    ax.set_ylabel("success (%)")
    ax.set_ylim(-3, 103)
    ax.legend(fontsize=7, ncol=2, loc="center left", bbox_to_anchor=(1.01, 0.5))
    title = "per-skill success" + (f" (bars: 95 % Wilson intervals, {n} episodes)" if n else "")
    ax.set_title(title, fontsize=10)
    save(fig, "per_skill.png")
    return paths
