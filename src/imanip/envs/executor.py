"""Drive the robot to a keyframe: plan a joint path with mplib, follow it, actuate the gripper.

A keyframe policy predicts *where* the end effector should be next; this module is the
"how". Planning uses mplib (the planner ManiSkill's own solutions use): a screw motion
(a straight line in SE(3)) when collisions may be ignored, RRT-Connect through
collision-free space otherwise, each falling back to the other. Every failure is an
explicit outcome (``status``), never a silent stall: an unreachable pose returns at once
with ``reached=False`` and the robot untouched.

The executor needs the arm in ``pd_joint_pos`` control, and renders nothing.

What no seed fixes: RRT-Connect's budget is wall-clock (mplib 0.1 exposes no other
termination), so a search that fails by its time limit, or succeeds only after a good part of
it, may end otherwise on a machine under other load. Everything else the planner does is a
function of the episode's seed (:mod:`imanip.envs.planning_seed`). The executor counts such
clock-decided searches per episode (:attr:`KeyframeExecutor.clock_decided`), and evaluation
reports them beside every outcome, so an episode that could differ on a rerun is named.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .geometry import normalize_quat, quat_angle_deg
from .geometry import to_numpy as _np

GRIPPER_OPEN = 1.0
GRIPPER_CLOSED = -1.0

#: a search that took at least this share of ``rrt_planning_time`` counts as decided by the
#: clock: at twice the load (another process on the core) it could have timed out
CLOCK_SHARE = 0.5


@dataclass
class MoveResult:
    """What happened when the executor tried to reach one keyframe."""

    reached: bool
    status: str  # "reached", "not_reached", "unreachable: ...", "plan_failed: ..."
    planner: Optional[str] = None
    position_error: float = float("nan")  # metres, tcp vs target after the move
    rotation_error_deg: float = float("nan")
    steps: int = 0  # physics control steps taken
    info: dict = field(default_factory=dict, repr=False)  # the task's last info dict


class KeyframeExecutor:
    """Moves a ManiSkill agent's end effector to target poses.

    Args:
        env: the *unwrapped* ManiSkill ``BaseEnv`` (one environment, ``pd_joint_pos``).
        planner: ``"auto"`` (screw, then RRT-Connect; RRT-Connect first when collisions
            matter), ``"screw"`` or ``"rrt"``.
        position_tolerance / rotation_tolerance_deg: what counts as reached.
        gripper_steps: control steps given to open or close the gripper.
        settle_steps: at most this many extra steps holding the final joint target, until
            the arm is at rest.
        velocity_scale: fraction of the joint velocity/acceleration limits used.
    """

    def __init__(
        self,
        env,
        planner: str = "auto",
        position_tolerance: float = 0.005,
        rotation_tolerance_deg: float = 5.0,
        gripper_steps: int = 10,
        settle_steps: int = 25,
        velocity_scale: float = 0.9,
        rrt_planning_time: float = 1.0,
        max_path_steps: int = 400,
    ):
        if planner not in ("auto", "screw", "rrt"):
            raise ValueError(f"KeyframeExecutor: planner must be 'auto', 'screw' or 'rrt', got {planner!r}")
        if getattr(env, "num_envs", 1) != 1:
            raise ValueError(
                f"KeyframeExecutor drives one environment; got num_envs={env.num_envs}. "
                "Use one executor per CPU environment."
            )
        if env.control_mode != "pd_joint_pos":
            raise ValueError(
                f"KeyframeExecutor needs control_mode='pd_joint_pos', the env uses {env.control_mode!r}"
            )
        self.env = env
        self.planner_kind = planner
        self.position_tolerance = position_tolerance
        self.rotation_tolerance_deg = rotation_tolerance_deg
        self.gripper_steps = gripper_steps
        self.settle_steps = settle_steps
        self.velocity_scale = velocity_scale
        self.rrt_planning_time = rrt_planning_time
        self.max_path_steps = max_path_steps
        self.gripper_command = GRIPPER_OPEN
        self.on_step: Optional[Callable[[dict], None]] = None
        self.last_action: Optional[np.ndarray] = None
        self._collision_points: Optional[np.ndarray] = None
        self._planner = None
        self._planner_for = None
        #: RRT-Connect searches of this episode, and those whose outcome the wall clock may
        #: have decided (a time-out, or a success after CLOCK_SHARE of the limit)
        self.rrt_searches = 0
        self.clock_decided = 0

    # -- planner ------------------------------------------------------------------
    @property
    def agent(self):
        return self.env.agent

    @property
    def robot(self):
        return self.env.agent.robot

    @property
    def n_arm(self) -> int:
        return len(self.planner.move_group_joint_indices)

    @property
    def planner(self):
        # The robot articulation is rebuilt on reconfiguration; rebuild the planner with it.
        if self._planner is None or self._planner_for is not self.robot:
            self._planner = self._make_planner()
            self._planner_for = self.robot
        return self._planner

    def _make_planner(self):
        import mplib

        agent = self.agent
        link_names = [link.get_name() for link in self.robot.get_links()]
        joint_names = [joint.get_name() for joint in self.robot.get_active_joints()]
        move_group = getattr(agent, "ee_link_name", None) or "panda_hand_tcp"
        planner = mplib.Planner(
            urdf=agent.urdf_path,
            srdf=agent.urdf_path.replace(".urdf", ".srdf"),
            user_link_names=link_names,
            user_joint_names=joint_names,
            move_group=move_group,
        )
        planner.joint_vel_limits = np.asarray(planner.joint_vel_limits) * self.velocity_scale
        planner.joint_acc_limits = np.asarray(planner.joint_acc_limits) * self.velocity_scale
        base = self.robot.pose
        planner.set_base_pose(np.concatenate([_np(base.p)[0], _np(base.q)[0]]))
        return planner

    def reset(self, gripper_open: bool = True) -> None:
        """Forget per-episode state (call after every env reset)."""
        self.gripper_command = GRIPPER_OPEN if gripper_open else GRIPPER_CLOSED
        self._collision_points = None
        self.rrt_searches = self.clock_decided = 0
        _ = self.planner  # rebuild now if the scene was reconfigured

    def set_collision_points(self, points: Optional[np.ndarray]) -> None:
        """World-frame points the planner avoids when collisions matter (None clears them)."""
        if points is not None:
            points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
            self.planner.update_point_cloud(points)
        self._collision_points = points

    # -- state --------------------------------------------------------------------
    def qpos(self) -> np.ndarray:
        return _np(self.robot.get_qpos())[0]

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        pose = self.agent.tcp.pose
        return _np(pose.p)[0].astype(np.float64), _np(pose.q)[0].astype(np.float64)

    def pose_error(self, position, quaternion) -> tuple[float, float]:
        p, q = self.tcp_pose()
        return float(np.linalg.norm(p - np.asarray(position))), quat_angle_deg(q, quaternion)

    # -- motion -------------------------------------------------------------------
    def inverse_kinematics(self, position, quaternion, seed: Optional[np.ndarray] = None) -> tuple[Optional[np.ndarray], str]:
        """A collision-free joint configuration reaching the world-frame pose, nearest to ``seed``."""
        goal = np.concatenate([np.asarray(position, dtype=np.float64), normalize_quat(quaternion)])
        seed = self.qpos() if seed is None else np.asarray(seed, dtype=np.float64)
        # mplib's IK works in the robot-base frame, unlike its planners' wrt_world goals.
        status, solutions = nearest_ik(self.planner, self.planner.transform_goal_to_wrt_base(goal), seed)
        if status != "Success" or not solutions:
            return None, status
        idx = self.planner.move_group_joint_indices
        best = min(solutions, key=lambda q: float(np.linalg.norm(q[idx] - seed[idx])))
        return np.asarray(best), status

    def plan(self, position, quaternion, ignore_collision: bool = True) -> tuple[Optional[dict], str]:
        """A joint path to the target, or (None, reason)."""
        goal = np.concatenate([np.asarray(position, dtype=np.float64), normalize_quat(quaternion)])
        qpos = self.qpos()
        avoid = (not ignore_collision) and self._collision_points is not None
        if self.planner_kind == "screw":
            order = ["screw"]
        elif self.planner_kind == "rrt":
            order = ["rrt"]
        else:
            order = ["rrt", "screw"] if avoid else ["screw", "rrt"]
        reasons = []
        for kind in order:
            try:
                if kind == "screw":
                    result = self.planner.plan_screw(
                        goal, qpos, time_step=self.env.control_timestep, use_point_cloud=avoid
                    )
                else:
                    t0 = time.perf_counter()
                    result = self.planner.plan_qpos_to_pose(
                        goal,
                        qpos,
                        time_step=self.env.control_timestep,
                        use_point_cloud=avoid,
                        planning_time=self.rrt_planning_time,
                        wrt_world=True,
                    )
                    seconds = time.perf_counter() - t0
                    self.rrt_searches += 1
                    if "Timeout" in str(result.get("status", "")) or seconds >= CLOCK_SHARE * self.rrt_planning_time:
                        self.clock_decided += 1
            except RuntimeError as exc:
                # mplib reports a planning failure (TOPP, a degenerate path) as a bare
                # RuntimeError; anything else is a bug and must not read as "unreachable"
                reasons.append(f"{kind}: {exc}")
                continue
            n = len(result.get("position", []))
            if result.get("status") == "Success" and 0 < n <= self.max_path_steps:
                result["planner"] = kind
                return result, "ok"
            if result.get("status") == "Success":
                # mplib's screw motion can "succeed" with an endless path that never arrives.
                reasons.append(f"{kind}: path of {n} steps exceeds max_path_steps={self.max_path_steps}")
            else:
                reasons.append(f"{kind}: {result.get('status')}")
        return None, "; ".join(reasons)

    def step(self, arm_qpos: np.ndarray) -> dict:
        action = np.concatenate([arm_qpos[: self.n_arm], [self.gripper_command]]).astype(np.float32)
        # Recorders (videos, trajectory files) read the joint command of the step just taken.
        self.last_action = action
        if self.on_step is None:
            # Only a move's last state is scored (move_to ends on env.evaluate()), so with no
            # hook reading each step, skip ManiSkill's per-step evaluate and observation: they
            # were a fifth of an evaluation episode. The task's control-step hooks still run.
            self.env._step_action(action)
            self.env._elapsed_steps += 1
            return {}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.on_step(info)
        return info

    def hold(self, arm_qpos: np.ndarray, steps: int, until_static: bool = False) -> tuple[int, dict]:
        info, n = {}, 0
        for n in range(1, steps + 1):
            info = self.step(arm_qpos)
            if until_static and float(np.abs(_np(self.robot.get_qvel())[0][: self.n_arm]).max()) < 0.02:
                break
        return n, info

    def set_gripper(self, open_: bool) -> tuple[int, dict]:
        command = GRIPPER_OPEN if open_ else GRIPPER_CLOSED
        if command == self.gripper_command:
            return 0, {}
        self.gripper_command = command
        return self.hold(self.qpos(), self.gripper_steps)

    def move_to(self, position, quaternion, gripper_open: Optional[bool] = None, ignore_collision: bool = True) -> MoveResult:
        """Reach the pose, then (if given) set the gripper: PerAct's order for a keyframe."""
        position = np.asarray(position, dtype=np.float64).reshape(3)
        quaternion = normalize_quat(np.asarray(quaternion, dtype=np.float64).reshape(4))
        goal_q, ik_status = self.inverse_kinematics(position, quaternion)
        if goal_q is None:
            pe, re = self.pose_error(position, quaternion)
            return MoveResult(False, "unreachable: " + ik_status, None, pe, re, 0, {})
        steps, info, planner = 0, {}, None
        pe, re = self.pose_error(position, quaternion)
        if pe > self.position_tolerance / 2 or re > self.rotation_tolerance_deg / 2:
            path, reason = self.plan(position, quaternion, ignore_collision)
            if path is None:
                return MoveResult(False, "plan_failed: " + reason, None, pe, re, 0, {})
            planner = path["planner"]
            for q in path["position"]:
                info = self.step(q)
                steps += 1
            # Planned paths stop a few millimetres short of the goal (screw motion ends inside
            # mplib's tolerance); finish on the exact IK solution nearest to where the path ended.
            end = path["position"][-1]
            final_q, _ = self.inverse_kinematics(position, quaternion, seed=_pad(end, self.qpos()))
            final_q = end if final_q is None else final_q[self.planner.move_group_joint_indices]
            n, hold_info = self.hold(final_q, self.settle_steps, until_static=True)
            steps += n
            info = hold_info or info
        if gripper_open is not None:
            n, grip_info = self.set_gripper(bool(gripper_open))
            steps += n
            info = grip_info or info
        pe, re = self.pose_error(position, quaternion)
        reached = pe <= self.position_tolerance and re <= self.rotation_tolerance_deg
        if not info:
            info = self.env.evaluate()
        return MoveResult(reached, "reached" if reached else "not_reached", planner, pe, re, steps, info)


def _pad(arm_q: np.ndarray, full_q: np.ndarray) -> np.ndarray:
    q = np.array(full_q, dtype=np.float64)
    q[: len(arm_q)] = arm_q
    return q


#: joint-space distance (rad) under which mplib's IK counts two solutions as one
IK_UNIQUE = 0.1


def nearest_ik(planner, goal_pose: np.ndarray, seed: np.ndarray, restarts: int = 20, threshold: float = 1e-3):
    """mplib 0.1's ``Planner.IK`` (its status, its solutions in its order, the same draws of
    its random restarts) for a caller that keeps the solution nearest to ``seed``, with one
    shortcut: when the solution from the seed itself lies within half of mplib's uniqueness
    distance of the seed, no restart can replace it (a nearer one would lie within that
    distance of it, and mplib drops it as a duplicate), so the restarts' solves are skipped,
    only their random draws are made (the process's random stream ends where mplib's call
    leaves it), and that one solution is returned. That is the case of the executor's
    correction at the end of every path, a few millimetres from the goal, and of any goal
    that close to the arm's pose."""

    model, world = planner.pinocchio_model, planner.planning_world
    index = planner.link_name_2_idx[planner.move_group]
    idx = planner.move_group_joint_indices
    start = np.array(seed, dtype=np.float64)
    planner.robot.set_qpos(start, True)
    results, min_dis = [], 1e9
    for attempt in range(restarts):
        q = model.compute_IK_CLIK(index, goal_pose, start, [])[0]
        valid = planner.wrap_joint_limit(q)
        world.set_qpos_all(q[idx])
        if len(world.collide_full()) != 0:
            valid = False
        if valid:
            model.compute_forward_kinematics(q)
            pose = model.get_link_pose(index)
            dis = planner.distance_6D(goal_pose[:3], goal_pose[3:], pose[:3], pose[3:])
            min_dis = min(min_dis, dis)
            if dis < threshold and all(np.linalg.norm(r[idx] - q[idx]) >= IK_UNIQUE for r in results):
                results.append(q)
        start = model.get_random_configuration()
        if attempt == 0 and results and np.linalg.norm(results[0][idx] - np.asarray(seed)[idx]) < IK_UNIQUE / 2:
            for _ in range(restarts - 1):
                model.get_random_configuration()
            break
    if results:
        return "Success", results
    if min_dis != 1e9:
        return f"IK Failed! Distance {min_dis:f} is greater than threshold {threshold:f}.", results
    return "IK Failed! Cannot find valid solution.", results
