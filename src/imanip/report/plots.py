"""Plots of one run: the success matrix, Old/New/All by stage, per-skill curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _matrix(doc):
    skills = doc["skills"]
    mat = np.full((len(doc["stages"]), len(skills)), np.nan)
    for t, st in enumerate(doc["stages"]):
        for j, s in enumerate(skills):
            if s in st["learned"] and s in st["success"]:
                mat[t, j] = st["success"][s]
    return mat


def write_plots(doc: dict, folder: str | Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    skills, stages = doc["skills"], doc["stages"]
    labels = ["Base"] + [f"Step {t}" for t in range(1, len(stages))]
    mat = _matrix(doc)
    paths = []

    fig, ax = plt.subplots(figsize=(1.0 + 0.7 * len(skills), 1.2 + 0.45 * len(stages)))
    im = ax.imshow(mat, vmin=0, vmax=1, cmap="viridis")
    ax.set_xticks(range(len(skills)), skills, rotation=45, ha="right")
    ax.set_yticks(range(len(stages)), labels)
    for t in range(mat.shape[0]):
        for j in range(mat.shape[1]):
            if not np.isnan(mat[t, j]):
                ax.text(j, t, f"{100 * mat[t, j]:.0f}", ha="center", va="center", color="w" if mat[t, j] < 0.6 else "k")
    fig.colorbar(im, ax=ax, label="success")
    ax.set_title(f"{doc.get('method')} on {doc.get('scenario')}")
    fig.tight_layout()
    paths.append(folder / "success_matrix.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    m = doc["metrics"]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    x = np.arange(len(stages))
    for name in ("old", "new", "all"):
        ys = [np.nan if v is None else 100 * v for v in m[name]]
        ax.plot(x, ys, marker="o", label=name.capitalize())
    ax.set_xticks(x, labels)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.legend()
    ax.set_title("Old / New / All by stage")
    fig.tight_layout()
    paths.append(folder / "old_new_all.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for j, s in enumerate(skills):
        ax.plot(x, 100 * mat[:, j], marker=".", label=s)
    ax.set_xticks(x, labels)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("per-skill success")
    fig.tight_layout()
    paths.append(folder / "per_skill.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths
