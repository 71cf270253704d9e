"""A TorchRL environment over one ManiSkill3 task.

TorchRL ships no ManiSkill wrapper, and ``GymWrapper`` trips over ManiSkill's leading
``num_envs`` dimension, so this is a small ``EnvBase`` of our own. It hides that
dimension (one CPU environment per instance), converts ManiSkill's tensors and info
dict into a TensorDict, and renders the front camera only when an observation with
images is due.

Two action modes:

* ``"keyframe"`` (the policy's): an action is the next keyframe, a 9-vector
  ``[x, y, z, qw, qx, qy, qz, gripper_open, ignore_collision]`` in the world frame;
  the :class:`~imanip.envs.executor.KeyframeExecutor` plans and drives the arm there,
  then the camera renders. An episode ends on success, after ``max_keyframes``
  actions, or (by default) when a keyframe cannot be reached.
* ``"control"``: one action is one ManiSkill control step in ``control_mode``.

Observation keys: ``rgb`` (uint8 3xHxW), ``depth`` (float32 1xHxW, metres; 0 where
nothing was hit), ``intrinsics`` (3x3, OpenCV), ``extrinsics`` (4x4 world-from-camera,
OpenCV axes), optionally ``points`` (HxWx3 world frame), ``low_dim`` (gripper open,
two finger joints, end-effector xyz, timestep in [-1, 1]), ``state`` (in state mode),
``instruction``, ``skill``, ``variation``, ``success``, ``reached``.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from ..observation import LOW_DIM, low_dim_vector, timestep_feature
from .camera import CameraSpec, depth_to_points
from .executor import GRIPPER_CLOSED, GRIPPER_OPEN, KeyframeExecutor
from .geometry import to_numpy as _np
from .scene import SceneBounds
from .planning_seed import seed_planning
from ..doctor import ensure_simulator, runtime_dir
from ..registry import skills

KEYFRAME_ACTION_DIM = 9

# Instructions for ManiSkill's stock tasks; skills of our suite carry their own.
STOCK_INSTRUCTIONS = {
    "PickCube-v1": "pick up the cube and move it to the goal",
    "StackCube-v1": "stack the red cube on the green cube",
    "PushCube-v1": "push the cube to the goal",
    "PullCube-v1": "pull the cube to the goal",
    "LiftPegUpright-v1": "lift the peg upright",
}


def default_sim_backend() -> str:
    return "physx_cuda" if torch.cuda.is_available() else "physx_cpu"


def _first(x) -> np.ndarray:
    """ManiSkill batches everything with a leading num_envs (=1 here) dimension."""
    return _np(x)[0]


class ManiSkillEnv(EnvBase):
    """One ManiSkill3 task as a TorchRL environment (batch size ``()``).

    Args:
        task: a registered gymnasium/ManiSkill id, e.g. ``"PickCube-v1"``.
        obs_mode: ``"rgbd"`` (camera images) or ``"state"`` (no rendering at all).
        action_mode: ``"keyframe"`` or ``"control"`` (see the module docstring).
        control_mode: ManiSkill controller for ``"control"`` mode (keyframe mode always
            uses ``pd_joint_pos``, which the motion executor drives).
        camera: the front camera (applied to the task's cameras).
        bounds: the scene bounds, also the position range of keyframe actions.
        points: add the world-frame point cloud ``points`` to RGB-D observations.
        max_keyframes / max_steps: episode limits per action mode.
        terminate_on_failure: end the episode when a keyframe is unreachable
            (as RLBench does on an invalid action).
        sim_backend: ``"auto"`` picks the GPU physics backend where CUDA exists.
        task_kwargs: passed to ``gymnasium.make``.
        fresh_scene: rebuild the scene at every reset, so that an episode is a function of
            its seed alone, whatever the environment ran before (evaluation does).
    """

    batch_locked = True

    def __init__(
        self,
        task: str,
        *,
        obs_mode: str = "rgbd",
        action_mode: str = "keyframe",
        control_mode: Optional[str] = None,
        camera: CameraSpec = CameraSpec(),
        bounds: SceneBounds = SceneBounds(),
        points: bool = False,
        max_keyframes: int = 25,
        max_steps: int = 200,
        reward_mode: str = "sparse",
        terminate_on_failure: bool = True,
        sim_backend: str = "auto",
        executor_kwargs: Optional[dict] = None,
        task_kwargs: Optional[dict] = None,
        check_simulator: bool = True,
        device: str = "cpu",
        seed: Optional[int] = None,
        fresh_scene: bool = False,
    ):
        if obs_mode not in ("rgbd", "state"):
            raise ValueError(f"ManiSkillEnv: obs_mode must be 'rgbd' or 'state', got {obs_mode!r}")
        if action_mode not in ("keyframe", "control"):
            raise ValueError(f"ManiSkillEnv: action_mode must be 'keyframe' or 'control', got {action_mode!r}")
        if action_mode == "keyframe" and control_mode not in (None, "pd_joint_pos"):
            raise ValueError(
                f"ManiSkillEnv: keyframe actions are executed in pd_joint_pos; got control_mode={control_mode!r}"
            )
        if check_simulator:
            ensure_simulator()
        else:
            runtime_dir()
        super().__init__(device=device, batch_size=torch.Size([]))
        import gymnasium as gym

        import mani_skill.envs  # noqa: F401 - registers the stock tasks

        if "/" in task:  # a suite task id (ManiSkill's own have none): its package registers it
            try:
                skills()
            except ValueError:
                pass

        self.task = task
        self.obs_mode = obs_mode
        self.action_mode = action_mode
        self.camera = camera
        self.bounds = bounds
        self.with_points = points
        self.max_keyframes = int(max_keyframes)
        self.max_steps = int(max_steps)
        self.terminate_on_failure = terminate_on_failure
        self.sim_backend = default_sim_backend() if sim_backend == "auto" else sim_backend
        kwargs = dict(task_kwargs or {})
        kwargs.setdefault("sensor_configs", camera.maniskill_config())
        # Asking for the CUDA renderer on a machine without CUDA only earns a warning per env.
        kwargs.setdefault("render_backend", "gpu" if torch.cuda.is_available() else "cpu")
        try:
            self._gym = gym.make(
                task,
                obs_mode="state",
                control_mode=control_mode or "pd_joint_pos",
                sim_backend=self.sim_backend,
                reward_mode=reward_mode,
                render_mode=None,
                num_envs=1,
                **kwargs,
            )
        except gym.error.Error as exc:
            raise ValueError(f"ManiSkillEnv: cannot make task {task!r}: {exc}") from exc
        self.base = self._gym.unwrapped
        self.executor = KeyframeExecutor(self.base, **(executor_kwargs or {})) if action_mode == "keyframe" else None
        self._t = 0
        self._gripper = GRIPPER_OPEN
        self._seed_rng = np.random.default_rng(seed)
        #: rebuild the scene at every reset (ManiSkill's reconfiguration): nothing the physics
        #: or the renderer keeps crosses from one episode into the next, at ~0.3 s a reset
        self.fresh_scene = bool(fresh_scene)
        self._state_dim = None
        self._make_specs()

    # -- specs ----------------------------------------------------------------------
    def _camera_sensor(self):
        sensors = self.base.scene.sensors
        if self.camera.name in sensors:
            return sensors[self.camera.name]
        if not sensors:
            raise ValueError(f"ManiSkillEnv: task {self.task!r} has no camera to render")
        return next(iter(sensors.values()))

    def _make_specs(self):
        h, w = self.camera.height, self.camera.width
        obs = dict(
            low_dim=Unbounded(shape=(LOW_DIM,), dtype=torch.float32),
            instruction=NonTensor(shape=(), example_data="pick up the cube"),
            skill=NonTensor(shape=(), example_data=self.task),
            variation=Unbounded(shape=(), dtype=torch.int64),
            success=Categorical(2, shape=(1,), dtype=torch.bool),
            reached=Categorical(2, shape=(1,), dtype=torch.bool),
        )
        if self.obs_mode == "rgbd":
            obs.update(
                rgb=Bounded(0, 255, shape=(3, h, w), dtype=torch.uint8),
                depth=Unbounded(shape=(1, h, w), dtype=torch.float32),
                intrinsics=Unbounded(shape=(3, 3), dtype=torch.float32),
                extrinsics=Unbounded(shape=(4, 4), dtype=torch.float32),
            )
            if self.with_points:
                obs["points"] = Unbounded(shape=(h, w, 3), dtype=torch.float32)
        else:
            state, _ = self._gym.reset(seed=0)
            self._state_dim = int(_np(state).shape[-1])
            obs["state"] = Unbounded(shape=(self._state_dim,), dtype=torch.float32)
        self.observation_spec = Composite(**obs, shape=())
        if self.action_mode == "keyframe":
            low = np.concatenate([self.bounds.low, -np.ones(4), np.zeros(2)]).astype(np.float32)
            high = np.concatenate([self.bounds.high, np.ones(4), np.ones(2)]).astype(np.float32)
            self.action_spec = Bounded(torch.from_numpy(low), torch.from_numpy(high), shape=(KEYFRAME_ACTION_DIM,))
        else:
            space = self._gym.action_space
            self.action_spec = Bounded(
                torch.as_tensor(space.low, dtype=torch.float32).reshape(-1),
                torch.as_tensor(space.high, dtype=torch.float32).reshape(-1),
                shape=(int(np.prod(space.shape[-1:])),),
            )
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
            shape=(),
        )

    # -- observations ---------------------------------------------------------------
    def render_camera(self) -> dict[str, torch.Tensor]:
        """Render the front camera once: rgb, depth (m), intrinsics, world-from-camera."""
        base = self.base
        for obj in getattr(base, "_hidden_objects", []):
            obj.hide_visual()
        base.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        cam = self._camera_sensor()
        cam.capture()
        images = cam.get_obs(rgb=True, depth=True, position=False, segmentation=False)
        params = cam.get_params()
        rgb = torch.as_tensor(_first(images["rgb"])).permute(2, 0, 1).contiguous()
        # ManiSkill's depth texture is int16 millimetres.
        depth = torch.as_tensor(_first(images["depth"]).astype(np.float32) / 1000.0).permute(2, 0, 1)
        world2cam = np.eye(4, dtype=np.float32)
        world2cam[:3, :] = _first(params["extrinsic_cv"])
        cam2world = torch.as_tensor(np.linalg.inv(world2cam), dtype=torch.float32)
        out = dict(
            rgb=rgb,
            depth=depth.contiguous(),
            intrinsics=torch.as_tensor(_first(params["intrinsic_cv"]), dtype=torch.float32),
            extrinsics=cam2world,
        )
        if self.with_points:
            pts, _ = depth_to_points(out["depth"], out["intrinsics"], out["extrinsics"])
            out["points"] = pts
        return out

    def _low_dim(self) -> torch.Tensor:
        agent = self.base.agent
        qpos = _first(agent.robot.get_qpos())
        tcp = _first(agent.tcp.pose.p)
        horizon = self.max_keyframes if self.action_mode == "keyframe" else self.max_steps
        return low_dim_vector(self._gripper > 0, qpos[-2:], tcp, timestep_feature(self._t, horizon))

    def _meta(self) -> dict:
        base = self.base
        instruction = getattr(base, "instruction", None) or STOCK_INSTRUCTIONS.get(self.task, self.task)
        return dict(
            instruction=instruction,
            skill=getattr(base, "skill_name", None) or self.task,
            variation=torch.tensor(int(getattr(base, "variation", 0) or 0), dtype=torch.int64),
        )

    def _observe(self, info: dict, reached: bool, state=None) -> dict:
        out = dict(low_dim=self._low_dim(), **self._meta())
        out["success"] = torch.tensor([bool(_first(info["success"]))]) if "success" in info else torch.tensor([False])
        out["reached"] = torch.tensor([bool(reached)])
        if self.obs_mode == "rgbd":
            out.update(self.render_camera())
        else:
            if state is None:
                state = self.base.get_obs()
            out["state"] = torch.as_tensor(_first(state), dtype=torch.float32).reshape(self._state_dim)
        return out

    # -- EnvBase --------------------------------------------------------------------
    def _reset(self, tensordict: Optional[TensorDictBase] = None, **kwargs) -> TensorDictBase:
        seed, options = None, {}
        if tensordict is not None:
            if "seed" in tensordict.keys():
                seed = int(tensordict.get("seed").reshape(-1)[0])
            if "variation" in tensordict.keys():
                options["variation"] = int(tensordict.get("variation").reshape(-1)[0])
        if seed is None:
            seed = int(self._seed_rng.integers(0, 2**31 - 1))
        if self.fresh_scene:
            options["reconfigure"] = True
        state, info = self._gym.reset(seed=seed, options=options)
        # The planner's streams are process-wide: without this, a plan depends on the
        # episodes this process ran before (and so on the number of workers).
        seed_planning(seed)
        self._t = 0
        self._gripper = GRIPPER_OPEN
        if self.executor is not None:
            self.executor.reset(gripper_open=True)
        if "success" not in info:
            info = self.base.evaluate()
        out = self._observe(info, reached=True, state=state)
        out.update(
            done=torch.tensor([False]), terminated=torch.tensor([False]), truncated=torch.tensor([False])
        )
        return TensorDict(out, batch_size=())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape[-1:] != self.action_spec.shape:
            raise ValueError(
                f"ManiSkillEnv.step: 'action' must have shape {tuple(self.action_spec.shape)}, got {tuple(action.shape)}"
            )
        action = _np(action).astype(np.float64).reshape(-1)
        if not np.isfinite(action).all():
            # NaN reaching the motion planner aborts the process (SIGABRT), not the episode.
            raise ValueError(f"ManiSkillEnv.step: 'action' holds NaN or infinite values: {action.tolist()}")
        state = None
        if self.action_mode == "keyframe":
            result = self.executor.move_to(
                action[:3], _safe_quat(action[3:7]), gripper_open=action[7] > 0.5, ignore_collision=action[8] > 0.5
            )
            self._gripper = self.executor.gripper_command
            info = result.info or self.base.evaluate()
            reached = result.reached
            failed = result.status.startswith(("unreachable", "plan_failed"))
            limit = self.max_keyframes
        else:
            state, _, _, _, info = self.base.step(action.astype(np.float32))
            if action.shape[0] > 0:
                self._gripper = GRIPPER_OPEN if action[-1] > 0 else GRIPPER_CLOSED
            reached, failed = True, False
            limit = self.max_steps
        self._t += 1
        out = self._observe(info, reached=reached, state=state)
        success = bool(out["success"].item())
        terminated = success or (failed and self.terminate_on_failure)
        truncated = (not terminated) and self._t >= limit
        out.update(
            reward=torch.tensor([1.0 if success else 0.0]),
            done=torch.tensor([terminated or truncated]),
            terminated=torch.tensor([terminated]),
            truncated=torch.tensor([truncated]),
        )
        return TensorDict(out, batch_size=())

    def reachable(self, action) -> bool:
        """Whether a (9,) keyframe action's pose has a collision-free IK solution from here:
        the check the motion executor makes before moving (keyframe mode only). The
        scene is not touched; a pose that passes can still fail to be planned."""
        if self.action_mode != "keyframe":
            raise ValueError("ManiSkillEnv.reachable: only keyframe actions have a pose to reach")
        action = _np(action).astype(np.float64).reshape(-1)
        if action.shape != tuple(self.action_spec.shape) or not np.isfinite(action).all():
            raise ValueError(f"ManiSkillEnv.reachable: expected a finite action of shape "
                             f"{tuple(self.action_spec.shape)}, got {action.tolist()}")
        goal_q, _ = self.executor.inverse_kinematics(action[:3], _safe_quat(action[3:7]))
        return goal_q is not None

    def _set_seed(self, seed: Optional[int]):
        self._seed_rng = np.random.default_rng(seed)
        return seed

    def close(self, *, raise_if_closed: bool = True):
        gym_env = getattr(self, "_gym", None)
        if gym_env is not None:
            gym_env.close()
            self._gym = None
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:
            super().close()


def _safe_quat(q: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(q)
    # A random or untrained action may carry a zero quaternion: read it as "no rotation".
    return np.array([1.0, 0.0, 0.0, 0.0]) if n < 1e-6 else q / n
