"""Saving and loading policies and training state as data files.

A checkpoint is ``torch.save`` of tensors, numbers, strings, lists and dicts only, loaded
with ``weights_only=True`` (:mod:`imanip.files`): a file holding any other Python object is
refused, so a planted pickle never runs. Writes are atomic (a unique temporary file renamed
over the target). A policy file gets a JSON sidecar (``policy.pt`` -> ``policy.json``): its
configuration, growth log, skills, scene bounds, library versions and the file's SHA-256, so
it can be inspected without torch and a corrupted copy is refused on load.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from ..files import DataFileError, load_tensors, save_described
# Policies are made in one place; checkpoints only store and read their plain state.
from ..models.factory import build_policy, check_weights, policy_state  # noqa: F401 (re-exported)
from ..doctor import package_version, PACKAGES


def _versions() -> dict:
    return {name: package_version(name) for name in PACKAGES}


def save_policy(policy, path, **extra) -> Path:
    """``path`` (weights and what rebuilds the model) and its readable JSON sidecar;
    ``extra`` (skills, bounds, ...) goes into both and must be plain data."""
    state = policy_state(policy)
    if "config" not in state:
        raise ValueError(f"save_policy: {type(policy).__name__} wraps trained policies for evaluation; save each "
                         "policy it holds on its own (an ensemble is rebuilt from its members' files)")
    return save_described(dict(policy=state, **extra), path, dict(kind="imanip.policy", config=state["config"], growth_log=state["growth_log"],
                             parameters=sum(v.numel() for v in state["state_dict"].values()),
                             versions=_versions(), **{k: v for k, v in extra.items() if not torch.is_tensor(v)}))


def load_policy(path: str | os.PathLike):
    """Returns (the policy module, the checkpoint dict)."""
    path = Path(path)
    ckpt = load_tensors(path, "policy checkpoint")
    if not isinstance(ckpt, dict) or "policy" not in ckpt:
        raise DataFileError(f"{path}: not a policy checkpoint (no 'policy' entry)")
    module = build_policy(ckpt["policy"], str(path))  # names a bad weight itself
    _check_finite(ckpt, str(path))
    return module, ckpt


def _check_finite(obj, source: str, where: str = "") -> None:
    """A NaN or infinity in any tensor of a policy file (weights, scene bounds, ...) is
    damage, found at load rather than as NaN poses in the first episode."""
    if torch.is_tensor(obj):
        if obj.is_floating_point() and not bool(torch.isfinite(obj).all()):
            raise DataFileError(f"{source}: {where or '/'} holds NaN or infinite values (a corrupted checkpoint)")
    elif isinstance(obj, dict):
        for key, value in obj.items():
            _check_finite(value, source, f"{where}/{key}")
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            _check_finite(value, source, f"{where}[{i}]")
