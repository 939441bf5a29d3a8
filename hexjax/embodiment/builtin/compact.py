"""`compact`: a Unitree-G1-sized legged humanoid (1.32 m, ~34 kg) with grippers and a 2-DoF head.

Kinematics, joint names, axes, ranges, torque limits, armatures and link masses follow the
public Unitree G1 (29-DoF) description; the link shapes are primitives and the hip is simplified
to vertical links (the real thigh is slightly tilted). The zero pose is the G1's: legs straight,
arms down with the forearms pointing forward (elbow = 0 is a right angle; pi/2 is a straight arm).
PD gains are those commonly used to train G1 policies (legs 100-150 N m/rad).
"""

from __future__ import annotations

import mujoco

from hexjax.embodiment import mjcf
from hexjax.embodiment.builtin import _parts as p
from hexjax.embodiment.builtin import _scene
from hexjax.embodiment.builtin._parts import Box, Capsule, Dof, Link, Sphere, X, Y, Z

DESCRIPTION = (
    "G1-sized legged humanoid (1.32 m, 34 kg): 6-DoF legs, 3-DoF waist, 7-DoF arms, "
    "grippers with tactile pads, 2-DoF head"
)
CTRL_DT = 0.02

# --- legs (G1 order: hip pitch, roll, yaw, knee, ankle pitch, roll) ---------------------------
_HIP_PITCH = Dof("hip_pitch_joint", Y, (-2.5307, 2.8798), 88.0, 150.0, 3.0, 0.0102, 0.5)
_HIP_ROLL = Dof("hip_roll_joint", X, (-0.5236, 2.9671), 139.0, 150.0, 3.0, 0.0251, 0.5, True)
_HIP_YAW = Dof("hip_yaw_joint", Z, (-2.7576, 2.7576), 88.0, 100.0, 2.5, 0.0102, 0.5, True)
_KNEE = Dof("knee_joint", Y, (-0.0873, 2.8798), 139.0, 225.0, 5.0, 0.0251, 0.5)
_ANKLE_PITCH = Dof("ankle_pitch_joint", Y, (-0.8727, 0.5236), 50.0, 300.0, 6.0, 0.0072, 0.2)
_ANKLE_ROLL = Dof("ankle_roll_joint", X, (-0.2618, 0.2618), 50.0, 100.0, 4.0, 0.0072, 0.2, True)

_LEG = (
    Link("hip_pitch_link", (0.0, 0.0645, -0.1027), _HIP_PITCH,
         (Capsule((0, 0, 0), (0, 0.045, -0.02), 0.04, 1.35),)),
    Link("hip_roll_link", (0.0, 0.052, -0.0305), _HIP_ROLL,
         (Capsule((0, 0, 0), (0, 0, -0.10), 0.045, 1.52),)),
    Link("hip_yaw_link", (0.0, 0.0, -0.124), _HIP_YAW,
         (Capsule((0, 0, -0.01), (0, 0, -0.17), 0.05, 1.70),)),
    Link("knee_link", (0.0, 0.0, -0.18), _KNEE,
         (Capsule((0, 0, -0.02), (0, 0, -0.28), 0.04, 1.93),)),
    Link("ankle_pitch_link", (0.0, 0.0, -0.30), _ANKLE_PITCH, (Sphere((0, 0, 0), 0.02, 0.074),)),
    Link("ankle_roll_link", (0.0, 0.0, -0.0176), _ANKLE_ROLL, ()),
)  # fmt: skip
# 19 cm long foot, the ankle 6 cm in front of the heel, sole 3.2 cm below the ankle-roll axis.
_KNEE_RADIUS = 0.04  # the shin capsule's: the knee's floor collider for the half-kneel
_SOLE = p.Sole(back=-0.06, front=0.13, half_width=0.03, z=-0.032, radius=0.012,
               thickness=0.03, mass=0.608)  # fmt: skip

# --- waist (yaw, roll, pitch) and torso --------------------------------------------------------
_WAIST = (
    Link("waist_yaw_link", (0.0, 0.0, 0.0),
         Dof("waist_yaw_joint", Z, (-2.618, 2.618), 88.0, 150.0, 4.0, 0.0102, 0.5),
         (Sphere((0, 0, 0.02), 0.04, 0.214),)),
    Link("waist_roll_link", (0.0, 0.0, 0.044),
         Dof("waist_roll_joint", X, (-0.52, 0.52), 50.0, 150.0, 4.0, 0.0072, 0.5),
         (Sphere((0, 0, 0), 0.03, 0.086),)),
)  # fmt: skip
_TORSO = (
    Link("torso_link", (0.0, 0.0, 0.0),
         Dof("waist_pitch_joint", Y, (-0.52, 0.52), 50.0, 150.0, 4.0, 0.0072, 0.5),
         (Box((0.0, 0.0, 0.2), (0.07, 0.11, 0.15), 7.8),)),
)  # fmt: skip

# --- arms (shoulder pitch, roll, yaw, elbow, wrist roll, pitch, yaw) ---------------------------
_ARM = (
    Link("shoulder_pitch_link", (0.004, 0.1002, 0.2478),
         Dof("shoulder_pitch_joint", Y, (-3.0892, 2.6704), 25.0, 40.0, 1.5, 0.0036, 0.1),
         (Sphere((0, 0.02, 0), 0.04, 0.718),)),
    Link("shoulder_roll_link", (0.0, 0.038, -0.0138),
         Dof("shoulder_roll_joint", X, (-1.5882, 2.2515), 25.0, 40.0, 1.5, 0.0036, 0.1, True),
         (Capsule((0, 0, 0), (0, 0, -0.09), 0.035, 0.643),)),
    Link("shoulder_yaw_link", (0.0, 0.0062, -0.1032),
         Dof("shoulder_yaw_joint", Z, (-2.618, 2.618), 25.0, 40.0, 1.5, 0.0036, 0.1, True),
         (Capsule((0, 0, 0), (0.0158, 0, -0.08), 0.032, 0.734),)),
    Link("elbow_link", (0.0158, 0.0, -0.0805),
         Dof("elbow_joint", Y, (-1.0472, 2.0944), 25.0, 40.0, 1.5, 0.0036, 0.1),
         (Capsule((0, 0, 0), (0.1, 0, -0.01), 0.03, 0.6),)),
    Link("wrist_roll_link", (0.1, 0.0019, -0.01),
         Dof("wrist_roll_joint", X, (-1.9722, 1.9722), 25.0, 20.0, 1.0, 0.0036, 0.1, True),
         (Capsule((0, 0, 0), (0.038, 0, 0), 0.026, 0.085),)),
    Link("wrist_pitch_link", (0.038, 0.0, 0.0),
         Dof("wrist_pitch_joint", Y, (-1.6144, 1.6144), 5.0, 10.0, 0.5, 0.00425, 0.1),
         (Capsule((0, 0, 0), (0.046, 0, 0), 0.028, 0.484),)),
    Link("wrist_yaw_link", (0.046, 0.0, 0.0),
         Dof("wrist_yaw_joint", Z, (-1.6144, 1.6144), 5.0, 10.0, 0.5, 0.00425, 0.1, True), ()),
)  # fmt: skip
_GRIPPER = p.Gripper(
    palm_length=0.05, palm_half_width=0.045, palm_half_height=0.02, palm_mass=0.2,
    finger_length=0.06, finger_radius=0.01, finger_mass=0.03, spread=0.035,
    dof=Dof("finger", Z, (-0.5, 0.5), 2.0, 4.0, 0.1, 0.001, 0.01),
)  # fmt: skip

# --- head (yaw, then pitch; positive pitch looks down) ----------------------------------------
_HEAD = (
    Link("head_yaw_link", (0.0, 0.0, 0.33),
         Dof("head_yaw_joint", Z, (-1.3, 1.3), 5.0, 10.0, 0.5, 0.003, 0.1),
         (Capsule((0, 0, 0), (0, 0, 0.04), 0.03, 0.25),)),
    Link("head_link", (0.0, 0.0, 0.045),
         Dof("head_pitch_joint", Y, (-0.5, 0.8), 5.0, 10.0, 0.5, 0.003, 0.1),
         (Sphere((0.01, 0, 0.05), 0.07, 0.55),)),
)  # fmt: skip
_CAMERA_POS = (0.09, 0.0, 0.05)  # just outside the head sphere, so rays start in free space

# --- stand pose: knees slightly bent with flat feet (pitch angles sum to 0), arms relaxed -----
_STAND = {
    "hip_pitch_joint": -0.1, "knee_joint": 0.3, "ankle_pitch_joint": -0.2,
    "shoulder_pitch_joint": 0.2, "shoulder_roll_joint": 0.2, "elbow_joint": 1.28,
}  # fmt: skip
_STAND_MIRRORED = {"shoulder_roll_joint"}

PARTS: dict[str, tuple[str, ...]] = {
    **{f"{side}_arm": tuple(f"{side}_{link.dof.name}" for link in _ARM) for side in p.SIDES},
    **{
        f"{side}_hand": (f"{side}_hand_thumb_0_joint", f"{side}_hand_index_0_joint")
        for side in p.SIDES
    },
    **{f"{side}_leg": tuple(f"{side}_{link.dof.name}" for link in _LEG) for side in p.SIDES},
    "head": ("head_yaw_joint", "head_pitch_joint"),
    "waist": tuple(link.dof.name for link in _WAIST + _TORSO),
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
TACTILE: tuple[str, ...] = tuple(f"{side}_hand_touch_{i}" for side in p.SIDES for i in (0, 1))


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
    spec = _scene.new_scene("hexjax_compact")
    pelvis = spec.worldbody.add_body(name="pelvis", pos=(0.0, 0.0, 0.8))
    pelvis.add_freejoint(name="floating_base")
    p.add_shape(pelvis, Box((0.0, 0.0, -0.05), (0.06, 0.1, 0.05), 3.8), p.PELVIS_RGBA)
    p.add_imu(spec, pelvis, (0.04, 0.0, -0.08))
    soles, knees = [], []
    for side in p.SIDES:
        foot, _ = p.add_limb(spec, pelvis, _LEG, side, p.LEG_RGBA)
        soles += p.add_sole(foot, side, _SOLE)
        knees.append(mjcf.add_knee_sphere(spec, f"{side}_knee_link", f"{side}_knee", _KNEE_RADIUS))
    waist, _ = p.add_limb(spec, pelvis, _WAIST, None, p.WAIST_RGBA)
    torso, _ = p.add_limb(spec, waist, _TORSO, None, p.TORSO_RGBA)
    p.add_site(torso, "torso", (0.0, 0.0, 0.2))
    for side in p.SIDES:
        wrist, _ = p.add_limb(spec, torso, _ARM, side, p.ARM_RGBA)
        p.add_gripper(spec, wrist, side, _GRIPPER)
    head, _ = p.add_limb(spec, torso, _HEAD, None, p.HEAD_RGBA)
    p.add_head_camera(head, _CAMERA_POS)
    _scene.add_floor_pairs(spec, soles + knees)
    _scene.add_stand_key(spec, stand_targets(), "floating_base", soles)
    return spec
