"""Sweep to dustpan: push a little heap of dirt into the named one of two dustpans.

Scene: five dirt particles (1.2 cm cubes) in a heap on the table, a T-shaped broom (a
handle with a 10 cm head, one rigid body) lying on the robot's right (-y), and two
dustpans of one colour, a short one (2-3 cm walls) and a tall one (6-10 cm walls and an
upright handle), side by side beyond the heap with their open fronts turned towards it.
A dustpan's floor is drawn flush with the table and has no collision, so dirt slides in
without catching on a step; its back and side walls stop it.

Variation (size, 2): which dustpan, "short" or "tall".

Randomisation per episode: the heap's centre (x in [-0.01, 0.03], |y| <= 0.02) and the
particles' spots within 3 cm of it, which side (+y or -y) each dustpan stands on, their
positions (x in [0.21, 0.23], |y| in [0.12, 0.14]) and headings (facing the heap, +-5
deg), the broom's position and yaw (+-5 deg).

Success (RLBench's sweep_to_dustpan_of_size): at least 4 of the 5 particles (80 %) lie
inside the named dustpan's walls, on its floor.

Expert: grasp the handle from above, lift the broom, turn it so its head faces the named
dustpan across the heap, lower it behind the heap and push straight into the pan. The
held broom's pose in the hand is measured after the lift.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from imanip.envs.skill import SkillEnv, Waypoint, grasp_quat

from .hand_tools import build_boxes_actor, flat_pose, place, sapien_pose, tcp_for_tool, to_local, unit, yaw_of

SIZES = ("short", "tall")
N_DIRT = 5
MIN_INSIDE = 4
DIRT_HALF = 0.006
HEAP_RADIUS = 0.03
DIRT_RGBA = (0.12, 0.09, 0.06, 1.0)
BROOM_RGBA = (0.55, 0.40, 0.20, 1.0)
BRISTLE_RGBA = (0.85, 0.75, 0.35, 1.0)
PAN_RGBA = (0.20, 0.40, 0.70, 1.0)
PAN_FLOOR_RGBA = (0.16, 0.30, 0.52, 1.0)

# The broom's frame: origin at the handle's centre, handle along x, head across it at +x.
HANDLE_HALF = (0.09, 0.01, 0.0125)
HEAD_CENTRE = (0.10, 0.0, 0.0025)  # the head is taller; both rest flat on the table
HEAD_HALF = (0.0125, 0.05, 0.015)
HEAD_FRONT_X = HEAD_CENTRE[0] + HEAD_HALF[0]
GRASP_X = -0.05
GRASP_Z = 0.016
CARRY_Z = 0.10
SWEEP_LIFT = 0.003  # the head's bottom above the table while sweeping
BEHIND_HEAP = 0.015  # gap between the heap's rim and the head when it comes down

# A dustpan's frame: origin on the table at its floor's centre, open towards local -x.
PAN_HALF_DEPTH = 0.055
PAN_HALF_WIDTH = 0.07
PAN_WALL = 0.008
PAN_WALLS = {"short": (0.03, 0.02, 0.0), "tall": (0.10, 0.06, 0.10)}  # back, sides, handle
INNER_X = (-PAN_HALF_DEPTH, PAN_HALF_DEPTH - PAN_WALL)
INNER_Y = PAN_HALF_WIDTH - PAN_WALL
SWEEP_INTO = 0.01  # the head's front stops this far past the pan's centre


def dustpan_boxes(size: str):
    back, side, handle = PAN_WALLS[size]
    bx = PAN_HALF_DEPTH - PAN_WALL / 2
    boxes = [
        ((0, 0, 0.0005), (PAN_HALF_DEPTH, PAN_HALF_WIDTH, 0.0005), PAN_FLOOR_RGBA),
        ((bx, 0, back / 2), (PAN_WALL / 2, PAN_HALF_WIDTH, back / 2), PAN_RGBA),
    ]
    for s in (-1, 1):
        boxes.append(
            ((-PAN_WALL / 2, s * (PAN_HALF_WIDTH - PAN_WALL / 2), side / 2), (PAN_HALF_DEPTH - PAN_WALL / 2, PAN_WALL / 2, side / 2), PAN_RGBA)
        )
    if handle > 0:
        boxes.append(((bx, 0, back + handle / 2), (0.007, 0.007, handle / 2), PAN_RGBA))
    return boxes


def build_broom(scene, name: str = "broom"):
    bristles = (HEAD_CENTRE[0], 0.0, HEAD_CENTRE[2] - HEAD_HALF[2] + 0.004)
    return build_boxes_actor(
        scene,
        name,
        [
            ((0, 0, 0), HANDLE_HALF, BROOM_RGBA),
            (HEAD_CENTRE, HEAD_HALF, BROOM_RGBA),
            # A light band along the head's foot, inside its collision box, to read as bristles.
            (bristles, (HEAD_HALF[0] + 0.0005, HEAD_HALF[1] + 0.0005, 0.004), BRISTLE_RGBA),
        ],
        density=400.0,
        visual_only=(2,),
    )


@register_env("imanip/SweepToDustpan-v1", max_episode_steps=2000)
class SweepToDustpanEnv(SkillEnv):
    skill_name = "sweep_to_dustpan"
    variation_type = "size"
    instruction_templates = ("sweep dirt to the {size} dustpan",)
    horizon = "medium"

    @classmethod
    def variations(cls):
        return [{"size": s} for s in SIZES]

    def build_scene(self):
        self.broom = build_broom(self.scene)
        self.pans = {
            s: build_boxes_actor(
                self.scene, f"dustpan_{s}", dustpan_boxes(s), kind="kinematic", visual_only=(0,), parked=(0.3 * i, 0.7, 0.0)
            )
            for i, s in enumerate(SIZES)
        }
        self.dirt = [
            build_boxes_actor(
                self.scene, f"dirt_{i}", [((0, 0, 0), (DIRT_HALF,) * 3, DIRT_RGBA)], density=800.0, parked=(0.05 * i, -0.7, DIRT_HALF)
            )
            for i in range(N_DIRT)
        ]

    def initialize(self, params, rng):
        heap = np.array([rng.uniform(-0.01, 0.03), rng.uniform(-0.02, 0.02)])
        spots = []
        while len(spots) < N_DIRT:
            r, a = HEAP_RADIUS * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
            spot = heap + r * np.array([np.cos(a), np.sin(a)])
            if all(np.linalg.norm(spot - s) > 3 * DIRT_HALF for s in spots):
                spots.append(spot)
        for particle, spot in zip(self.dirt, spots):
            place(particle, [spot[0], spot[1], DIRT_HALF], rng.uniform(0, np.pi / 2))
        self.heap = heap
        first = 1 if rng.rand() < 0.5 else -1
        for size, side in zip(SIZES, (first, -first)):
            centre = np.array([rng.uniform(0.21, 0.23), side * rng.uniform(0.12, 0.14)])
            away = centre - heap
            yaw = np.arctan2(away[1], away[0]) + rng.uniform(-np.radians(5), np.radians(5))
            place(self.pans[size], [centre[0], centre[1], 0.0], yaw)
        place(
            self.broom,
            [rng.uniform(-0.08, -0.04), rng.uniform(-0.26, -0.24), HANDLE_HALF[2]],
            rng.uniform(-np.radians(5), np.radians(5)),
        )
        self.pan = self.pans[params["size"]]

    def dirt_inside(self, pan=None) -> int:
        pan = self.pan if pan is None else pan
        count = 0
        for particle in self.dirt:
            p = particle.pose.p[0].cpu().numpy()
            local = to_local(pan, p)
            if INNER_X[0] <= local[0] <= INNER_X[1] and abs(local[1]) <= INNER_Y and p[2] < 0.03:
                count += 1
        return count

    def evaluate(self):
        inside = self.dirt_inside()
        return dict(
            success=self.success_tensor(inside >= MIN_INSIDE),
            dirt_inside=torch.tensor([inside], device=self.device, dtype=torch.int32),
        )

    def expert(self):
        yaw = yaw_of(self.broom)
        grasp = (sapien_pose(self.broom) * sapien.Pose(p=[GRASP_X, 0.0, 0.0])).p
        q = grasp_quat(yaw)
        yield Waypoint(np.array([grasp[0], grasp[1], CARRY_Z]), q, True)
        yield Waypoint(np.array([grasp[0], grasp[1], GRASP_Z]), q, False)
        yield Waypoint(np.array([grasp[0], grasp[1], CARRY_Z]), q, False)

        tcp_p, tcp_q = self.tcp_pose()
        broom_in_tcp = sapien.Pose(p=list(tcp_p), q=list(tcp_q)).inv() * sapien_pose(self.broom)
        pan_xy = self.pan.pose.p[0, :2].cpu().numpy().astype(np.float64)
        dirt = np.array([d.pose.p[0, :2].cpu().numpy() for d in self.dirt], dtype=np.float64)
        heap = dirt.mean(axis=0)
        u = unit(pan_xy - heap)
        heading = float(np.arctan2(u[1], u[0]))
        # The heap's depth along the sweep: the head comes down behind its rearmost particle.
        rear = float(np.min((dirt - heap) @ u)) - DIRT_HALF * np.sqrt(2)
        start = heap + u * (rear - BEHIND_HEAP - HEAD_FRONT_X)
        end = pan_xy + u * (SWEEP_INTO - HEAD_FRONT_X)
        low_z = HANDLE_HALF[2] + SWEEP_LIFT
        for xy, z in ((start, CARRY_Z), (start, low_z), (end, low_z)):
            p, q = tcp_for_tool(flat_pose(xy, z, heading), broom_in_tcp)
            yield Waypoint(p, q, False)
