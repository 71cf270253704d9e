"""The run's TorchRL logger, by name (csv, tensorboard, wandb or none)."""

from __future__ import annotations

from pathlib import Path


def make_logger(kind: str, out: Path, name: str):
    if kind in ("", "none"):
        return None
    from torchrl.record.loggers import get_logger

    if kind not in ("csv", "tensorboard", "wandb"):
        raise ValueError(f"logger must be csv, tensorboard, wandb or none, got {kind!r}")
    try:
        return get_logger(kind, logger_name=str(out / "logs"), experiment_name=name)
    except ImportError as exc:
        raise ValueError(f"logger {kind!r} is not installed ({exc}); pip install 'imanip[logging]'") from exc
