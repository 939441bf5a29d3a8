"""`tall`: a Unitree-H1-sized legged humanoid (1.79 m, ~49 kg) without hands or head joints.

Kinematics, joint names, axes, ranges, torque limits and link masses follow the public Unitree H1
description: 5-DoF legs (hip yaw, roll, pitch, knee, a single ankle pitch), one waist yaw joint
(`torso_joint`) and 4-DoF arms ending in a fixed forearm. Link shapes are primitives. The zero
pose is the H1's: legs straight, arms down with the forearms pointing forward.
"""

from __future__ import annotations

import mujoco

from hexjax.embodiment import mjcf
from hexjax.embodiment.builtin import _parts as p
from hexjax.embodiment.builtin import _scene
from hexjax.embodiment.builtin._parts import Box, Capsule, Dof, Link, Sphere, X, Y, Z

DESCRIPTION = (
    "H1-sized legged humanoid (1.79 m, 49 kg): 5-DoF legs, 1-DoF waist, 4-DoF arms, "
    "no hands, fixed head"
)
CTRL_DT = 0.02

# --- legs (H1 order: hip yaw, roll, pitch, knee, ankle) ---------------------------------------
_LEG = (
    Link("hip_yaw_link", (-0.039468, 0.0875, -0.1742),
         Dof("hip_yaw_joint", Z, (-0.43, 0.43), 200.0, 200.0, 4.0, 0.1, 1.0, True),
         (Capsule((-0.02, 0, 0.02), (-0.06, 0, 0.02), 0.05, 2.244),)),
    Link("hip_roll_link", (0.039468, 0.0, 0.0),
         Dof("hip_roll_joint", X, (-0.43, 0.43), 200.0, 200.0, 4.0, 0.1, 1.0, True),
         (Capsule((0, 0, 0), (0, 0.09, 0), 0.05, 2.232),)),
    Link("hip_pitch_link", (0.0, 0.11536, 0.0),
         Dof("hip_pitch_joint", Y, (-1.57, 1.57), 200.0, 300.0, 6.0, 0.1, 1.0),
         (Capsule((0, 0, -0.02), (0, 0, -0.36), 0.055, 4.152),)),
    Link("knee_link", (0.0, 0.0, -0.4),
         Dof("knee_joint", Y, (-0.26, 2.05), 300.0, 450.0, 9.0, 0.1, 1.0),
         (Capsule((0, 0, -0.03), (0, 0, -0.37), 0.045, 1.721),)),
    Link("ankle_link", (0.0, 0.0, -0.4),
         Dof("ankle_joint", Y, (-0.87, 0.52), 40.0, 500.0, 10.0, 0.1, 1.0), ()),
)  # fmt: skip
# 20 cm long, narrow foot, the ankle 7 cm from the heel and 7 cm above the sole.
_KNEE_RADIUS = 0.045  # the shin capsule's: the knee's floor collider for the half-kneel
_SOLE = p.Sole(back=-0.07, front=0.13, half_width=0.025, z=-0.07, radius=0.015,
               thickness=0.04, mass=0.446)  # fmt: skip

# --- torso (waist yaw) with a fixed head --------------------------------------------------------
_TORSO = (
    Link("torso_link", (0.0, 0.0, 0.0),
         Dof("torso_joint", Z, (-2.35, 2.35), 200.0, 300.0, 6.0, 0.1, 1.0),
         (Box((0.0, 0.0, 0.25), (0.08, 0.12, 0.22), 14.0),
          Capsule((0, -0.1, -0.05), (0, 0.1, -0.05), 0.05, 0.5))),
)  # fmt: skip
_HEAD = Sphere((0.0, 0.0, 0.0), 0.075, 1.0)
_HEAD_POS = (0.045, 0.0, 0.68)  # head centre in the torso frame
_CAMERA_POS = (0.085, 0.0, 0.0)  # just outside the head sphere, so rays start in free space

# --- arms (shoulder pitch, roll, yaw, elbow); the forearm ends in a fixed hand stub -----------
_ARM = (
    Link("shoulder_pitch_link", (0.0055, 0.15535, 0.42999),
         Dof("shoulder_pitch_joint", Y, (-2.87, 2.87), 40.0, 100.0, 2.0, 0.05, 0.5),
         (Sphere((0, 0.03, 0), 0.045, 1.033),)),
    Link("shoulder_roll_link", (-0.0055, 0.0565, -0.0165),
         Dof("shoulder_roll_joint", X, (-0.34, 3.11), 40.0, 100.0, 2.0, 0.05, 0.5, True),
         (Capsule((0, 0, 0), (0, 0, -0.12), 0.04, 0.793),)),
    Link("shoulder_yaw_link", (0.0, 0.0, -0.1343),
         Dof("shoulder_yaw_joint", Z, (-1.3, 4.45), 18.0, 60.0, 1.5, 0.03, 0.5, True),
         (Capsule((0, 0, 0), (0.0185, 0, -0.19), 0.035, 0.839),)),
    Link("elbow_link", (0.0185, 0.0, -0.198),
         Dof("elbow_joint", Y, (-1.25, 2.61), 18.0, 60.0, 1.5, 0.03, 0.5),
         (Capsule((0, 0, 0), (0.26, 0, -0.015), 0.03, 0.5),
          Sphere((0.28, 0, -0.015), 0.035, 0.169))),
)  # fmt: skip
_HAND_SITE = (0.28, 0.0, -0.015)  # centre of the hand stub, in the elbow frame

# --- stand pose: knees slightly bent with flat feet (pitch angles sum to 0), arms relaxed -----
_STAND = {
    "hip_pitch_joint": -0.1, "knee_joint": 0.3, "ankle_joint": -0.2,
    "shoulder_pitch_joint": 0.2, "shoulder_roll_joint": 0.15, "elbow_joint": 1.2,
}  # fmt: skip
_STAND_MIRRORED = {"shoulder_roll_joint"}

PARTS: dict[str, tuple[str, ...]] = {
    **{f"{side}_arm": tuple(f"{side}_{link.dof.name}" for link in _ARM) for side in p.SIDES},
    **{f"{side}_leg": tuple(f"{side}_{link.dof.name}" for link in _LEG) for side in p.SIDES},
    "waist": ("torso_joint",),
}
BASE_JOINTS: tuple[str, ...] = ()
SITES: dict[str, str] = {
    "left_hand": "left_hand",
    "right_hand": "right_hand",
    "torso": "torso",
    "imu": "imu",
    "head_camera": "head_camera",
    "left_foot": "left_foot",
    "right_foot": "right_foot",
}
TACTILE: tuple[str, ...] = ()


def stand_targets() -> dict[str, float]:
    """Joint name -> angle of the `stand` keyframe (joints not listed stand at 0)."""
    targets = {}
    for side in p.SIDES:
        for joint, angle in _STAND.items():
            mirrored = side == "right" and joint in _STAND_MIRRORED
            targets[f"{side}_{joint}"] = -angle if mirrored else angle
    return targets


def build_spec() -> mujoco.MjSpec:
    """The scene: floor, light and the robot standing in its `stand` keyframe."""
    spec = _scene.new_scene("hexjax_tall")
    pelvis = spec.worldbody.add_body(name="pelvis", pos=(0.0, 0.0, 1.05))
    pelvis.add_freejoint(name="floating_base")
    p.add_shape(pelvis, Box((0.0, 0.0, -0.06), (0.07, 0.13, 0.06), 5.39), p.PELVIS_RGBA)
    p.add_imu(spec, pelvis, (0.0, 0.0, -0.05))
    soles, knees = [], []
    for side in p.SIDES:
        foot, _ = p.add_limb(spec, pelvis, _LEG, side, p.LEG_RGBA)
        soles += p.add_sole(foot, side, _SOLE)
        knees.append(mjcf.add_knee_sphere(spec, f"{side}_knee_link", f"{side}_knee", _KNEE_RADIUS))
    torso, _ = p.add_limb(spec, pelvis, _TORSO, None, p.TORSO_RGBA)
    p.add_site(torso, "torso", (0.0, 0.0, 0.25))
    head = torso.add_body(name="head_link", pos=_HEAD_POS)
    p.add_shape(head, _HEAD, p.HEAD_RGBA)
    p.add_head_camera(head, _CAMERA_POS)
    for side in p.SIDES:
        forearm, _ = p.add_limb(spec, torso, _ARM, side, p.ARM_RGBA)
        p.add_site(forearm, f"{side}_hand", _HAND_SITE)
    _scene.add_floor_pairs(spec, soles + knees)
    _scene.add_stand_key(spec, stand_targets(), "floating_base", soles)
    return spec
