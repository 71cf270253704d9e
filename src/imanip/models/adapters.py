"""Per-skill low-rank adapters: a new skill's own update of a frozen network, read by its rows only.

LoRA (Hu et al., 2022) as TAIL (Liu et al., ICLR 2024) uses it for task-incremental imitation:
every adapted layer ``W`` of the shared network gets, per new skill ``s``, a rank-``r`` update
``W + (alpha / r) * U_s D_s``. ``D_s`` has the layer's own kernel, stride and padding and maps
to ``r`` channels; ``U_s`` is a pointwise map from ``r`` back to the layer's outputs and starts
at exactly zero, so adding an adapter leaves every output bit-identical.

Acting (no gradient), a batch whose rows are all one skill's runs that skill's merged weight
``W + (alpha / r) U D`` instead (merged at every call), so an episode's forward pass costs about
what it costs without adapters.

Routing: a batch's rows each belong to one skill (the policy's instruction table, as for skill
heads). :class:`Adapted` computes the shared layer on the whole batch and adds a skill's update
on that skill's rows only (``torch.where``), so every other row is what the shared layer alone
gives, to the last bit, whatever the adapters learn, and an adapter's gradient comes from its
own rows alone. The rows are set around a forward pass through :class:`Routing`, which every
adapted layer of one policy shares.

What can be adapted: ``nn.Linear``, :class:`~imanip.models.conv.Conv3d` and
:class:`~imanip.models.conv.ConvTranspose3d` layers that see one row per sample. Layers that
see a batch of one broadcast over the samples (the PerceiverIO's input cross-attention reads
the shared latents and the prompts) are refused.
"""

from __future__ import annotations

import contextlib
import math
from typing import Dict, Iterator, Optional, Sequence

import torch
from torch import Tensor, nn

from .conv import Conv3d, ConvTranspose3d


class Routing:
    """The skill of every row of the batch in flight ("" for none), shared by a policy's
    adapted layers; outside :meth:`rows_of` no adapter is read."""

    def __init__(self):
        self._routes: Optional[list] = None
        self._masks: Dict[tuple, Tensor] = {}

    @contextlib.contextmanager
    def batch(self, routes: Sequence[str]) -> Iterator[None]:
        previous, masks = self._routes, self._masks
        self._routes, self._masks = list(routes), {}
        try:
            yield
        finally:
            self._routes, self._masks = previous, masks

    def covers(self, skill: str, batch: int) -> bool:
        """Whether every row of the batch in flight is ``skill``'s."""
        return self._routes is not None and len(self._routes) == batch and all(r == skill for r in self._routes)

    def rows(self, skill: str, batch: int, device) -> Optional[Tensor]:
        """(batch,) bool of the rows routed to ``skill``, or None when there are none."""
        if self._routes is None:
            return None
        if len(self._routes) != batch:
            raise ValueError(f"adapters: a layer saw {batch} rows in a batch of {len(self._routes)} samples; "
                             f"only layers that see one row per sample can be adapted")
        key = (skill, str(device))
        if key not in self._masks:
            mask = torch.tensor([r == skill for r in self._routes], dtype=torch.bool, device=device)
            self._masks[key] = mask
        mask = self._masks[key]
        return mask if bool(mask.any()) else None


class LowRank(nn.Module):
    """``(alpha / rank) * up(down(x))`` for one layer: ``down`` has the layer's shape with
    ``rank`` outputs, ``up`` maps ``rank`` back pointwise and starts at zero."""

    def __init__(self, layer: nn.Module, rank: int, alpha: float):
        super().__init__()
        if int(rank) != rank or rank < 1:
            raise ValueError(f"adapters: rank must be a positive int, got {rank!r}")
        rank = int(rank)
        if isinstance(layer, nn.Linear):
            self.down = nn.Linear(layer.in_features, rank, bias=False)
            self.up = nn.Linear(rank, layer.out_features, bias=False)
        elif isinstance(layer, nn.ConvTranspose3d):
            self.down = ConvTranspose3d(layer.in_channels, rank, layer.kernel_size, stride=layer.stride,
                                        padding=layer.padding, output_padding=layer.output_padding, bias=False)
            self.up = Conv3d(rank, layer.out_channels, 1, bias=False)
        elif isinstance(layer, nn.Conv3d):
            self.down = Conv3d(layer.in_channels, rank, layer.kernel_size, stride=layer.stride, padding=layer.padding,
                               bias=False)
            self.up = Conv3d(rank, layer.out_channels, 1, bias=False)
        else:
            raise ValueError(f"adapters: cannot adapt a {type(layer).__name__} (Linear, Conv3d, ConvTranspose3d)")
        # LoRA's initialisation: the down projection as a layer's default, the up one at zero
        nn.init.kaiming_uniform_(self.down.weight, a=math.sqrt(5))
        nn.init.zeros_(self.up.weight)
        self.scale = float(alpha) / rank
        ref = layer.weight
        self.to(device=ref.device, dtype=ref.dtype)
        if ref.dim() == 5 and ref.is_contiguous(memory_format=torch.channels_last_3d) and not ref.is_contiguous():
            self.to(memory_format=torch.channels_last_3d)

    def forward(self, x: Tensor, *args, **kwargs) -> Tensor:
        return self.up(self.down(x, *args, **kwargs)) * self.scale

    def delta_weight(self) -> Tensor:
        """The update as a weight of the adapted layer's shape: ``scale * up o down``."""
        up = self.up.weight.reshape(self.up.weight.shape[0], self.up.weight.shape[1])  # (out, rank)
        down = self.down.weight
        if isinstance(self.down, nn.Linear):
            delta = up @ down
        elif isinstance(self.down, nn.ConvTranspose3d):
            delta = torch.einsum("irxyz,or->ioxyz", down, up)  # (in, out, k, k, k)
        else:
            delta = torch.einsum("or,rixyz->oixyz", up, down)  # (out, in, k, k, k)
        return delta * self.scale


class Adapted(nn.Module):
    """A shared layer (``base``) and the low-rank updates of the skills that have one."""

    def __init__(self, base: nn.Module, routing: Routing):
        super().__init__()
        self.base = base
        self.adapters = nn.ModuleDict()
        # not a submodule: one routing object for the whole policy, no state of its own
        object.__setattr__(self, "routing", routing)

    def add(self, skill: str, rank: int, alpha: float) -> list:
        if skill in self.adapters:
            raise ValueError(f"adapters: {skill!r} already has an adapter here")
        self.adapters[skill] = LowRank(self.base, rank, alpha)
        return list(self.adapters[skill].parameters())

    def _merged_weight(self, skill: str) -> Tensor:
        """``W + delta`` of one skill, computed at every call: a cache keyed on tensor versions
        went stale under the fused optimiser's in-place updates, and the merge (a rank-r product
        and an add) costs little beside the layer it replaces."""
        return self.base.weight + self.adapters[skill].delta_weight().to(self.base.weight.dtype)

    def forward(self, x: Tensor, *args, **kwargs) -> Tensor:
        if not torch.is_grad_enabled() and len(self.adapters):
            # Acting (no gradient), a batch of one skill's rows runs its merged weight: one layer's
            # cost, as without adapters (rounding may differ from the unmerged sum in the last bits)
            only = [s for s in self.adapters if self.routing.covers(s, x.shape[0])]
            if only:
                weights = {"weight": self._merged_weight(only[0])}
                if getattr(self.base, "bias", None) is not None:
                    weights["bias"] = self.base.bias
                return torch.func.functional_call(self.base, weights, (x, *args), kwargs)
        out = self.base(x, *args, **kwargs)
        for skill, update in self.adapters.items():
            rows = self.routing.rows(skill, out.shape[0], out.device)
            if rows is not None:
                delta = update(x, *args, **kwargs).to(out.dtype)
                out = torch.where(rows.reshape(-1, *([1] * (out.dim() - 1))), out + delta, out)
        return out


ADAPTABLE = (nn.Linear, nn.Conv3d, nn.ConvTranspose3d)


def adaptable_layers(root: nn.Module, prefix: str, skip: Sequence[str] = ()) -> list:
    """``(parent, attribute, qualified name)`` of every adaptable layer under ``root`` (an
    :class:`Adapted` counts as its base), except those whose name starts with one of ``skip``."""
    found = []
    for name, module in root.named_modules():
        for child_name, child in module.named_children():
            full = f"{prefix}.{name}.{child_name}" if name else f"{prefix}.{child_name}"
            if any(full.startswith(s) for s in skip):
                continue
            if isinstance(child, Adapted):
                found.append((module, child_name, full))
            elif isinstance(child, ADAPTABLE) and not isinstance(module, (Adapted, LowRank)):
                found.append((module, child_name, full))
    return found


def adapter_parameter_count(rank: int, layer: nn.Module) -> int:
    """Parameters of one rank-``rank`` adapter of ``layer``."""
    return sum(p.numel() for p in LowRank(layer, rank, 1.0).parameters())
