"""What a run was started with, so that resuming it under other settings is refused.

A run resumed with another step count, skill order or episode count would finish as a mix
of two experiments and report it as one. The learner stores these settings beside its
checkpoint and compares them on resume, naming every key that differs.
"""

from __future__ import annotations

import json
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Mapping, Optional

#: keys that change how a run reports or checkpoints itself, not what it computes
IGNORED = frozenset({"train.progress", "train.log_every", "train.checkpoint_every"})


def _flat(value, prefix: str, out: dict) -> dict:
    if isinstance(value, Mapping):
        for key in sorted(value):
            _flat(value[key], f"{prefix}.{key}" if prefix else str(key), out)
    else:
        # JSON's view (tuples become lists), so a stored value compares equal to a fresh one
        out[prefix] = json.loads(json.dumps(value, default=str))
    return out


def run_settings(skills, config, extra: Optional[Mapping] = None) -> dict:
    """The settings of a run, flattened to dotted keys: the skill order, the learner's
    configuration (a dataclass) and ``extra`` (what the caller adds: demos, episodes...)."""
    doc = dict(skills=list(skills), **(asdict(config) if is_dataclass(config) else dict(config)))
    if extra:
        doc["experiment"] = dict(extra)
    flat = _flat(doc, "", {})
    for key in [k for k in flat if k.rsplit(".", 1)[-1] == "base_policy"]:
        flat[key] = _file_identity(flat[key])
    return {k: v for k, v in flat.items() if k not in IGNORED}


def _file_identity(value):
    # A piece of a study may resume on another machine, from another checkout folder: the
    # base policy is the same if its bytes are.
    if isinstance(value, str) and value and Path(value).is_file():
        from ..files import sha256

        return f"sha256:{sha256(value)}"
    return value


def settings_diff(started: Mapping, now: Mapping) -> list[str]:
    """``key: started -> now`` for every key whose value differs (or exists on one side only)."""
    missing = object()
    rows = []
    for key in sorted(set(started) | set(now)):
        a, b = started.get(key, missing), now.get(key, missing)
        if a != b:
            show = lambda v: "(unset)" if v is missing else json.dumps(v)  # noqa: E731
            rows.append(f"{key}: {show(a)} -> {show(b)}")
    return rows
