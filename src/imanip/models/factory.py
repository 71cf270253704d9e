"""The one place policies are made: fresh, from a file, from a saved state, or grown from a
growth log.

``make_policy`` sizes the model for the observation layout (:mod:`imanip.observation`) and
fits its proprio standardisation to a sample of ``low_dim`` vectors, or reads a policy file
(``make_policy(path=...)``, :func:`load_policy`); ``policy_state`` and ``build_policy`` turn a
policy into plain data and back (writing the files is :mod:`imanip.training.checkpoint`'s
concern).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Optional

import torch

from ..files import DataFileError, load_tensors
from ..observation import LOW_DIM
from .config import PolicyConfig
from .policy import VoxelPolicy, VoxelPolicyModule
from .wrapper import PolicyWrapper

SIZES = {"cpu": PolicyConfig.cpu, "paper": PolicyConfig.paper}

#: Config fields added after checkpoints were first written, with the value that rebuilds
#: the model such a checkpoint holds (its field is absent, so its default must not apply).
ADDED_CONFIG_FIELDS = {"offset_head": False, "conv_norm": None, "proprio_to_heads": False, "head_norm": False,
                       "local_features": False, "language_film": False}


def proprio_sample(datasets) -> torch.Tensor:
    """Every ``("obs", "low_dim")`` of these datasets (:class:`~imanip.data.dataset.KeyframeDataset`
    or anything with its ``data``), (N, proprio_dim), for the policy's proprio standardisation."""
    rows = [torch.as_tensor(d.data.get(("obs", "low_dim"))[:]).float() for d in datasets]
    rows = [r for r in rows if r.numel()]
    if not rows:
        raise ValueError("proprio_sample: the datasets hold no samples")
    return torch.cat(rows)


def make_policy(config: str = "cpu", bounds=None, seed: int = 0, proprio: Optional[torch.Tensor] = None,
                low_dim: int = LOW_DIM, datasets=None, path: Optional[str | os.PathLike] = None,
                **overrides) -> VoxelPolicyModule:
    """A fresh policy of size ``config`` (``cpu`` or ``paper``) for scene ``bounds``, its
    weights drawn from ``seed``; its proprio standardisation is fitted to ``proprio``
    (N, low_dim) or to every sample of ``datasets``. With ``path``, the policy that file
    holds instead (as :func:`load_policy`; it carries its own size, bounds and statistics,
    so none of the other arguments may be given). The one way a policy is made
    (:func:`build_policy` rebuilds a saved state)."""
    if path is not None:
        given = [name for name, value in (("bounds", bounds), ("proprio", proprio), ("datasets", datasets))
                 if value is not None]
        given += [name for name, value, default in (("config", config, "cpu"), ("seed", seed, 0),
                                                    ("low_dim", low_dim, LOW_DIM)) if value != default]
        given += sorted(overrides)
        if given:
            raise ValueError(f"make_policy: {path} holds its own policy; do not also give {given}")
        return load_policy(path)[0]
    if config not in SIZES:
        raise ValueError(f"policy config must be one of {sorted(SIZES)}, got {config!r}")
    if proprio is not None and datasets:
        raise ValueError("make_policy: give proprio or datasets, not both")
    if datasets:
        proprio = proprio_sample(datasets)
    overrides = dict(dict(proprio_dim=low_dim), **overrides)
    if bounds is not None:
        overrides["scene_bounds"] = tuple(bounds)
    torch.manual_seed(seed)
    policy = VoxelPolicy(SIZES[config](**overrides))
    if proprio is not None:
        policy.fit_proprio_stats(proprio)
    return VoxelPolicyModule(policy)


def policy_state(policy) -> dict:
    """What it takes to rebuild a (possibly grown) policy elsewhere: config, growth log,
    weights; for a :class:`~imanip.models.wrapper.PolicyWrapper` (an ensemble, guidance),
    ``{state_key: its own state}``."""
    if isinstance(policy, PolicyWrapper):
        return {policy.state_key: policy.state(policy_state)}
    inner = getattr(policy, "policy", policy)
    return dict(
        config=dataclasses.asdict(inner.config),
        growth_log=list(inner.growth_log),
        state_dict={k: v.detach().cpu() for k, v in inner.state_dict().items()},
    )


def grown_policy(config: dict, growth_log: list, source: str = "policy") -> VoxelPolicy:
    """The architecture ``config`` describes, grown as ``growth_log`` records (weights untrained)."""
    fields = {f.name for f in dataclasses.fields(PolicyConfig)}
    unknown = sorted(set(config) - fields)
    if unknown:
        raise DataFileError(f"{source}: policy config has fields this version does not know: {unknown}")
    cfg = dict(ADDED_CONFIG_FIELDS, **config)
    for key in ("scene_bounds", "unet_channels"):
        if key in cfg:
            cfg[key] = tuple(cfg[key])
    try:
        policy = VoxelPolicy(PolicyConfig(**cfg))
        policy.replay_growth(growth_log)
    except (TypeError, ValueError, KeyError) as exc:
        raise DataFileError(f"{source}: cannot rebuild the policy it describes ({exc})") from None
    return policy


def build_policy(state: dict, source: str = "checkpoint"):
    """The policy ``state`` (from :func:`policy_state`) describes, a
    :class:`~imanip.models.policy.VoxelPolicyModule` or the
    :class:`~imanip.models.wrapper.PolicyWrapper` it names; ``source`` names the file in errors."""
    wrapper = PolicyWrapper.kind_in(state)
    if wrapper is not None:
        return wrapper.from_state(state[wrapper.state_key], build_policy, source)
    if not isinstance(state, dict) or any(k not in state for k in ("config", "growth_log", "state_dict")):
        got = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise DataFileError(f"{source}: not a policy state (needs config, growth_log, state_dict; got {got})")
    policy = grown_policy(state["config"], state["growth_log"], source)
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
    """A policy file -> (the policy module, the checkpoint dict). A file that is no policy
    checkpoint, holds a bad weight or a NaN anywhere is refused naming the file."""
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
