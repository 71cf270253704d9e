"""The dense trajectory of one demonstration, one row per control step.

Recorded without rendering: joint positions and velocities, the commanded gripper state,
the tool pose, the collision flag of the move in progress, and the simulator state, from
which any frame can be re-rendered later (so only the frames that are stored get images).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class DenseTrajectory:
    qpos: list = field(default_factory=list)
    qvel: list = field(default_factory=list)
    gripper_open: list = field(default_factory=list)
    tcp_position: list = field(default_factory=list)
    tcp_quaternion: list = field(default_factory=list)
    ignore_collision: list = field(default_factory=list)
    sim_state: list = field(default_factory=list)
    #: frame index at which each expert waypoint's move ended
    waypoint_ends: list = field(default_factory=list)
    #: what the expert commanded at each waypoint: (position, quaternion wxyz, gripper_open, ignore_collision)
    waypoint_targets: list = field(default_factory=list)
    #: keep actions, per-step success and state dicts (for ManiSkill's .h5 format)
    dense: bool = False
    actions: list = field(default_factory=list)
    success: list = field(default_factory=list)
    state_dicts: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.qpos)

    def record(self, env, gripper_open: bool, ignore_collision: bool) -> None:
        """Append the current state of a (one-environment) ManiSkill env."""
        robot = env.agent.robot
        tcp = env.agent.tcp.pose
        self.qpos.append(robot.get_qpos()[0].cpu().numpy().copy())
        self.qvel.append(robot.get_qvel()[0].cpu().numpy().copy())
        self.gripper_open.append(bool(gripper_open))
        self.tcp_position.append(tcp.p[0].cpu().numpy().astype(np.float64))
        self.tcp_quaternion.append(tcp.q[0].cpu().numpy().astype(np.float64))
        self.ignore_collision.append(bool(ignore_collision))
        self.sim_state.append(env.get_state()[0].cpu().clone())
        if self.dense:
            self.state_dicts.append(_first_env(env.get_state_dict()))

    def record_step(self, action, success: bool) -> None:
        """The command that led to the state recorded last, and the task's success after it."""
        if self.dense:
            self.actions.append(np.asarray(action, dtype=np.float32).reshape(-1).copy())
            self.success.append(bool(success))

    def arrays(self) -> dict[str, np.ndarray]:
        return dict(
            qpos=np.stack(self.qpos),
            qvel=np.stack(self.qvel),
            gripper_open=np.asarray(self.gripper_open),
            tcp_position=np.stack(self.tcp_position),
            tcp_quaternion=np.stack(self.tcp_quaternion),
            ignore_collision=np.asarray(self.ignore_collision),
        )


def _first_env(state):
    """A (batched) ManiSkill state dict as numpy arrays of the first environment."""
    if isinstance(state, dict):
        return {k: _first_env(v) for k, v in state.items()}
    return state[0].cpu().numpy().copy()
