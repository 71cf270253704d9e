"""Mirror augmentation: the scene reflected left-to-right, with the words that say so.

A keyframe demo reflected through the vertical plane ``y = centre`` of the bounds (the
plane through the robot's base and the front camera in the suite's scenes) is a demo of
another layout: the same skill with its objects on the other side. The reflection moves
the points, the target position and the end-effector position inside ``low_dim``; the
target orientation becomes ``M R M`` (``M`` the reflection), the proper rotation of a
gripper that looks like the reflected one, since a parallel gripper is symmetric under
the reflection of its own finger axis. A parallel gripper is also the same gripper turned
half a turn about its approach axis, and an expert keeps to one of the two (its grasp
yaws in one half-circle): of ``M R M`` and its half-turned twin the reflection keeps the
one nearer the original orientation, so a reflected demo speaks the expert's convention
(without it, the reflected meat_off_grill grasps sat 150 degrees from every real one, in
bins no demo uses). Words that name a side swap (``"left"`` and
``"right"`` by default), so "turn the left tap" reflected reads "turn the right tap".

Unlike the SE(3) augmentation's shifts, a reflection keeps where things lie relative to
the robot (the tap named "left" stays at +y after the words swap), which is what the
instruction routes of the ``cpu`` policy read (docs/results.md, "Even a small shift
blocks grounding"). It doubles the layouts a few demos show.

Each sample is reflected with probability ``probability``; the others are left as given.
"""

from __future__ import annotations

import re
from typing import Optional, Sequence

import torch
from tensordict import NonTensorStack, TensorDictBase
from tensordict.utils import NestedKey

from ..data.batches import instruction_list
from ..models.rotation import DEFAULT_RESOLUTION, normalize_quaternion, quaternion_multiply, quaternion_to_bins
from ..models.voxelizer import BoundsLike, as_bounds, point_to_voxel_index
from .base import GeneratorState
from .pose import low_dim_with_position, position_slice, target_pose

DEFAULT_SWAPS = (("left", "right"),)


def mirror_quaternion(q: torch.Tensor) -> torch.Tensor:
    """wxyz (..., 4) of ``R`` -> wxyz of ``M R M``, ``M`` the reflection ``y -> -y``."""
    return q * q.new_tensor([1.0, -1.0, 1.0, -1.0])


def nearer_twin(q: torch.Tensor, reference: torch.Tensor, axis=(0.0, 0.0, 1.0)) -> torch.Tensor:
    """Of ``q`` and ``q`` turned half a turn about its own ``axis`` (wxyz, (..., 4)), the one
    nearer ``reference``: the same pose of a gripper symmetric under that half turn."""
    half_turn = q.new_tensor([0.0, *axis])
    half_turn = half_turn / half_turn.norm()
    twin = quaternion_multiply(q, half_turn.expand_as(q))
    closer = (twin * reference).sum(-1).abs() > (q * reference).sum(-1).abs()
    return torch.where(closer[..., None], twin, q)


def swap_words(text: str, swaps: Sequence[tuple[str, str]] = DEFAULT_SWAPS) -> str:
    """``text`` with each pair's words exchanged (whole words, case kept as written)."""
    table = {}
    for a, b in swaps:
        table[a.lower()], table[b.lower()] = b, a
    if not table:
        return text
    pattern = re.compile(r"\b(" + "|".join(re.escape(w) for w in table) + r")\b", re.IGNORECASE)
    return pattern.sub(lambda m: table[m.group(0).lower()], text)


class MirrorAugmentation(GeneratorState):
    """Callable on a policy batch (:func:`~imanip.data.batches.to_policy_batch`'s layout);
    returns a new TensorDict.

    Args:
        bounds: scene bounds; the mirror plane is ``y = (ymin + ymax) / 2``.
        voxel_size: V, to recompute ``trans_idx``.
        probability: the chance that a sample is reflected.
        swaps: word pairs exchanged in a reflected sample's instruction.
        symmetry_axis: the gripper's approach axis in its own frame (the Panda tool's z),
            about which a half turn leaves it the same; None: keep ``M R M`` as it is.
        low_dim_position: ``(start, stop)`` of the world-frame end-effector xyz inside
            ``low_dim`` (``ManiSkillEnv``'s layout), reflected with the scene; None: untouched.
        generator: a ``torch.Generator`` for reproducible draws.

    Reads ``("obs", "points")``, ``"instruction"`` and the target (``("action",
    "position")`` / ``"quaternion"``, else the centres of ``trans_idx`` / ``rot_idx``);
    writes them back with ``trans_idx`` and ``rot_idx`` recomputed.
    """

    state_key = "mirror"

    def __init__(self, bounds: BoundsLike, voxel_size: int, *, probability: float = 0.5,
                 swaps: Sequence[tuple[str, str]] = DEFAULT_SWAPS, symmetry_axis=(0.0, 0.0, 1.0),
                 low_dim_position: Optional[tuple] = None,
                 generator: Optional[torch.Generator] = None, resolution: float = DEFAULT_RESOLUTION,
                 points_key: NestedKey = ("obs", "points"), low_dim_key: NestedKey = ("obs", "low_dim")):
        if not 0.0 <= float(probability) <= 1.0:
            raise ValueError(f"MirrorAugmentation: probability must lie in [0, 1], got {probability!r}")
        self.bounds = as_bounds(bounds)
        self.voxel_size = int(voxel_size)
        self.probability = float(probability)
        self.swaps = tuple((str(a), str(b)) for a, b in swaps)
        self.symmetry_axis = None if symmetry_axis is None else tuple(float(x) for x in symmetry_axis)
        if self.symmetry_axis is not None and (len(self.symmetry_axis) != 3 or not any(self.symmetry_axis)):
            raise ValueError(f"MirrorAugmentation: symmetry_axis must be a non-zero 3-vector, got {symmetry_axis!r}")
        self.low_dim_position = position_slice("MirrorAugmentation", low_dim_position)
        self.generator = generator
        self.resolution = resolution
        self.points_key, self.low_dim_key = points_key, low_dim_key
        self.plane_y = float((self.bounds[1] + self.bounds[4]) / 2)

    def _reflect_y(self, xyz: torch.Tensor, chosen: torch.Tensor) -> torch.Tensor:
        """(B, ..., 3) with the y of the chosen samples (B,) reflected."""
        out = xyz.clone()
        shape = (-1,) + (1,) * (xyz.dim() - 2)
        y = xyz[..., 1]
        out[..., 1] = torch.where(chosen.reshape(shape).to(xyz.device), 2 * self.plane_y - y, y)
        return out

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        keys = td.keys(include_nested=True)
        if self.points_key not in keys:
            raise ValueError(f"MirrorAugmentation: missing key {self.points_key!r}")
        points = td.get(self.points_key)
        if points.dim() < 2 or points.shape[-1] != 3:
            raise ValueError(f"MirrorAugmentation: {self.points_key!r} must be (B, ..., 3), got {tuple(points.shape)}")
        b = points.shape[0]
        chosen = torch.rand(b, generator=self.generator) < self.probability
        out = td.copy()
        if not bool(chosen.any()):
            return out
        out.set(self.points_key, self._reflect_y(points, chosen))
        if ("action", "trans_idx") in keys or ("action", "position") in keys:
            self._mirror_target(td, out, chosen)
        if self.low_dim_position is not None:
            low_dim = low_dim_with_position("MirrorAugmentation", td, self.low_dim_key, self.low_dim_position)
            start, stop = self.low_dim_position
            new_low_dim = low_dim.clone()
            new_low_dim[:, start:stop] = self._reflect_y(low_dim[:, start:stop], chosen)
            out.set(self.low_dim_key, new_low_dim)
        if "instruction" in keys:
            texts = instruction_list(td)
            flipped = [swap_words(t, self.swaps) if c else t for t, c in zip(texts, chosen.tolist())]
            out["instruction"] = NonTensorStack.from_list(flipped)
        return out

    def _mirror_target(self, td: TensorDictBase, out: TensorDictBase, chosen: torch.Tensor) -> None:
        keys = td.keys(include_nested=True)
        position, quaternion = target_pose("MirrorAugmentation", td, ("action",), self.bounds, self.voxel_size,
                                           self.resolution)
        new_position = self._reflect_y(position, chosen)
        q = normalize_quaternion(quaternion)
        reflected = normalize_quaternion(mirror_quaternion(q))
        if self.symmetry_axis is not None:
            reflected = nearer_twin(reflected, q, self.symmetry_axis)
        new_q = torch.where(chosen[:, None].to(q.device), reflected, q)
        out.set(("action", "position"), new_position)
        out.set(("action", "quaternion"), new_q)
        out.set(("action", "trans_idx"), point_to_voxel_index(new_position, self.bounds, self.voxel_size))
        # Samples left as given keep their bins exactly (not re-binned from the quaternion).
        if ("action", "rot_idx") in keys:
            old_bins = td.get(("action", "rot_idx"))
            out.set(("action", "rot_idx"), torch.where(chosen[:, None].to(old_bins.device),
                                                       quaternion_to_bins(new_q, self.resolution).to(old_bins.dtype),
                                                       old_bins))
        else:
            out.set(("action", "rot_idx"), quaternion_to_bins(new_q, self.resolution))
