"""The generic skill: a ManiSkill3 task with variations, an instruction and a scripted expert.

A concrete skill (in the ``imanip_envs`` suite) subclasses :class:`SkillEnv` and fills in
five things: ``variations()`` (a list of parameter dicts, one per variation),
``instruction_templates``, ``build_scene()``, ``initialize(params, rng)`` and
``evaluate()``, plus ``expert()``, a generator of :class:`Waypoint` s that the motion
executor reaches one after another. The episode's variation comes from the reset
options (``options={"variation": i}``) or, when absent, from the seeded episode RNG, so
``reset(seed=s)`` alone fixes everything.

The generic layer knows no concrete skill: it only sees this interface.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Optional

import numpy as np
import sapien
import torch

from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils.scene_builder.table import TableSceneBuilder

from .camera import CameraSpec
from .geometry import quat_multiply

HORIZON_CLASSES = ("short", "medium", "long")
ROBOT_BASE = (-0.615, 0.0, 0.0)
# The Panda's tool frame with its approach (z) axis pointing down at the table.
GRIPPER_DOWN = np.array([0.0, 1.0, 0.0, 0.0])


def horizon_class(mean_keyframes: float) -> str:
    """Horizon classes by mean keyframes per demo: short < 5 <= medium <= 10 < long."""
    if mean_keyframes < 5:
        return "short"
    if mean_keyframes <= 10:
        return "medium"
    return "long"


@dataclass
class Waypoint:
    """One expert keyframe: a tool pose (world frame, quaternion wxyz) and gripper state."""

    position: np.ndarray
    quaternion: np.ndarray
    gripper_open: bool
    ignore_collision: bool = True

    def as_action(self) -> np.ndarray:
        return np.concatenate(
            [self.position, self.quaternion, [float(self.gripper_open), float(self.ignore_collision)]]
        ).astype(np.float32)


class SkillEnv(BaseEnv):
    """Base class of every skill of the suite (Panda on ManiSkill's table scene)."""

    SUPPORTED_ROBOTS = ["panda"]
    SUPPORTED_REWARD_MODES = ("sparse", "none")

    #: short, readable name used by suites, datasets and reports (e.g. "open_drawer")
    skill_name: str = ""
    #: RLBench's variation family: colour, placement, size, category, count, ...
    variation_type: str = ""
    #: ``str.format`` templates filled with a variation's parameters
    instruction_templates: tuple[str, ...] = ()
    #: the declared horizon class (the measured one comes from recorded demos)
    horizon: str = "short"
    #: the camera used by the policy
    camera = CameraSpec()

    def __init__(self, *args, robot_uids="panda", robot_init_qpos_noise=0.02, **kwargs):
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self.variation: int = 0
        self.params: dict = {}
        self.instruction: str = ""
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # -- what a skill provides ---------------------------------------------------------
    @classmethod
    def variations(cls) -> list[dict]:
        raise NotImplementedError

    @classmethod
    def num_variations(cls) -> int:
        return len(cls.variations())

    @classmethod
    def instruction_for(cls, variation: int) -> str:
        params = cls.variations()[variation]
        return cls.instruction_templates[0].format(**params)

    def build_scene(self) -> None:
        """Create the skill's actors and articulations (called once per reconfiguration)."""
        raise NotImplementedError

    def initialize(self, params: dict, rng: np.random.RandomState) -> None:
        """Place and colour objects for one episode of the given variation."""
        raise NotImplementedError

    def evaluate(self) -> dict:
        raise NotImplementedError

    def expert(self) -> Iterator[Waypoint]:
        """The scripted expert, one keyframe at a time (it may read the state between moves)."""
        raise NotImplementedError

    # -- ManiSkill hooks ---------------------------------------------------------------
    @property
    def _default_sensor_configs(self):
        cam = self.camera
        return [CameraConfig(cam.name, cam.pose(), cam.width, cam.height, cam.fov, cam.near, cam.far)]

    @property
    def _default_human_render_camera_configs(self):
        from mani_skill.utils import sapien_utils

        pose = sapien_utils.look_at(eye=[0.7, 0.5, 0.6], target=[-0.1, 0.0, 0.1])
        return CameraConfig("render_camera", pose, 512, 512, 1.0, 0.01, 100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE)))

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=self.robot_init_qpos_noise)
        self.table_scene.build()
        self.build_scene()

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        if self.num_envs != 1:
            raise ValueError(f"{type(self).__name__}: skills run one environment per process (num_envs=1)")
        rng = self._batched_episode_rng[0]
        count = self.num_variations()
        # Draw always, so that a seed gives the same layout whether or not the variation is
        # named: replaying a demo with its recorded seed and variation rebuilds its scene.
        drawn = int(rng.randint(count))
        variation = options.get("variation") if options else None
        variation = drawn if variation is None else int(variation)
        if not 0 <= variation < count:
            raise ValueError(
                f"{self.skill_name}: variation must be in [0, {count}), got {variation}"
            )
        self.variation = variation
        self.params = dict(self.variations()[variation])
        self.instruction = self.instruction_for(variation)
        with torch.device(self.device):
            self.table_scene.initialize(env_idx)
            self.initialize(self.params, rng)

    def compute_sparse_reward(self, obs, action, info):
        return info["success"].float()

    def _get_obs_extra(self, info: dict):
        return dict()

    # -- helpers for skills --------------------------------------------------------------
    @staticmethod
    def pose_of(entity) -> tuple[np.ndarray, np.ndarray]:
        p = entity.pose.p[0].detach().cpu().numpy().astype(np.float64)
        q = entity.pose.q[0].detach().cpu().numpy().astype(np.float64)
        return p, q

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.pose_of(self.agent.tcp)

    def success_tensor(self, value: bool | torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(value, device=self.device).reshape(1).bool()


def set_color(entity, rgba) -> None:
    """Recolour every visual shape of an actor or link in place (no scene rebuild)."""
    rgba = list(rgba) + [1.0] * (4 - len(rgba))
    objs = getattr(entity, "_objs", [entity])
    for obj in objs:
        # Actors hand out entities; articulation links hand out physx components whose
        # render body sits on their entity.
        holder = obj if hasattr(obj, "find_component_by_type") else obj.entity
        comp = holder.find_component_by_type(sapien.render.RenderBodyComponent)
        if comp is None:
            continue
        for shape in comp.render_shapes:
            for part in getattr(shape, "parts", [shape]):
                mat = part.material
                mat.set_base_color(rgba)


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def grasp_quat(yaw: float) -> np.ndarray:
    """The tool pointing down, turned by ``yaw`` about the world z axis."""

    return quat_multiply(yaw_quat(yaw), GRIPPER_DOWN)
