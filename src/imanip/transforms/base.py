"""The batch-transform contract: what the stage applies to every policy batch before the loss.

A transform takes a policy batch (:func:`~imanip.data.batches.to_policy_batch`'s layout) and
returns a new one; it owns its random stream, saved with the trainer's checkpoint under
``state_key`` so that a resumed stage draws what an uninterrupted one would.
"""

from __future__ import annotations

from typing import Optional, Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase


@runtime_checkable
class BatchTransform(Protocol):
    """Called on each batch in the order the stage lists them."""

    #: the name its state is kept under in a trainer checkpoint (unique within a stage)
    state_key: str

    def __call__(self, td: TensorDictBase) -> TensorDictBase: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...


class GeneratorState:
    """``state_dict`` / ``load_state_dict`` of a transform whose randomness is ``self.generator``
    (a transform without one draws from torch's global stream, which the trainer saves)."""

    generator: Optional[torch.Generator]

    def state_dict(self) -> dict:
        return {} if self.generator is None else {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        if self.generator is not None and "generator" in state:
            self.generator.set_state(state["generator"])
