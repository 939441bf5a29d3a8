"""`wheeled`: a wheeled humanoid (1.49 m, ~78 kg): omnidirectional base, lift-and-pitch waist,
7-DoF arms with grippers and a 2-DoF head, in the spirit of the AgiBot G1 and Tienyi platforms.

The base is a planar base: `base_x` and `base_y` slide along the *world* axes and `base_yaw`
turns about the vertical through the base centre (slides first, so yaw does not swing the base
around the origin). Each is driven by a velocity servo named as its joint, ctrl in m/s or rad/s;
a body-frame command (forward, lateral, turn) is rotated by `base_yaw` into world axes by the
caller. The base carries its weight through these joints, so it needs no wheel or floor contact:
wheels are drawn but do not collide, which keeps the model contact-free (cheap in MJX) and avoids
wheel slip fighting the velocity servos. The wheel bottoms touch z = 0 in every pose.

The one contact pair, the chassis bottom (`base_bottom`, 4 cm above the floor) against the floor,
never becomes active since the base cannot move vertically. It is there because MJX (3.17) cannot
build touch sensors for a model without any contact candidate.
"""

from __future__ import annotations

import math

import mujoco

from hexjax.embodiment.builtin import _parts as p
from hexjax.embodiment.builtin import _scene
from hexjax.embodiment.builtin._parts import Box, Capsule, Dof, Link, Sphere, X, Y, Z

DESCRIPTION = (
    "Wheeled humanoid (1.49 m, 78 kg): planar base, lift+pitch waist, 7-DoF arms, "
    "grippers with tactile pads, 2-DoF head"
)
CTRL_DT = 0.02

# --- base: velocity servos (kv in N s/m or N m s/rad, speed limit, force limit) -------------
_BASE_SERVOS = (
    ("base_x", 1500.0, 1.0, 600.0),
    ("base_y", 1500.0, 1.0, 600.0),
    ("base_yaw", 400.0, 1.5, 200.0),
)
_WHEEL_RADIUS = 0.08
_CHASSIS = Box((0.0, 0.0, 0.17), (0.30, 0.25, 0.13), 45.0)
_WHEEL_HALF_WIDTH = 0.025
_WHEEL_MASS = 2.0
_WHEEL_Y = (0.22, -0.22)  # two drive wheels; the casters keep the drawing plausible
_CASTERS = tuple(Sphere((x, 0.0, 0.04), 0.04, 0.5) for x in (0.22, -0.22))

# --- waist: a lifting column (slide) and a forward pitch --------------------------------------
_WAIST = (
    Link("waist_lift_link", (-0.05, 0.0, 0.30),
         Dof("waist_lift_joint", Z, (0.0, 0.35), 1000.0, 40000.0, 2000.0, 1.0, 50.0, slide=True),
         (Box((0.0, 0.0, 0.2), (0.06, 0.08, 0.2), 5.0),)),
)  # fmt: skip
_TORSO = (
    Link("torso_link", (0.0, 0.0, 0.4),
         Dof("waist_pitch_joint", Y, (-0.2, 1.2), 250.0, 1200.0, 60.0, 0.5, 2.0),
         (Box((0.0, 0.0, 0.22), (0.09, 0.15, 0.2), 12.0),)),
)  # fmt: skip

# --- arms: 7 DoF like `compact`'s, with longer links and stronger joints -----------------------
_ARM = (
    Link("shoulder_pitch_link", (0.0, 0.17, 0.36),
         Dof("shoulder_pitch_joint", Y, (-3.0892, 2.6704), 40.0, 80.0, 2.0, 0.01, 0.2),
         (Sphere((0, 0.03, 0), 0.045, 1.0),)),
    Link("shoulder_roll_link", (0.0, 0.05, -0.015),
         Dof("shoulder_roll_joint", X, (-1.5882, 2.2515), 40.0, 80.0, 2.0, 0.01, 0.2, True),
         (Capsule((0, 0, 0), (0, 0, -0.12), 0.04, 0.9),)),
    Link("shoulder_yaw_link", (0.0, 0.0, -0.13),
         Dof("shoulder_yaw_joint", Z, (-2.618, 2.618), 40.0, 80.0, 2.0, 0.01, 0.2, True),
         (Capsule((0, 0, 0), (0.02, 0, -0.12), 0.035, 1.0),)),
    Link("elbow_link", (0.02, 0.0, -0.13),
         Dof("elbow_joint", Y, (-1.0472, 2.0944), 30.0, 60.0, 1.5, 0.01, 0.2),
         (Capsule((0, 0, 0), (0.14, 0, -0.01), 0.032, 0.9),)),
    Link("wrist_roll_link", (0.14, 0.0, -0.01),
         Dof("wrist_roll_joint", X, (-1.9722, 1.9722), 10.0, 20.0, 1.0, 0.004, 0.1, True),
         (Capsule((0, 0, 0), (0.05, 0, 0), 0.028, 0.3),)),
    Link("wrist_pitch_link", (0.05, 0.0, 0.0),
         Dof("wrist_pitch_joint", Y, (-1.6144, 1.6144), 5.0, 10.0, 0.5, 0.00425, 0.1),
         (Capsule((0, 0, 0), (0.05, 0, 0), 0.028, 0.5),)),
    Link("wrist_yaw_link", (0.05, 0.0, 0.0),
         Dof("wrist_yaw_joint", Z, (-1.6144, 1.6144), 5.0, 10.0, 0.5, 0.00425, 0.1, True), ()),
)  # fmt: skip
_GRIPPER = p.Gripper(
    palm_length=0.05, palm_half_width=0.045, palm_half_height=0.02, palm_mass=0.25,
    finger_length=0.07, finger_radius=0.011, finger_mass=0.04, spread=0.035,
    dof=Dof("finger", Z, (-0.5, 0.5), 3.0, 6.0, 0.15, 0.001, 0.01),
)  # fmt: skip

# --- head (yaw, then pitch; positive pitch looks down) ----------------------------------------
_HEAD = (
    Link("head_yaw_link", (0.0, 0.0, 0.42),
         Dof("head_yaw_joint", Z, (-1.5, 1.5), 5.0, 10.0, 0.5, 0.003, 0.1),
         (Capsule((0, 0, 0), (0, 0, 0.05), 0.035, 0.3),)),
    Link("head_link", (0.0, 0.0, 0.055),
         Dof("head_pitch_joint", Y, (-0.5, 1.0), 5.0, 10.0, 0.5, 0.003, 0.1),
         (Sphere((0.01, 0, 0.07), 0.09, 0.9),)),
)  # fmt: skip
_CAMERA_POS = (0.11, 0.0, 0.07)  # just outside the head sphere, so rays start in free space

# --- stand pose: column half raised, torso upright, arms relaxed ----------------------------
_STAND = {"shoulder_pitch_joint": 0.2, "shoulder_roll_joint": 0.2, "elbow_joint": 1.28}
_STAND_MIRRORED = {"shoulder_roll_joint"}
_STAND_WAIST = {"waist_lift_joint": 0.15, "waist_pitch_joint": 0.0}

PARTS: dict[str, tuple[str, ...]] = {
    **{f"{side}_arm": tuple(f"{side}_{link.dof.name}" for link in _ARM) for side in p.SIDES},
    **{
        f"{side}_hand": (f"{side}_hand_thumb_0_joint", f"{side}_hand_index_0_joint")
        for side in p.SIDES
    },
    "head": tuple(link.dof.name for link in _HEAD),
    "waist": tuple(link.dof.name for link in _WAIST + _TORSO),
}
BASE_JOINTS: tuple[str, ...] = tuple(name for name, *_ in _BASE_SERVOS)
SITES: dict[str, str] = {
    "left_hand": "left_hand",
    "right_hand": "right_hand",
    "torso": "torso",
    "imu": "imu",
    "head_camera": "head_camera",
    "base": "base",
}
TACTILE: tuple[str, ...] = tuple(f"{side}_hand_touch_{i}" for side in p.SIDES for i in (0, 1))


def stand_targets() -> dict[str, float]:
    """Joint name -> position of the `stand` keyframe (joints not listed stand at 0)."""
    targets = dict(_STAND_WAIST)
    for side in p.SIDES:
        for joint, angle in _STAND.items():
            mirrored = side == "right" and joint in _STAND_MIRRORED
            targets[f"{side}_{joint}"] = -angle if mirrored else angle
    return targets


def _add_base(spec: mujoco.MjSpec) -> mujoco.MjsBody:
    base = spec.worldbody.add_body(name="base_link", pos=(0.0, 0.0, 0.0))
    for name, axis in (("base_x", X), ("base_y", Y)):
        base.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
    base.add_joint(name="base_yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=Z)
    for name, kv, speed, force in _BASE_SERVOS:
        p.add_velocity_servo(spec, name, kv=kv, speed=speed, force=force)
    p.add_shape(base, _CHASSIS, p.BASE_RGBA)
    for y in _WHEEL_Y:
        base.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=(0.0, y, _WHEEL_RADIUS),
            quat=(math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0),  # axle along y
            size=(_WHEEL_RADIUS, _WHEEL_HALF_WIDTH, 0.0),
            mass=_WHEEL_MASS,
            rgba=p.WHEEL_RGBA,
            group=p.VISUAL_GROUP,
            contype=0,
            conaffinity=0,
        )
    for caster in _CASTERS:
        p.add_shape(base, caster, p.WHEEL_RGBA)
    bottom = _CHASSIS.pos[2] - _CHASSIS.half[2]
    base.add_geom(
        name="base_bottom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=(0.0, 0.0, bottom + 0.005),
        size=(_CHASSIS.half[0], _CHASSIS.half[1], 0.005),
        rgba=p.CONTACT_RGBA,
        group=p.COLLISION_GROUP,
        contype=0,
        conaffinity=0,
    )
    p.add_site(base, "base", (0.0, 0.0, 0.0))
    return base


def build_spec() -> mujoco.MjSpec:
    """The scene: floor, light and the robot in its `stand` keyframe."""
    spec = _scene.new_scene("hexjax_wheeled")
    base = _add_base(spec)
    column, _ = p.add_limb(spec, base, _WAIST, None, p.WAIST_RGBA)
    torso, _ = p.add_limb(spec, column, _TORSO, None, p.TORSO_RGBA)
    p.add_site(torso, "torso", (0.0, 0.0, 0.22))
    p.add_imu(spec, torso, (-0.03, 0.0, 0.15))
    for side in p.SIDES:
        wrist, _ = p.add_limb(spec, torso, _ARM, side, p.ARM_RGBA)
        p.add_gripper(spec, wrist, side, _GRIPPER)
    head, _ = p.add_limb(spec, torso, _HEAD, None, p.HEAD_RGBA)
    p.add_head_camera(head, _CAMERA_POS)
    _scene.add_floor_pairs(spec, ["base_bottom"])
    _scene.add_stand_key(spec, stand_targets(), floating_base=None, sole_geoms=())
    return spec
