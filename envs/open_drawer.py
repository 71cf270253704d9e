"""Open drawer: a three-drawer cabinet built from boxes and prismatic joints.

Variation (placement, 3): which drawer — top, middle or bottom. The cabinet stands to
the robot's left with its drawers facing -y, its position and yaw jittered per episode.
Success: the named drawer is pulled out by at least 15 cm.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from imanip.envs.skill import SkillEnv, Waypoint
from imanip.envs.geometry import axis_angle_quat, quat_multiply

from .cabinet import PLACEMENTS, build_cabinet, handle_world_pose

OPEN_DISTANCE = 0.15


@register_env("imanip/OpenDrawer-v1", max_episode_steps=2000)
class OpenDrawerEnv(SkillEnv):
    skill_name = "open_drawer"
    variation_type = "placement"
    instruction_templates = ("open the {placement} drawer",)
    horizon = "short"

    @classmethod
    def variations(cls):
        return [{"placement": p} for p in PLACEMENTS]

    def build_scene(self):
        self.cabinet = build_cabinet(self.scene, name="cabinet")

    def initialize(self, params, rng):
        # Beside the robot's reach, forward enough for the front camera to see the drawer
        # faces at a slant; turning it further towards the camera puts the handles out of reach.
        x = rng.uniform(0.0, 0.08)
        y = rng.uniform(0.23, 0.27)
        self.cabinet_yaw = rng.uniform(-np.radians(15), np.radians(5))
        q = axis_angle_quat([0, 0, 1], self.cabinet_yaw)
        self.cabinet.set_pose(Pose.create_from_pq(torch.tensor([[x, y, 0.0]]), torch.from_numpy(np.asarray([q], dtype=np.float32))))
        self.cabinet.set_qpos(torch.zeros((1, len(PLACEMENTS))))
        self.cabinet.set_qvel(torch.zeros((1, len(PLACEMENTS))))
        self.target = PLACEMENTS.index(params["placement"])

    def drawer_opening(self) -> torch.Tensor:
        return self.cabinet.get_qpos()[:, self.target]

    def evaluate(self):
        opening = self.drawer_opening()
        return dict(success=opening >= OPEN_DISTANCE, opening=opening)

    def expert(self):
        p, pull_dir = handle_world_pose(self.cabinet, self.target)
        # Approach along the drawer's pull axis, reversed: the tool's z axis points into the
        # handle, fingers closing horizontally across the vertical bar.
        yaw = np.arctan2(-pull_dir[1], -pull_dir[0])
        q = quat_multiply(axis_angle_quat([0, 0, 1], yaw), axis_angle_quat([0, 1, 0], np.pi / 2))
        yield Waypoint(p + pull_dir * 0.10, q, True)
        yield Waypoint(p, q, True)
        yield Waypoint(p, q, False)
        yield Waypoint(p + pull_dir * (OPEN_DISTANCE + 0.02), q, False)
