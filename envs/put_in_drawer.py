"""Put in drawer: open the named drawer of the three-drawer cabinet and put a block in it.

Scene: the cabinet of open_drawer (boxes and prismatic joints, drawers facing -y)
beside the robot, and the item, a 4 cm cube, on the table in front of the cabinet.
RLBench's put_item_in_drawer keeps the item on the cabinet's top; here the cabinet
top (33.5 cm) is too high for a top-down grasp with room above it, so the item lies
on the table.

Variations (placement, 3): which drawer — bottom, middle or top.

Randomisation per episode: the cabinet's position (x in [-0.02, 0.05], y in
[0.28, 0.31]) and yaw (-15 to +5 degrees, as in open_drawer); open_drawer's position
range is moved nearer to the robot, which here must reach past the open drawer, and
further along y, so that the hand's start pose clears the handles. The item's
position (on the table at x in [-0.08, 0.1], y in [-0.3, -0.2], within the arm's
reach: clear of the drawers' sweep and of the forearm reaching past an open drawer)
and yaw.

Success: the item lies inside the named drawer: its centre within the drawer's walls
(in the drawer's own frame, so wherever the drawer has slid to) and between its
floor and the top of its walls, and the gripper does not hold it.
"""

from __future__ import annotations

import numpy as np
import torch

from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from imanip.envs.geometry import axis_angle_quat, quat_multiply
from imanip.envs.skill import SkillEnv, Waypoint, grasp_quat

from .cabinet import (
    CAVITY_X,
    CAVITY_Y,
    FLOOR_TOP,
    MAX_OPEN,
    PLACEMENTS,
    WALL_TOP,
    build_cabinet,
    drawer_to_world,
    handle_world_pose,
    to_drawer_frame,
)
from .toy_blocks import build_block, place, sample_apart, wrap_quarter, yaw_of

HALF = 0.02
ITEM_RGBA = (0.1, 0.35, 0.9, 1.0)
ITEM_X = (-0.08, 0.1)
ITEM_Y = (-0.3, -0.2)

PULL = MAX_OPEN - 0.005  # how far the expert opens the drawer: all but the last bit
# Where the item goes, in the opened drawer's frame: towards the drawer's front, so the
# hand stays clear of the closed drawer's handle above.
DROP_Y = -0.035
RELEASE_GAP = 0.008
CARRY_CLEARANCE = 0.04  # the carried item's bottom above the drawer's walls


@register_env("imanip/PutInDrawer-v1", max_episode_steps=2000)
class PutInDrawerEnv(SkillEnv):
    skill_name = "put_in_drawer"
    variation_type = "placement"
    instruction_templates = ("put the item in the {placement} drawer",)
    horizon = "long"

    @classmethod
    def variations(cls):
        return [{"placement": p} for p in PLACEMENTS]

    def build_scene(self):
        self.cabinet = build_cabinet(self.scene, name="cabinet")
        self.item = build_block(self.scene, "item", HALF, ITEM_RGBA)

    def initialize(self, params, rng):
        x = rng.uniform(-0.02, 0.05)
        y = rng.uniform(0.28, 0.31)
        self.cabinet_yaw = rng.uniform(-np.radians(15), np.radians(5))
        q = axis_angle_quat([0, 0, 1], self.cabinet_yaw)
        self.cabinet.set_pose(
            Pose.create_from_pq(
                torch.from_numpy(np.asarray([[x, y, 0.0]], dtype=np.float32)),
                torch.from_numpy(np.asarray([q], dtype=np.float32)),
            )
        )
        self.cabinet.set_qpos(torch.zeros((1, len(PLACEMENTS))))
        self.cabinet.set_qvel(torch.zeros((1, len(PLACEMENTS))))
        self.target = PLACEMENTS.index(params["placement"])
        xy = sample_apart(rng, 1, ITEM_X, ITEM_Y, 0.0)[0]
        place(self.item, xy[0], xy[1], HALF, rng.uniform(0, np.pi / 2))

    def item_in_drawer(self) -> np.ndarray:
        return to_drawer_frame(self.cabinet, self.target, self.pose_of(self.item)[0])

    def evaluate(self):
        local = self.item_in_drawer()
        inside = (
            abs(local[0]) <= CAVITY_X
            and abs(local[1]) <= CAVITY_Y
            and FLOOR_TOP <= local[2] <= WALL_TOP + HALF
        )
        held = bool(self.agent.is_grasping(self.item)[0])
        return dict(
            success=self.success_tensor(inside and not held),
            opening=self.cabinet.get_qpos()[:, self.target],
        )

    def expert(self):
        # Open the drawer as open_drawer's expert does, with a horizontal grasp of the handle
        # bar, but rolled half a turn about the approach axis: the fingers then close along
        # the direction they keep when the hand later turns to point down at the item, so
        # that turn is a quarter turn about the fingers' axis that sweeps nothing.
        p, pull_dir = handle_world_pose(self.cabinet, self.target)
        yaw = np.arctan2(-pull_dir[1], -pull_dir[0])
        q = quat_multiply(axis_angle_quat([0, 0, 1], yaw), axis_angle_quat([0, 1, 0], np.pi / 2))
        q = quat_multiply(q, axis_angle_quat([0, 0, 1], np.pi))
        yield Waypoint(p + pull_dir * 0.10, q, True)
        yield Waypoint(p, q, True)
        yield Waypoint(p, q, False)
        pulled = p + pull_dir * PULL
        yield Waypoint(pulled, q, False)
        yield Waypoint(pulled, q, True)
        # Far enough back for the open fingers to clear the bar; further back, the rolled
        # horizontal hand runs out of joint range for cabinets far from the robot.
        back = pulled + pull_dir * 0.04
        yield Waypoint(back, q, True)

        # Pick the item from above, the fingers closing along the cabinet's width: the
        # hand's wide side then stays parallel to the open drawer's front, and the
        # carried item needs little turning to enter the drawer square.
        place_yaw = self.cabinet_yaw + np.pi / 2
        item_p, item_q = self.pose_of(self.item)
        grasp_yaw = wrap_quarter(yaw_of(item_q), prefer=place_yaw)
        qg = grasp_quat(grasp_yaw)
        # Turn to point down while backing off a little more: the turn is about the
        # fingers' axis, so the hand only swings up and away from the drawer, and ends
        # clear of the handle bar for the way down to the item.
        yield Waypoint(back + pull_dir * 0.05, qg, True)
        drawer_top = drawer_to_world(self.cabinet, self.target, [0.0, 0.0, WALL_TOP])[2]
        carry_z = drawer_top + CARRY_CLEARANCE + HALF
        yield Waypoint(np.array([item_p[0], item_p[1], HALF + 0.08]), qg, True)
        yield Waypoint(np.array([item_p[0], item_p[1], HALF]), qg, False)
        yield Waypoint(np.array([item_p[0], item_p[1], carry_z]), qg, False)

        drop = drawer_to_world(self.cabinet, self.target, [0.0, DROP_Y, FLOOR_TOP + HALF + RELEASE_GAP])
        qp = grasp_quat(place_yaw)
        yield Waypoint(np.array([drop[0], drop[1], carry_z]), qp, False)
        yield Waypoint(drop, qp, True)


