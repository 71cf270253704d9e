"""Close jar: put the lid on the jar of the named colour.

Scene: two jars (a cylinder body with a narrower neck) and a lid (a disc with a skirt
that slips over a neck, and a knob on top) on the table, all built from primitives.

Variation (colour, 20): the target jar's colour, one of the paper's twenty; the other
jar takes a random other colour. The lid is always the same cream colour, unlike any of the twenty.

Randomisation per episode: the two jars and the lid get independent table positions in
x in [-0.08, 0.14], y in [-0.22, 0.22], at least 13 cm apart (so the open hand never
touches a jar while grasping the knob), and the lid a random yaw.

Success (RLBench's close_jar: the lid detected on the target jar, nothing grasped):
the lid rests on the target jar's rim — its centre within 2 cm of the jar's axis
horizontally, its disc within 1 cm of the seated height, tilted by less than 15
degrees — and the gripper does not hold it. RLBench also screws the lid on; here there is
no thread: the expert gives the lid a quarter turn while seating it, and a seated lid
(its skirt around the neck) is a closed jar.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from imanip.envs.skill import SkillEnv, Waypoint, grasp_quat, set_color

from .colors import COLOR_NAMES, COLORS, other_colors

JAR_RADIUS = 0.035
JAR_BODY_H = 0.075
NECK_RADIUS = 0.028
NECK_H = 0.015
JAR_H = JAR_BODY_H + NECK_H

LID_RADIUS = 0.04
LID_DISC_H = 0.01
SKIRT_H = 0.012  # shorter than the neck, so the seated lid rests on the neck's top
SKIRT_RADIUS = 0.035  # centre of the skirt wall; its inner face clears the neck by 4 mm
SKIRT_T = 0.006
SKIRT_SEGMENTS = 12
KNOB_RADIUS = 0.012
KNOB_H = 0.025

LID_RGBA = (0.93, 0.90, 0.78, 1.0)
# The lid's origin is the disc's centre: where it sits when seated, and on the table.
LID_SEATED_Z = JAR_H + LID_DISC_H / 2
LID_TABLE_Z = SKIRT_H + LID_DISC_H / 2

CENTRE_TOLERANCE = 0.02
HEIGHT_TOLERANCE = 0.01
MAX_TILT_DEG = 15.0

X_RANGE = (-0.08, 0.14)
Y_RANGE = (-0.22, 0.22)
MIN_SPACING = 0.13

# The fingertips (tcp) sit this far above the disc when grasping the knob.
GRASP_ABOVE_DISC = 0.012
# The lid is turned and let go this far above its seat: touching the rim, not pressed into it.
RELEASE_GAP = 0.002
TWIST = np.pi / 2
CARRY_CLEARANCE = 0.04

_UPRIGHT = sapien.Pose(q=[np.cos(-np.pi / 4), 0.0, np.sin(-np.pi / 4), 0.0])  # cylinder x axis -> world z


def _cylinder(builder, radius, z0, height, rgba):
    pose = sapien.Pose(p=[0.0, 0.0, z0 + height / 2], q=_UPRIGHT.q)
    builder.add_cylinder_collision(pose=pose, radius=radius, half_length=height / 2)
    builder.add_cylinder_visual(
        pose=pose, radius=radius, half_length=height / 2, material=sapien.render.RenderMaterial(base_color=list(rgba))
    )


def build_jar(scene, name: str, initial_xy):
    builder = scene.create_actor_builder()
    _cylinder(builder, JAR_RADIUS, 0.0, JAR_BODY_H, COLORS["red"])
    _cylinder(builder, NECK_RADIUS, JAR_BODY_H, NECK_H, COLORS["red"])
    builder.initial_pose = sapien.Pose(p=[initial_xy[0], initial_xy[1], 0.0])
    # Kinematic: the jar stands still whatever touches it, as a jar held by its weight would.
    return builder.build_kinematic(name=name)


def build_lid(scene, name: str, initial_xy):
    builder = scene.create_actor_builder()
    material = sapien.render.RenderMaterial(base_color=list(LID_RGBA))
    disc = sapien.Pose(q=_UPRIGHT.q)
    builder.add_cylinder_collision(pose=disc, radius=LID_RADIUS, half_length=LID_DISC_H / 2)
    builder.add_cylinder_visual(pose=disc, radius=LID_RADIUS, half_length=LID_DISC_H / 2, material=material)
    # The skirt is a ring of boxes: it slips over the neck and keeps a seated lid centred.
    seg_half = np.pi * SKIRT_RADIUS / SKIRT_SEGMENTS + 0.001
    for k in range(SKIRT_SEGMENTS):
        a = 2 * np.pi * k / SKIRT_SEGMENTS
        pose = sapien.Pose(
            p=[SKIRT_RADIUS * np.cos(a), SKIRT_RADIUS * np.sin(a), -LID_DISC_H / 2 - SKIRT_H / 2],
            q=[np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)],
        )
        half = [SKIRT_T / 2, seg_half, SKIRT_H / 2]
        builder.add_box_collision(pose=pose, half_size=half)
        builder.add_box_visual(pose=pose, half_size=half, material=material)
    _cylinder(builder, KNOB_RADIUS, LID_DISC_H / 2, KNOB_H, (0.55, 0.45, 0.32, 1.0))
    builder.initial_pose = sapien.Pose(p=[initial_xy[0], initial_xy[1], LID_TABLE_Z])
    return builder.build(name=name)


def _tilt_deg(q: torch.Tensor) -> torch.Tensor:
    """Angle between a pose's z axis and the world's z axis (q is wxyz)."""
    cos_tilt = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)
    return torch.rad2deg(torch.arccos(cos_tilt.clamp(-1.0, 1.0)))


def sample_spaced_xy(rng, count: int, x_range, y_range, min_spacing: float, tries: int = 1000) -> np.ndarray:
    """``count`` table positions at least ``min_spacing`` apart (rejection sampling)."""
    for _ in range(tries):
        pts = np.stack([rng.uniform(*x_range, size=count), rng.uniform(*y_range, size=count)], axis=1)
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(count) * 1e9
        if d.min() >= min_spacing:
            return pts
    raise RuntimeError(f"cannot place {count} objects {min_spacing} m apart in x{x_range} y{y_range}")


@register_env("imanip/CloseJar-v1", max_episode_steps=2000)
class CloseJarEnv(SkillEnv):
    skill_name = "close_jar"
    variation_type = "colour"
    instruction_templates = ("close the {color} jar",)
    horizon = "medium"

    @classmethod
    def variations(cls):
        return [{"color": c} for c in COLOR_NAMES]

    def build_scene(self):
        self.jars = [build_jar(self.scene, "jar_0", (0.0, -0.15)), build_jar(self.scene, "jar_1", (0.0, 0.15))]
        self.lid = build_lid(self.scene, "lid", (0.1, 0.0))

    def initialize(self, params, rng):
        target_color = params["color"]
        if target_color not in COLORS:
            raise ValueError(f"close_jar: unknown colour {target_color!r}")
        distractor_color = other_colors(target_color, rng, 1)[0]
        xy = sample_spaced_xy(rng, 3, X_RANGE, Y_RANGE, MIN_SPACING)
        lid_yaw = rng.uniform(-np.pi, np.pi)
        # Which of the two jar actors is the target is random too, so neither actor means "target".
        self.target_index = int(rng.randint(2))
        colors = [distractor_color, distractor_color]
        colors[self.target_index] = target_color
        self.colors = colors
        for jar, p, color in zip(self.jars, xy[:2], colors):
            jar.set_pose(Pose.create_from_pq(torch.from_numpy(np.asarray([[p[0], p[1], 0.0]], dtype=np.float32))))
            set_color(jar, COLORS[color])
        lid_q = [np.cos(lid_yaw / 2), 0.0, 0.0, np.sin(lid_yaw / 2)]
        self.lid.set_pose(
            Pose.create_from_pq(
                torch.from_numpy(np.asarray([[xy[2][0], xy[2][1], LID_TABLE_Z]], dtype=np.float32)),
                torch.from_numpy(np.asarray([lid_q], dtype=np.float32)),
            )
        )
        self.lid.set_linear_velocity(torch.zeros((1, 3)))
        self.lid.set_angular_velocity(torch.zeros((1, 3)))

    @property
    def target_jar(self):
        return self.jars[self.target_index]

    def lid_offset(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Horizontal distance of the lid from the target jar's axis, height above its seat, tilt."""
        lid_p = self.lid.pose.p[0]
        jar_p = self.target_jar.pose.p[0]
        horizontal = torch.linalg.norm(lid_p[:2] - jar_p[:2])
        height = lid_p[2] - (jar_p[2] + LID_SEATED_Z)
        tilt = _tilt_deg(self.lid.pose.q[0])
        return horizontal, height, tilt

    def evaluate(self):
        horizontal, height, tilt = self.lid_offset()
        grasped = self.agent.is_grasping(self.lid)[0]
        seated = (horizontal <= CENTRE_TOLERANCE) & (height.abs() <= HEIGHT_TOLERANCE) & (tilt <= MAX_TILT_DEG)
        return dict(
            success=self.success_tensor(seated & ~grasped),
            lid_distance=horizontal.reshape(1),
            lid_height=height.reshape(1),
        )

    def expert(self):
        lid_p, _ = self.pose_of(self.lid)
        # The knob is round, so the grasp yaw is free: start turned so that the closing twist
        # (clockwise seen from above, as a lid is screwed on) stays well inside the wrist's range.
        q = grasp_quat(TWIST / 2)
        twisted = grasp_quat(-TWIST / 2)
        grasp = lid_p + np.array([0.0, 0.0, LID_DISC_H / 2 + GRASP_ABOVE_DISC])
        carry_z = JAR_H + CARRY_CLEARANCE + SKIRT_H + LID_DISC_H + GRASP_ABOVE_DISC
        yield Waypoint(np.array([grasp[0], grasp[1], carry_z + 0.02]), q, True)
        yield Waypoint(grasp, q, False)
        yield Waypoint(np.array([grasp[0], grasp[1], carry_z]), q, False)
        # Where the lid hangs in the hand now decides where the hand must go to seat it;
        # the twist turns that offset with the hand.
        tcp_p, _ = self.tcp_pose()
        lid_p, _ = self.pose_of(self.lid)
        hang = lid_p - tcp_p
        jar_p, _ = self.pose_of(self.target_jar)
        above = jar_p - hang
        yield Waypoint(np.array([above[0], above[1], carry_z]), q, False)
        # Lower onto the neck while turning, then let go.
        seat = jar_p + np.array([0.0, 0.0, LID_SEATED_Z + RELEASE_GAP]) - _turn_z(hang, -TWIST)
        yield Waypoint(seat, twisted, False)
        yield Waypoint(seat, twisted, True)
        yield Waypoint(seat + np.array([0.0, 0.0, 0.06]), twisted, True)


def _turn_z(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
