"""Saving and loading policies and training state as data files.

A checkpoint is ``torch.save`` of tensors, numbers, strings, lists and dicts only, loaded
with ``weights_only=True`` (:mod:`imanip.files`): a file holding any other Python object is
refused, so a planted pickle never runs. Writes are atomic (a unique temporary file renamed
over the target). A policy file gets a JSON sidecar (``policy.pt`` -> ``policy.json``): its
configuration, growth log, skills, scene bounds, library versions and the file's SHA-256, so
it can be inspected without torch and a corrupted copy is refused on load.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..files import save_described
# Policies are made (and read from their files) in one place; checkpoints store their plain state.
from ..models.factory import build_policy, check_weights, load_policy, policy_state  # noqa: F401 (re-exported)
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


