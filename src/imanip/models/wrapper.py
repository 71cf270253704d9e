"""Modules around trained policies (ensembles, decoding rules) that save and load themselves.

A wrapper reads and writes what the policy module does and holds one or more of them. It
owns its plain-data state: :func:`~imanip.models.factory.policy_state` stores
``{state_key: wrapper.state(policy_state)}`` and :func:`~imanip.models.factory.build_policy`
hands that value back to the class registered under ``state_key``. Subclasses register by
being defined; the evaluation package holds the ones the project ships, found by
:data:`SHIPPED` when a file names one before its module was imported (a rollout worker).
"""

from __future__ import annotations

import importlib
from typing import Callable, ClassVar, Optional

from tensordict.nn import TensorDictModuleBase

#: the modules whose wrappers a saved state may name before anything imported them
SHIPPED = ("imanip.evaluation.ensemble", "imanip.evaluation.guidance")


class PolicyWrapper(TensorDictModuleBase):
    """Evaluation-time module around trained policies, its state its own."""

    #: the key its state is stored under (unique among wrappers)
    state_key: ClassVar[str] = ""
    _kinds: ClassVar[dict[str, type]] = {}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        key = cls.__dict__.get("state_key")
        if key:
            other = PolicyWrapper._kinds.get(key)
            if other is not None and other.__qualname__ != cls.__qualname__:
                raise TypeError(f"PolicyWrapper: {cls.__qualname__} and {other.__qualname__} both claim "
                                f"state key {key!r}")
            PolicyWrapper._kinds[key] = cls

    def state(self, member_state: Callable) -> object:
        """Plain data rebuilding this wrapper; ``member_state`` turns a wrapped module into its own."""
        raise NotImplementedError(f"{type(self).__name__} does not say how to save itself")

    @classmethod
    def from_state(cls, state, build: Callable, source: str):
        """The wrapper ``state`` describes; ``build(member_state, source)`` rebuilds a wrapped module;
        bad input raises :class:`~imanip.files.DataFileError` naming ``source``."""
        raise NotImplementedError(f"{cls.__name__} does not say how to load itself")

    @staticmethod
    def kind_in(state: dict) -> Optional[type]:
        """The wrapper class a saved state names, or None for a plain policy state."""
        if not isinstance(state, dict) or {"config", "growth_log", "state_dict"} <= set(state):
            return None
        if not any(key in PolicyWrapper._kinds for key in state):
            for module in SHIPPED:  # a fresh process (a rollout worker) has not imported them yet
                importlib.import_module(module)
        return next((PolicyWrapper._kinds[key] for key in state if key in PolicyWrapper._kinds), None)
