"""Building blocks shared by the built-in robots: joints with their servos, limbs, soles, hands.

A limb is written once, as a table of `Link`s for the left side; `add_limb` mirrors it to the
right (y offsets negated, roll/yaw ranges mirrored), so the two sides cannot drift apart.
Every body's mass sits in its visual geoms and MuJoCo derives the inertia from their shapes
(collision geoms live in group 3, which the scene excludes from the inertia computation). Nothing
collides by default (contype = conaffinity = 0); the robots list their floor pairs explicitly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import mujoco

Vec3 = tuple[float, float, float]
Rgba = tuple[float, float, float, float]
Side = Literal["left", "right"]
SIDES: tuple[Side, Side] = ("left", "right")

X: Vec3 = (1.0, 0.0, 0.0)
Y: Vec3 = (0.0, 1.0, 0.0)
Z: Vec3 = (0.0, 0.0, 1.0)

VISUAL_GROUP = 2  # rendered, massive, never collides
COLLISION_GROUP = 3  # collides through explicit pairs only, carries no mass
SITE_GROUP = 4  # hidden by default in viewers

# One colour per body region, so a camera image tells the regions apart.
PELVIS_RGBA: Rgba = (0.30, 0.30, 0.34, 1.0)
TORSO_RGBA: Rgba = (0.22, 0.26, 0.34, 1.0)
WAIST_RGBA: Rgba = (0.55, 0.35, 0.70, 1.0)
LEG_RGBA: Rgba = (0.20, 0.45, 0.80, 1.0)
FOOT_RGBA: Rgba = (0.10, 0.10, 0.12, 1.0)
ARM_RGBA: Rgba = (0.95, 0.55, 0.15, 1.0)
HAND_RGBA: Rgba = (0.95, 0.85, 0.20, 1.0)
HEAD_RGBA: Rgba = (0.92, 0.92, 0.92, 1.0)
BASE_RGBA: Rgba = (0.25, 0.55, 0.35, 1.0)
WHEEL_RGBA: Rgba = (0.08, 0.08, 0.08, 1.0)
CONTACT_RGBA: Rgba = (0.90, 0.20, 0.20, 0.5)
SITE_RGBA: Rgba = (1.0, 0.0, 0.0, 0.6)


@dataclass(frozen=True)
class Dof:
    """One actuated joint and its position servo, as written for the left side.

    `kp`/`kv` are the PD gains of the position actuator (N m/rad, N m s/rad; N/m for slides),
    `torque` its symmetric force limit, `armature` the reflected rotor inertia and `damping` the
    passive joint damping. `mirror` marks roll and yaw joints, whose right-side range is the
    negated, reversed left range (the axis is shared, the motion is mirrored).
    """

    name: str
    axis: Vec3
    range: tuple[float, float]
    torque: float
    kp: float
    kv: float
    armature: float
    damping: float
    mirror: bool = False
    slide: bool = False

    def for_side(self, side: Side | None) -> Dof:
        if side is None:
            return self
        lo, hi = self.range
        mirrored = side == "right" and self.mirror
        return dataclasses.replace(
            self, name=f"{side}_{self.name}", range=(-hi, -lo) if mirrored else (lo, hi)
        )


@dataclass(frozen=True)
class Capsule:
    start: Vec3
    end: Vec3
    radius: float
    mass: float


@dataclass(frozen=True)
class Box:
    pos: Vec3
    half: Vec3
    mass: float


@dataclass(frozen=True)
class Sphere:
    pos: Vec3
    radius: float
    mass: float


Shape = Capsule | Box | Sphere


@dataclass(frozen=True)
class Link:
    """A body of a limb: its origin in the parent frame, its joint (if any) and its shapes."""

    body: str
    pos: Vec3
    dof: Dof | None
    shapes: tuple[Shape, ...]


@dataclass(frozen=True)
class Sole:
    """A flat foot: a visual slab and four collision spheres whose bottoms lie on the sole plane.

    Coordinates are in the last leg body's frame; `z` is the sole plane (below the ankle).
    """

    back: float
    front: float
    half_width: float
    z: float
    radius: float
    thickness: float
    mass: float


@dataclass(frozen=True)
class Gripper:
    """A two-finger hand (thumb + index) closing across the palm, with a touch pad per finger.

    The hand points along +x of the wrist body. Each finger hinges about z at the palm front, at
    y = -spread (thumb) or +spread (index) on the left hand; positive angles close both fingers.
    """

    palm_length: float
    palm_half_width: float
    palm_half_height: float
    palm_mass: float
    finger_length: float
    finger_radius: float
    finger_mass: float
    spread: float
    dof: Dof  # template for both fingers: range, gains, limits; name and axis are set per finger


def _mirror(v: Vec3, sign: float) -> Vec3:
    return (v[0], sign * v[1], v[2])


def sign_of(side: Side | None) -> float:
    return -1.0 if side == "right" else 1.0


def add_shape(body: mujoco.MjsBody, shape: Shape, rgba: Rgba, sign: float = 1.0) -> None:
    """Adds one visual, massive, non-colliding geom."""
    common = dict(rgba=rgba, group=VISUAL_GROUP, contype=0, conaffinity=0, mass=shape.mass)
    if isinstance(shape, Capsule):
        fromto = (*_mirror(shape.start, sign), *_mirror(shape.end, sign))
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=fromto, size=(shape.radius, 0, 0), **common
        )
    elif isinstance(shape, Box):
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=_mirror(shape.pos, sign),
            size=shape.half,
            **common,
        )
    else:
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            pos=_mirror(shape.pos, sign),
            size=(shape.radius, 0, 0),
            **common,
        )


def add_dof(spec: mujoco.MjSpec, body: mujoco.MjsBody, dof: Dof) -> str:
    """Adds the joint and its position servo (named as the joint); returns the joint name."""
    body.add_joint(
        name=dof.name,
        type=mujoco.mjtJoint.mjJNT_SLIDE if dof.slide else mujoco.mjtJoint.mjJNT_HINGE,
        axis=dof.axis,
        range=dof.range,
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        armature=dof.armature,
        damping=dof.damping,
    )
    actuator = spec.add_actuator(
        name=dof.name,
        target=dof.name,
        trntype=mujoco.mjtTrn.mjTRN_JOINT,
        ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        ctrlrange=dof.range,
        forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        forcerange=(-dof.torque, dof.torque),
    )
    actuator.set_to_position(kp=dof.kp, kv=dof.kv)
    return dof.name


def add_velocity_servo(
    spec: mujoco.MjSpec, joint: str, kv: float, speed: float, force: float
) -> None:
    """A velocity actuator named as its joint: ctrl is the target speed, |ctrl| <= speed."""
    actuator = spec.add_actuator(
        name=joint,
        target=joint,
        trntype=mujoco.mjtTrn.mjTRN_JOINT,
        ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        ctrlrange=(-speed, speed),
        forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        forcerange=(-force, force),
    )
    actuator.set_to_velocity(kv=kv)


def add_limb(
    spec: mujoco.MjSpec,
    parent: mujoco.MjsBody,
    links: Sequence[Link],
    side: Side | None,
    rgba: Rgba,
) -> tuple[mujoco.MjsBody, tuple[str, ...]]:
    """Adds a serial chain of links; returns its last body and its joint names in chain order."""
    sign = sign_of(side)
    body, joints = parent, []
    for link in links:
        name = link.body if side is None else f"{side}_{link.body}"
        body = body.add_body(name=name, pos=_mirror(link.pos, sign))
        if link.dof is not None:
            joints.append(add_dof(spec, body, link.dof.for_side(side)))
        for shape in link.shapes:
            add_shape(body, shape, rgba, sign)
    return body, tuple(joints)


def add_site(body: mujoco.MjsBody, name: str, pos: Vec3, size: float = 0.01) -> None:
    body.add_site(name=name, pos=pos, size=(size, 0, 0), rgba=SITE_RGBA, group=SITE_GROUP)


def add_sole(body: mujoco.MjsBody, side: Side, sole: Sole) -> tuple[str, ...]:
    """Adds the foot slab, the `<side>_foot` site and four sole spheres; returns their names."""
    sign = sign_of(side)
    centre_x = 0.5 * (sole.back + sole.front)
    add_shape(
        body,
        Box(
            pos=(centre_x, 0.0, sole.z + 0.5 * sole.thickness),
            half=(
                0.5 * (sole.front - sole.back),
                sole.half_width + sole.radius,
                0.5 * sole.thickness,
            ),
            mass=sole.mass,
        ),
        FOOT_RGBA,
    )
    add_site(body, f"{side}_foot", (centre_x, 0.0, sole.z))
    names = []
    corners = [(x, y) for x in (sole.back, sole.front) for y in (-sole.half_width, sole.half_width)]
    for i, (x, y) in enumerate(corners):
        name = f"{side}_foot_{i}"
        body.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            pos=(x, sign * y, sole.z + sole.radius),
            size=(sole.radius, 0, 0),
            rgba=CONTACT_RGBA,
            group=COLLISION_GROUP,
            contype=0,
            conaffinity=0,
        )
        names.append(name)
    return tuple(names)


def add_gripper(
    spec: mujoco.MjSpec, wrist: mujoco.MjsBody, side: Side, grip: Gripper
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Adds palm, thumb and index finger to `wrist`; returns (joint names, touch sensor names).

    Finger geoms are named `<side>_hand_thumb` / `<side>_hand_index` so that a task can pair them
    with objects; without such pairs the touch sensors read zero (only the floor pairs exist).
    The `<side>_hand` site is the grasp point between the fingertips.
    """
    sign = sign_of(side)
    add_shape(
        wrist,
        Box(
            pos=(0.5 * grip.palm_length, 0.0, 0.0),
            half=(0.5 * grip.palm_length, grip.palm_half_width, grip.palm_half_height),
            mass=grip.palm_mass,
        ),
        HAND_RGBA,
    )
    add_site(wrist, f"{side}_hand", (grip.palm_length + 0.75 * grip.finger_length, 0.0, 0.0))
    joints, touches = [], []
    # The thumb sits on the -y side of the left hand; closing turns a fingertip towards y = 0.
    for i, (finger, y_sign) in enumerate((("thumb", -1.0), ("index", 1.0))):
        y = y_sign * sign * grip.spread
        body = wrist.add_body(name=f"{side}_hand_{finger}_link", pos=(grip.palm_length, y, 0.0))
        closing_axis = (0.0, 0.0, -y_sign * sign)
        joints.append(
            add_dof(
                spec,
                body,
                dataclasses.replace(
                    grip.dof, name=f"{side}_hand_{finger}_0_joint", axis=closing_axis
                ),
            )
        )
        body.add_geom(
            name=f"{side}_hand_{finger}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=(0, 0, 0, grip.finger_length, 0, 0),
            size=(grip.finger_radius, 0, 0),
            mass=grip.finger_mass,
            rgba=HAND_RGBA,
            group=VISUAL_GROUP,
            contype=0,
            conaffinity=0,
        )
        # The pad covers the inner face of the distal three quarters of the finger, tip included;
        # a touch sensor sums the normal forces of contacts whose point lies inside it.
        pad = f"{side}_hand_pad_{i}"
        start, end = 0.25 * grip.finger_length, grip.finger_length + grip.finger_radius
        inward = -y_sign * sign * 0.5 * grip.finger_radius
        body.add_site(
            name=pad,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=(0.5 * (start + end), inward, 0.0),
            size=(0.5 * (end - start), grip.finger_radius, 1.2 * grip.finger_radius),
            rgba=SITE_RGBA,
            group=SITE_GROUP,
        )
        touch = f"{side}_hand_touch_{i}"
        spec.add_sensor(
            name=touch,
            type=mujoco.mjtSensor.mjSENS_TOUCH,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname=pad,
        )
        touches.append(touch)
    return tuple(joints), tuple(touches)


def add_imu(spec: mujoco.MjSpec, body: mujoco.MjsBody, pos: Vec3) -> None:
    """Adds the `imu` site with its gyro, orientation and accelerometer sensors."""
    add_site(body, "imu", pos)
    for name, kind in (
        ("imu_gyro", mujoco.mjtSensor.mjSENS_GYRO),
        ("imu_quat", mujoco.mjtSensor.mjSENS_FRAMEQUAT),
        ("imu_acc", mujoco.mjtSensor.mjSENS_ACCELEROMETER),
    ):
        spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu")


# A MuJoCo camera looks along its -z axis with +y up; this quaternion turns that into looking
# along the body's +x with +z up (camera x = body -y, camera y = body +z, camera z = body -x).
FORWARD_CAMERA_QUAT = (0.5, 0.5, -0.5, -0.5)


def add_head_camera(body: mujoco.MjsBody, pos: Vec3, fovy: float = 80.0) -> None:
    """Adds the forward-looking `head_camera` camera and site (same pose) at `pos` on `body`."""
    body.add_camera(name="head_camera", pos=pos, quat=FORWARD_CAMERA_QUAT, fovy=fovy)
    body.add_site(
        name="head_camera",
        pos=pos,
        quat=FORWARD_CAMERA_QUAT,
        size=(0.01, 0, 0),
        rgba=SITE_RGBA,
        group=SITE_GROUP,
    )
