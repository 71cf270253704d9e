"""Loading runs (recomputing every metric from the stages) and comparing them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..continual.metrics import compute_metrics
from ..files import DataFileError, read_json

REQUIRED = ("scenario", "skills", "stages")


def load_run(path: str | Path) -> dict:
    """A run's results.json (a folder or the file), its metrics recomputed from ``success``."""
    path = Path(path)
    file = path / "results.json" if path.is_dir() else path
    if not file.is_file():
        raise FileNotFoundError(f"{path}: no results.json")
    doc = read_json(file, "results file", required=REQUIRED)
    if not isinstance(doc["stages"], list) or not isinstance(doc["skills"], list):
        raise DataFileError(f"{file}: 'stages' and 'skills' must be lists")
    for t, st in enumerate(doc["stages"]):
        if not isinstance(st, dict):
            raise DataFileError(f"{file}: stage {t} is a {type(st).__name__}, expected an object")
        for key in ("new", "learned", "success"):
            if key not in st:
                raise DataFileError(f"{file}: stage {t} lacks {key!r}")
        success = st["success"]
        if not isinstance(success, dict):
            raise DataFileError(f"{file}: stage {t} 'success' must map skill -> rate, got {success!r}")
        for skill, rate in success.items():
            if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0.0 <= rate <= 1.0:
                raise DataFileError(f"{file}: stage {t} success[{skill!r}] must be a rate in [0, 1], got {rate!r}")
    doc.setdefault("method", "?")
    doc.setdefault("seed", 0)
    try:
        doc["metrics"] = compute_metrics(doc["stages"])
    except ValueError as exc:
        raise ValueError(f"{file}: {exc}") from None
    doc["path"] = str(file)
    return doc


def _ms(values):
    vals = [v for v in values if v is not None]
    if not vals:
        return None, None
    return float(np.mean(vals)), float(np.std(vals))


def compare_runs(docs: list[dict]) -> dict:
    """Group runs by (scenario, method): mean and standard deviation over seeds."""
    groups: dict = {}
    for d in docs:
        groups.setdefault((d["scenario"], d["method"]), []).append(d)
    rows = []
    for (scenario, method), ds in sorted(groups.items()):
        row = dict(scenario=scenario, method=method, seeds=sorted(d["seed"] for d in ds))
        for key in ("base", "avg_old", "avg_new", "avg_all", "forgetting", "bwt"):
            row[key], row[key + "_std"] = _ms([d["metrics"][key] for d in ds])
        row["final_all"], row["final_all_std"] = _ms([d["metrics"]["all"][-1] for d in ds])
        rows.append(row)
    return dict(rows=rows)


def comparison_table(table: dict) -> str:
    def f(m, s):
        if m is None:
            return "-"
        return f"{100 * m:.1f} ± {100 * s:.1f}" if s else f"{100 * m:.1f}"

    head = "| scenario | method | seeds | Base | Avg Old | Avg All | Final All | Forgetting | BWT |"
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for r in table["rows"]:
        lines.append(
            f"| {r['scenario']} | {r['method']} | {len(r['seeds'])} | {f(r['base'], r['base_std'])} | "
            f"{f(r['avg_old'], r['avg_old_std'])} | {f(r['avg_all'], r['avg_all_std'])} | "
            f"{f(r['final_all'], r['final_all_std'])} | {f(r['forgetting'], r['forgetting_std'])} | "
            f"{f(r['bwt'], r['bwt_std'])} |"
        )
    return "\n".join(lines)
