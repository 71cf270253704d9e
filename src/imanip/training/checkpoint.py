"""Saving and loading policies and training state as data files.

A checkpoint is ``torch.save`` of tensors, numbers, strings, lists and dicts only, loaded
with ``weights_only=True`` (:mod:`imanip.files`): a file holding any other Python object is
refused, so a planted pickle never runs. Writes are atomic (a unique temporary file renamed
over the target). A policy file gets a JSON sidecar (``policy.pt`` -> ``policy.json``): its
configuration, growth log, skills, scene bounds, library versions and the file's SHA-256, so
it can be inspected without torch and a corrupted copy is refused on load.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import torch

from ..files import DataFileError, load_tensors, save_described


def policy_state(policy) -> dict:
    """What it takes to rebuild a (possibly grown) policy elsewhere."""
    inner = getattr(policy, "policy", policy)
    return dict(
        config=dataclasses.asdict(inner.config),
        growth_log=list(inner.growth_log),
        state_dict={k: v.detach().cpu() for k, v in inner.state_dict().items()},
    )


def _versions() -> dict:
    from ..doctor import PACKAGES, package_version

    return {name: package_version(name) for name in PACKAGES}


def save_policy(policy, path, **extra) -> Path:
    """``path`` (weights and what rebuilds the model) and its readable JSON sidecar;
    ``extra`` (skills, bounds, ...) goes into both and must be plain data."""
    state = policy_state(policy)
    return save_described(dict(policy=state, **extra), path, dict(kind="imanip.policy", config=state["config"], growth_log=state["growth_log"],
                             parameters=sum(v.numel() for v in state["state_dict"].values()),
                             versions=_versions(), **{k: v for k, v in extra.items() if not torch.is_tensor(v)}))


#: Config fields added after checkpoints were first written, with the value that rebuilds
#: the model such a checkpoint holds (its field is absent, so its default must not apply).
ADDED_CONFIG_FIELDS = {"offset_head": False, "conv_norm": None, "proprio_to_heads": False, "head_norm": False, "local_features": False}


def build_policy(state: dict, source: str = "checkpoint"):
    """The policy ``state`` (from :func:`policy_state`) describes; ``source`` names the file
    in errors."""
    from ..models.config import PolicyConfig
    from ..models.policy import VoxelPolicy, VoxelPolicyModule

    if not isinstance(state, dict) or any(k not in state for k in ("config", "growth_log", "state_dict")):
        got = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise DataFileError(f"{source}: not a policy state (needs config, growth_log, state_dict; got {got})")
    fields = {f.name for f in dataclasses.fields(PolicyConfig)}
    unknown = sorted(set(state["config"]) - fields)
    if unknown:
        raise DataFileError(f"{source}: policy config has fields this version does not know: {unknown}")
    cfg = dict(ADDED_CONFIG_FIELDS, **state["config"])
    for key in ("scene_bounds", "unet_channels"):
        if key in cfg:
            cfg[key] = tuple(cfg[key])
    try:
        policy = VoxelPolicy(PolicyConfig(**cfg))
        policy.replay_growth(state["growth_log"])
    except (TypeError, ValueError, KeyError) as exc:
        raise DataFileError(f"{source}: cannot rebuild the policy it describes ({exc})") from None
    weights = dict(state["state_dict"])
    # Checkpoints from before proprio standardisation fed low_dim raw: identity stats.
    for name, buf in policy.proprio_norm.named_buffers(prefix="proprio_norm"):
        weights.setdefault(name, buf.clone())
    check_weights(policy, weights, source)
    policy.load_state_dict(weights)
    return VoxelPolicyModule(policy)


def check_weights(policy, weights: dict, source: str = "checkpoint") -> None:
    """Names, shapes and finiteness of ``weights`` against ``policy``, as one clear error."""
    own = policy.state_dict()
    missing = sorted(set(own) - set(weights))
    unexpected = sorted(set(weights) - set(own))
    if missing or unexpected:
        raise DataFileError(f"{source}: weights do not fit the model its config builds "
                            f"(missing {missing[:4]}{' ...' if len(missing) > 4 else ''}, "
                            f"unexpected {unexpected[:4]}{' ...' if len(unexpected) > 4 else ''})")
    for name, value in weights.items():
        if not torch.is_tensor(value):
            raise DataFileError(f"{source}: weight {name} is a {type(value).__name__}, not a tensor")
        if tuple(value.shape) != tuple(own[name].shape):
            raise DataFileError(f"{source}: weight {name} has shape {list(value.shape)}, "
                                f"the model expects {list(own[name].shape)}")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise DataFileError(f"{source}: weight {name} holds NaN or infinite values (a corrupted checkpoint)")


def load_policy(path: str | os.PathLike):
    """Returns (VoxelPolicyModule, the checkpoint dict)."""
    path = Path(path)
    ckpt = load_tensors(path, "policy checkpoint")
    if not isinstance(ckpt, dict) or "policy" not in ckpt:
        raise DataFileError(f"{path}: not a policy checkpoint (no 'policy' entry)")
    return build_policy(ckpt["policy"], str(path)), ckpt
