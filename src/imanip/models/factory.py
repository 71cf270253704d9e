"""The one place policies are made: fresh, from a saved state, or grown from a growth log.

``make_policy`` sizes the model for the observation layout (:mod:`imanip.observation`) and
fits its proprio standardisation to a sample of ``low_dim`` vectors; ``policy_state`` and
``build_policy`` turn a policy into plain data and back (the files around them are
:mod:`imanip.training.checkpoint`'s concern).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import torch

from ..files import DataFileError
from ..observation import LOW_DIM
from .config import PolicyConfig
from .policy import VoxelPolicy, VoxelPolicyModule

SIZES = {"cpu": PolicyConfig.cpu, "paper": PolicyConfig.paper}

#: Config fields added after checkpoints were first written, with the value that rebuilds
#: the model such a checkpoint holds (its field is absent, so its default must not apply).
ADDED_CONFIG_FIELDS = {"offset_head": False, "conv_norm": None, "proprio_to_heads": False, "head_norm": False,
                       "local_features": False, "language_film": False}


def make_policy(config: str = "cpu", bounds=None, seed: int = 0, proprio: Optional[torch.Tensor] = None,
                low_dim: int = LOW_DIM, **overrides) -> VoxelPolicyModule:
    """A fresh policy of size ``config`` (``cpu`` or ``paper``) for scene ``bounds``, its
    weights drawn from ``seed``; ``proprio`` (N, low_dim) fits its proprio standardisation."""
    if config not in SIZES:
        raise ValueError(f"policy config must be one of {sorted(SIZES)}, got {config!r}")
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
    weights; for a :class:`~imanip.models.ensemble.PolicyEnsemble`, ``{"ensemble": [...]}``
    of its members' states; for an :class:`~imanip.models.guidance.InstructionGuidance`,
    ``{"guided": {...}}`` with the wrapped module's state and the guidance's settings."""
    from .ensemble import PolicyEnsemble
    from .guidance import InstructionGuidance

    if isinstance(policy, PolicyEnsemble):
        return dict(ensemble=[policy_state(m) for m in policy.members])
    if isinstance(policy, InstructionGuidance):
        return dict(guided=dict(module=policy_state(policy.module),
                                instructions={k: list(v) for k, v in policy.instructions.items()},
                                weight=policy.weight, plausibility=policy.plausibility))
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
    :class:`~imanip.models.policy.VoxelPolicyModule` or one of the evaluation wrappers
    (ensemble, guidance); ``source`` names the file in errors."""
    if isinstance(state, dict) and "guided" in state:
        from .guidance import InstructionGuidance

        guided = state["guided"]
        if not isinstance(guided, dict) or any(k not in guided for k in ("module", "instructions", "weight",
                                                                         "plausibility")):
            raise DataFileError(f"{source}: a guided policy state needs module, instructions, weight, plausibility")
        if not isinstance(guided["instructions"], dict) or not all(
                isinstance(v, (list, tuple)) for v in guided["instructions"].values()):
            raise DataFileError(f"{source}: a guided policy state's instructions must map each skill to a list")
        inner = build_policy(guided["module"], source)
        try:
            return InstructionGuidance(inner, guided["instructions"], guided["weight"], guided["plausibility"])
        except ValueError as exc:
            raise DataFileError(f"{source}: {exc}") from None
    if isinstance(state, dict) and "ensemble" in state:
        from .ensemble import PolicyEnsemble

        states = state["ensemble"]
        if not isinstance(states, list) or len(states) < 2:
            raise DataFileError(f"{source}: an ensemble state needs a list of at least two policy states")
        members = [build_policy(m, f"{source} (member {i})") for i, m in enumerate(states)]
        try:
            return PolicyEnsemble(members)
        except ValueError as exc:
            raise DataFileError(f"{source}: {exc}") from None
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
