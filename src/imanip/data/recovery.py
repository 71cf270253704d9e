"""Recovery samples: states a few centimetres off the demonstrated path, labelled by the expert.

A keyframe policy that misses a keyframe by a few centimetres stands in a state no demo
shows, and tends to send the arm back to the same wrong pose (the rollouts' "stuck"). DART
(Laskey et al., 2017) injects noise while the expert demonstrates and keeps the expert's
labels, so the data covers the states that errors lead to. For a keyframe policy the
analogue is cheap: from the observation a keyframe was commanded in, move the tool to a
pose 3.5-7 cm (``min_offset .. max_offset``) away from that keyframe (the kind of miss a policy makes),
render the camera there and label the state with the keyframe the expert meant. The arm
then learns "you are off: go where you should have gone".

Each recovery sample carries the timestep of a rollout that has just executed that keyframe
(one more keyframe passed), the gripper as it was before the move (a miss is corrected
before the gripper acts), ``is_keyframe_obs`` False (it is not a state the demo stands in)
and ``recovery`` True. A detour that moves anything in the scene (a pushed jar, a drawer
nudged open) is dropped: the expert's label was computed for the undisturbed scene. What
the gripper holds may move with it (a carried lid keeps its place in the tool's frame).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Optional

import numpy as np
import torch

#: the dataset column that marks recovery samples (False on every demo sample)
RECOVERY_KEY = "recovery"
#: how far short of ``min_offset`` a detour may end (the executor's position tolerance)
SHORT_TOLERANCE = 0.005


@dataclass(frozen=True)
class RecoveryConfig:
    """How recovery samples are drawn around each keyframe of a demo.

    Args:
        per_keyframe: detours attempted per keyframe (each a fresh random offset).
        min_offset / max_offset: metres between the detour's goal and the keyframe (the
            held-out position error of the ``cpu`` policy is 3-4 cm). A detour that ends
            more than the executor's 5 mm tolerance short of ``min_offset`` is dropped, so
            every sample stands beyond a ``arrival_radius`` of 3 cm and beyond a voxel of
            the ``cpu`` grid (2 cm): its label is a move, never "stay".
        max_scene_motion: metres (or radians / joint units for articulated objects) any
            object may move during a detour before the sample is dropped.
        seed: the offsets' random stream (one per demo, derived from the demo's seed).
    """

    per_keyframe: int = 1
    min_offset: float = 0.035
    max_offset: float = 0.07
    max_scene_motion: float = 0.005
    seed: int = 0

    def __post_init__(self):
        if int(self.per_keyframe) != self.per_keyframe or self.per_keyframe < 1:
            raise ValueError(f"RecoveryConfig: per_keyframe must be a positive integer, got {self.per_keyframe!r}")
        if not 0.0 < self.min_offset <= self.max_offset:
            raise ValueError(f"RecoveryConfig: need 0 < min_offset <= max_offset, got "
                             f"{self.min_offset!r} and {self.max_offset!r}")
        if not self.max_scene_motion > 0.0:
            raise ValueError(f"RecoveryConfig: max_scene_motion must be > 0, got {self.max_scene_motion!r}")

    def as_meta(self) -> dict:
        return asdict(self)


def recovery_config(per_keyframe: int) -> Optional[RecoveryConfig]:
    """The default configuration with ``per_keyframe`` detours per keyframe; None for 0 (the
    form a command-line count or an experiment key takes)."""
    return RecoveryConfig(per_keyframe=int(per_keyframe)) if per_keyframe else None


def random_offset(rng: np.random.Generator, min_offset: float, max_offset: float) -> np.ndarray:
    """A 3-vector in a uniformly random direction, its length uniform in [min, max]."""
    direction = rng.normal(size=3)
    direction /= max(float(np.linalg.norm(direction)), 1e-9)
    return direction * rng.uniform(min_offset, max_offset)


def scene_layout(base, executor) -> dict:
    """Where everything but the robot is: each actor's position in the world and in the
    tool's frame, and each other articulation's root position and joint positions."""
    from ..envs.geometry import quat_to_matrix

    state = base.get_state_dict()
    tool_p, tool_q = executor.tcp_pose()
    to_tool = quat_to_matrix(tool_q).T
    robot_name = executor.robot.name
    actors = np.stack([_first(state["actors"][n])[:3] for n in sorted(state.get("actors", {}))]) \
        if state.get("actors") else np.zeros((0, 3))
    joints = []
    for name in sorted(state.get("articulations", {})):
        if name == robot_name:
            continue
        value = _first(state["articulations"][name])
        dof = (len(value) - 13) // 2
        joints += [value[:3], value[13:13 + dof]]
    return dict(world=actors, in_tool=(actors - tool_p) @ to_tool.T,
                joints=np.concatenate(joints) if joints else np.zeros(0))


def disturbance(before: dict, after: dict) -> float:
    """How far the detour moved the scene: the largest displacement of an actor, where an
    actor that kept its place in the tool's frame (held, carried along) counts as unmoved,
    and of any joint of another articulation (a drawer, a tap)."""
    moved = 0.0
    if len(before["world"]):
        world = np.linalg.norm(after["world"] - before["world"], axis=1)
        held = np.linalg.norm(after["in_tool"] - before["in_tool"], axis=1)
        moved = float(np.minimum(world, held).max())
    if len(before["joints"]):
        moved = max(moved, float(np.abs(after["joints"] - before["joints"]).max()))
    return moved


def _first(value) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    value = np.asarray(value, dtype=np.float64)
    return value[0] if value.ndim > 1 else value


@dataclass
class Detour:
    """One recovery state: the simulator state to render, the keyframe index it is labelled
    with, the demo frame it was commanded from, and how it went."""

    keyframe: int
    start_frame: int
    sim_state: Optional[torch.Tensor]
    tcp_position: Optional[np.ndarray]
    qpos: Optional[np.ndarray]
    gripper_open: bool
    status: str  # "ok", "unreachable", "moved scene", "not reached"


def detours(env, traj, keyframes: list[int], targets: list, config: RecoveryConfig,
            rng: np.random.Generator) -> list[Detour]:
    """Try ``config.per_keyframe`` detours towards every keyframe of a demo.

    ``traj`` is the demo's :class:`~imanip.data.trajectory.DenseTrajectory`, ``keyframes``
    its keyframe frames and ``targets`` their (position, quaternion, gripper_open, ignore)
    labels. The simulator is left in an arbitrary state: restore one before using it.
    """
    from ..envs.executor import GRIPPER_CLOSED, GRIPPER_OPEN

    base, executor = env.base, env.executor
    arrays = traj.arrays()
    out = []
    start = 0
    for j, frame_end in enumerate(keyframes):
        position, quaternion = np.asarray(targets[j][0], dtype=np.float64), np.asarray(targets[j][1], dtype=np.float64)
        gripper_open = bool(arrays["gripper_open"][start])
        for _ in range(config.per_keyframe):
            base.set_state(traj.sim_state[start][None])
            executor.gripper_command = GRIPPER_OPEN if gripper_open else GRIPPER_CLOSED
            before = scene_layout(base, executor)
            goal = position + random_offset(rng, config.min_offset, config.max_offset)
            result = executor.move_to(goal, quaternion, None, ignore_collision=True)
            if result.status.startswith(("unreachable", "plan_failed")):
                out.append(Detour(j, start, None, None, None, gripper_open, "unreachable"))
                continue
            moved = disturbance(before, scene_layout(base, executor))
            tcp, _ = executor.tcp_pose()
            if moved > config.max_scene_motion:
                out.append(Detour(j, start, None, None, None, gripper_open, "moved scene"))
            elif np.linalg.norm(tcp - position) < config.min_offset - SHORT_TOLERANCE:
                # Blocked on the way (the table, an object): too close to the target to be a miss.
                out.append(Detour(j, start, None, None, None, gripper_open, "not reached"))
            else:
                out.append(Detour(j, start, base.get_state()[0].cpu().clone(), tcp.copy(), executor.qpos().copy(),
                                  gripper_open, "ok"))
        start = frame_end
    return out
