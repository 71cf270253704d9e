"""Saving and loading policies and training state, atomically.

A checkpoint is written to a temporary file beside its target and renamed over it, so
a crash leaves either the previous checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path
from typing import Any

import torch


def atomic_save(obj: Any, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def policy_state(policy) -> dict:
    """What it takes to rebuild a (possibly grown) policy elsewhere."""
    inner = getattr(policy, "policy", policy)
    return dict(
        config=dataclasses.asdict(inner.config),
        growth_log=list(inner.growth_log),
        state_dict={k: v.detach().cpu() for k, v in inner.state_dict().items()},
    )


def save_policy(policy, path, **extra) -> Path:
    return atomic_save(dict(policy=policy_state(policy), **extra), path)


#: Config fields added after checkpoints were first written, with the value that rebuilds
#: the model such a checkpoint holds (its field is absent, so its default must not apply).
ADDED_CONFIG_FIELDS = {"offset_head": False, "conv_norm": None, "proprio_to_heads": False, "head_norm": False, "local_features": False}


def build_policy(state: dict):
    from ..models.config import PolicyConfig
    from ..models.policy import VoxelPolicy, VoxelPolicyModule

    cfg = dict(ADDED_CONFIG_FIELDS, **state["config"])
    for key in ("scene_bounds", "unet_channels"):
        if key in cfg:
            cfg[key] = tuple(cfg[key])
    policy = VoxelPolicy(PolicyConfig(**cfg))
    policy.replay_growth(state["growth_log"])
    weights = dict(state["state_dict"])
    # Checkpoints from before proprio standardisation fed low_dim raw: identity stats.
    for name, buf in policy.proprio_norm.named_buffers(prefix="proprio_norm"):
        weights.setdefault(name, buf.clone())
    policy.load_state_dict(weights)
    return VoxelPolicyModule(policy)


def load_policy(path: str | os.PathLike):
    """Returns (VoxelPolicyModule, the checkpoint dict)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    if "policy" not in ckpt:
        raise ValueError(f"{path}: not a policy checkpoint (no 'policy' entry)")
    return build_policy(ckpt["policy"]), ckpt
