"""Task scenes: props, tables and mannequins added to a robot's ``MjSpec``, compiled once.

A task scene is the robot's own scene spec (floor, light, robot, ``stand`` key) plus what the task
adds. Everything added is named, so the task resolves ids from the compiled model by name.

Kinds of things a task adds, and why each is built the way it is:

* **Fixed props** (tables, cups, bins, the target marker): *mocap* bodies. Their pose is
  randomised per episode by writing ``mocap_pos`` in ``mjx.Data``, costs no degree of freedom,
  and objects still collide with their geoms.
* **Loose objects** (blocks, bottle, boxes): bodies with a free joint and explicit contact pairs
  against the surfaces they may rest on (``add_pairs``). Every robot geom has contype =
  conaffinity = 0, so only the pairs a task lists ever collide; keeping them few keeps MJX cheap.
  Shapes are boxes, spheres and capsules (MJX has no cylinder-box collision); a can is a capsule
  with a weighted bottom (``add_object``), so that it stands.
* **Mannequins and carts**: a mocap root (moved by the task script) with unactuated hinge arms
  (shoulder pitch, shoulder roll, elbow). The script writes the arm angles into ``qpos`` every
  control step; heavy joint damping keeps the arms from sagging in between. They never collide.
* **Kinematic base anchor** (legged robots): a mocap body welded to the floating base, so that
  the scripted experts can move, turn and lower the robot before trained whole-body controllers
  exist. The weld starts inactive unless the task config turns kinematic locomotion on.

Prop geoms are in group 0 (rendered by the head camera), never group 3 (the robots' colliders).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import mujoco
import numpy as np

from hexjax.embodiment.registry import robot_spec
from hexjax.embodiment.robot import Embodiment
from hexjax.errors import RobotModelError

G = mujoco.mjtGeom
PROP_GROUP = 0
CAN_BALLAST = 0.8  # share of a can's mass in its weighted bottom
ANCHOR_BODY = "base_anchor"
ANCHOR_WELD = "base_anchor_weld"
MANNEQUIN_JOINTS = ("shoulder_pitch", "shoulder_roll", "elbow")
PROP_FRICTION = (1.0, 0.005, 0.0001)

SKIN_RGBA = (0.85, 0.68, 0.55, 1.0)
SHIRT_RGBA = (0.20, 0.55, 0.45, 1.0)
TROUSERS_RGBA = (0.20, 0.22, 0.35, 1.0)
TABLE_RGBA = (0.55, 0.40, 0.25, 1.0)


def base_embodiment(name: str) -> Embodiment:
    from hexjax import embodiment

    return embodiment.load(name)


# --- adding things ---------------------------------------------------------------------------
def add_fixed_box(
    spec: mujoco.MjSpec, name: str, pos, half, rgba, *, visual_only: bool = False
) -> None:
    """A mocap body with one box geom named ``name`` (a table top, a cup, a bin floor...)."""
    body = spec.worldbody.add_body(name=name, pos=pos, mocap=True)
    body.add_geom(
        name=name, type=G.mjGEOM_BOX, size=half, rgba=rgba, group=PROP_GROUP,
        contype=0, conaffinity=0, mass=0.0 if visual_only else 1.0,
    )  # fmt: skip


def add_table(spec: mujoco.MjSpec, name: str, pos, top_half, height: float) -> None:
    """A table: a mocap top (geom ``name``, collides through pairs) and a visual leg."""
    top_z = height - top_half[2]
    body = spec.worldbody.add_body(name=name, pos=(pos[0], pos[1], top_z), mocap=True)
    body.add_geom(
        name=name, type=G.mjGEOM_BOX, size=top_half, rgba=TABLE_RGBA, group=PROP_GROUP,
        contype=0, conaffinity=0,
    )  # fmt: skip
    leg = 0.5 * (height - 2 * top_half[2])
    if leg > 0:
        body.add_geom(
            type=G.mjGEOM_BOX, size=(0.04, 0.04, leg), pos=(0, 0, -top_half[2] - leg),
            rgba=TABLE_RGBA, group=PROP_GROUP, contype=0, conaffinity=0,
        )  # fmt: skip


def add_object(
    spec: mujoco.MjSpec, name: str, kind: str, size, pos, rgba, mass: float
) -> mujoco.MjsBody:
    """A loose object with a free joint ``<name>_free`` and one geom ``name``.

    ``kind`` is ``"box"`` (size = half extents), ``"sphere"`` (radius), ``"capsule"`` (radius,
    half length, standing upright) or ``"can"``: an upright capsule with a weighted bottom.

    A capsule standing on its rounded end is balanced on a point: its centre of mass lies above
    the centre of the bottom hemisphere, so it tips over by itself. A can puts ``CAN_BALLAST`` of
    its mass in a sphere of radius r / 2 resting in the bottom hemisphere (an explicit inertial;
    the ballast is neither a geom nor seen), which brings the centre of mass below that centre:
    tipped a little, it rights itself, like a weighted bottle. This needs a half length below
    twice the radius.
    """
    types = {
        "box": G.mjGEOM_BOX, "sphere": G.mjGEOM_SPHERE, "capsule": G.mjGEOM_CAPSULE,
        "can": G.mjGEOM_CAPSULE,
    }  # fmt: skip
    if kind not in types:
        raise RobotModelError(f"object kind {kind!r}: use one of {sorted(types)}")
    size = tuple(size) + (0.0,) * (3 - len(size))
    if kind == "can" and not size[1] < 2 * size[0]:
        raise RobotModelError(
            f"can {name!r}: half length {size[1]} must be below twice the radius {size[0]} for "
            "the weighted bottom to keep it upright; use kind 'capsule' for a taller object"
        )
    body = spec.worldbody.add_body(name=name, pos=pos)
    body.add_freejoint(name=f"{name}_free")
    body.add_geom(
        name=name, type=types[kind], size=size, rgba=rgba, group=PROP_GROUP, mass=mass,
        contype=0, conaffinity=0, friction=PROP_FRICTION,
    )  # fmt: skip
    if kind == "can":
        body.explicitinertial = True
        body.mass, body.ipos, body.iquat, body.inertia = _weighted_inertial(size, mass)
    return body


def _weighted_inertial(size, mass: float):
    """Mass, centre, principal frame and inertia of a capsule of ``(1 - CAN_BALLAST) * mass``
    with a ``CAN_BALLAST * mass`` sphere low in its bottom hemisphere (MuJoCo composes them)."""
    radius, half = size[0], size[1]
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body()
    body.add_freejoint()
    body.add_geom(type=G.mjGEOM_CAPSULE, size=size, mass=(1 - CAN_BALLAST) * mass)
    body.add_geom(
        type=G.mjGEOM_SPHERE, size=(0.5 * radius, 0, 0), pos=(0, 0, -half - 0.5 * radius),
        mass=CAN_BALLAST * mass,
    )  # fmt: skip
    m = spec.compile()
    return (
        float(m.body_mass[1]),
        m.body_ipos[1].copy(),
        m.body_iquat[1].copy(),
        m.body_inertia[1].copy(),
    )


def _open_box(body, name: str, half, wall: float, rgba, floor_z: float, walls_z: float,
              floor: dict | None = None, walls: dict | None = None) -> None:  # fmt: skip
    """A floor geom ``name`` (half height ``wall``) and four visual walls on ``body``."""
    hx, hy, hz = half
    common = dict(group=PROP_GROUP, rgba=rgba, contype=0, conaffinity=0)
    body.add_geom(
        name=name, type=G.mjGEOM_BOX, size=(hx, hy, wall), pos=(0, 0, floor_z), **common,
        **(floor or {}),
    )  # fmt: skip
    for sx, sy, size in (
        (1, 0, (wall, hy, hz)), (-1, 0, (wall, hy, hz)), (0, 1, (hx, wall, hz)),
        (0, -1, (hx, wall, hz)),
    ):  # fmt: skip
        body.add_geom(
            type=G.mjGEOM_BOX, size=size, pos=(sx * (hx - wall), sy * (hy - wall), walls_z),
            **common, **(walls or {}),
        )  # fmt: skip


def add_box_container(spec: mujoco.MjSpec, name: str, pos, half, wall: float, rgba) -> None:
    """An open box as a mocap body: a floor geom ``name`` (collides) and four visual walls; the
    body origin is the floor's centre."""
    body = spec.worldbody.add_body(name=name, pos=pos, mocap=True)
    _open_box(body, name, half, wall, rgba, floor_z=0.0, walls_z=half[2])


def add_loose_box(spec: mujoco.MjSpec, name: str, pos, half, wall: float, rgba, mass: float):
    """An open box with a free joint ``<name>_free``; the body origin is the box's centre.

    Geom ``name`` is the floor (give it contact pairs); the walls are visual, with mass, so the
    box has a box-like inertia. A two-hand grasp takes it by its +-y side walls at mid-height.
    """
    body = spec.worldbody.add_body(name=name, pos=pos)
    body.add_freejoint(name=f"{name}_free")
    floor = dict(mass=0.5 * mass, friction=PROP_FRICTION)
    _open_box(body, name, half, wall, rgba, floor_z=wall - half[2], walls_z=0.0, floor=floor,
              walls=dict(mass=0.125 * mass))  # fmt: skip


def add_mannequin(spec: mujoco.MjSpec, name: str, pos, yaw: float, shirt=SHIRT_RGBA) -> None:
    """A 1.7 m person: mocap root ``name`` (feet at its origin) and two 3-joint arms.

    Joints ``<name>_<side>_<joint>`` for joint in MANNEQUIN_JOINTS. Zero pose: arms hanging.
    Shoulder pitch > 0 raises an arm forward, shoulder roll > 0 raises it sideways (outwards on
    either side), elbow > 0 bends it. The mannequin faces its +x axis (yaw about z).
    """
    root = spec.worldbody.add_body(
        name=name, pos=pos, quat=(np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)), mocap=True
    )
    common = dict(group=PROP_GROUP, contype=0, conaffinity=0)
    for y in (0.09, -0.09):
        root.add_geom(
            type=G.mjGEOM_CAPSULE, fromto=(0, y, 0.05, 0, y, 0.85), size=(0.06, 0, 0),
            rgba=TROUSERS_RGBA, **common,
        )  # fmt: skip
    root.add_geom(
        type=G.mjGEOM_BOX, pos=(0, 0, 1.15), size=(0.11, 0.19, 0.30), rgba=shirt, **common
    )
    root.add_geom(
        type=G.mjGEOM_SPHERE, pos=(0, 0, 1.58), size=(0.11, 0, 0), rgba=SKIN_RGBA, **common
    )
    for side, sign in (("left", 1.0), ("right", -1.0)):
        pitch = root.add_body(name=f"{name}_{side}_upper_arm", pos=(0, sign * 0.25, 1.40))
        axes = {"shoulder_pitch": (0, -1, 0), "shoulder_roll": (sign, 0, 0)}
        for joint, axis in axes.items():
            pitch.add_joint(
                name=f"{name}_{side}_{joint}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis,
                damping=50.0, armature=0.5,
            )  # fmt: skip
        pitch.add_geom(
            type=G.mjGEOM_CAPSULE, fromto=(0, 0, 0, 0, 0, -0.28), size=(0.045, 0, 0),
            rgba=shirt, mass=0.5, **common,
        )  # fmt: skip
        fore = pitch.add_body(name=f"{name}_{side}_forearm", pos=(0, 0, -0.28))
        fore.add_joint(
            name=f"{name}_{side}_elbow", type=mujoco.mjtJoint.mjJNT_HINGE, axis=(0, -1, 0),
            damping=50.0, armature=0.5,
        )  # fmt: skip
        fore.add_geom(
            type=G.mjGEOM_CAPSULE, fromto=(0, 0, 0, 0, 0, -0.30), size=(0.04, 0, 0),
            rgba=SKIN_RGBA, mass=0.4, **common,
        )  # fmt: skip


def add_cart(spec: mujoco.MjSpec, name: str, pos) -> None:
    """A push cart (mocap, visual only) 0.9 m tall."""
    body = spec.worldbody.add_body(name=name, pos=pos, mocap=True)
    common = dict(group=PROP_GROUP, contype=0, conaffinity=0)
    body.add_geom(type=G.mjGEOM_BOX, pos=(0, 0, 0.5), size=(0.35, 0.25, 0.3),
                  rgba=(0.7, 0.1, 0.1, 1), **common)  # fmt: skip
    body.add_geom(type=G.mjGEOM_BOX, pos=(0, 0, 0.12), size=(0.3, 0.2, 0.08),
                  rgba=(0.1, 0.1, 0.1, 1), **common)  # fmt: skip


def add_pairs(spec: mujoco.MjSpec, geoms_a: Iterable[str], geoms_b: Iterable[str]) -> None:
    """Contact pairs between every geom of ``geoms_a`` and every geom of ``geoms_b``."""
    geoms_b = tuple(geoms_b)
    for a in geoms_a:
        for b in geoms_b:
            spec.add_pair(name=f"{a}__{b}", geomname1=a, geomname2=b, condim=3)


def add_base_anchor(spec: mujoco.MjSpec) -> bool:
    """Weld the floating base to a mocap anchor (inactive); False for fixed-base robots."""
    free = [j for j in spec.joints if j.name == "floating_base"]  # the robot's, not a prop's
    if not free:
        return False
    base_body = free[0].parent
    spec.worldbody.add_body(name=ANCHOR_BODY, pos=base_body.pos, quat=base_body.quat, mocap=True)
    data = np.zeros(mujoco.mjNEQDATA)
    data[6] = 1.0  # relpose quaternion: identity (the base sits exactly on the anchor)
    data[10] = 1.0  # torque scale
    spec.add_equality(
        name=ANCHOR_WELD, type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1=base_body.name, name2=ANCHOR_BODY, data=data, active=False, solref=(0.01, 1.0),
    )  # fmt: skip
    return True


# --- compiling ------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Scene:
    """A compiled task scene: the composite embodiment and the names the task added."""

    embodiment: Embodiment
    robot: str  # registry name of the robot the scene was built on
    has_anchor: bool


def compose(robot: str, add: Callable[[mujoco.MjSpec], None], tag: str) -> Scene:
    """Builds ``robot``'s spec, lets ``add`` put the task in it, and compiles the composite.

    The ``stand`` keyframe is rebuilt for the larger model: the robot's entries are its own stand
    pose (the robot's joints come first in the tree, which is checked), the task's joints start at
    their reference pose (loose objects where ``add`` put them).
    """
    base = base_embodiment(robot)
    spec = robot_spec(robot)
    key = spec.key("stand")
    robot_qpos, robot_ctrl = np.array(key.qpos), np.array(key.ctrl)
    spec.delete(key)
    add(spec)
    has_anchor = add_base_anchor(spec)
    model = spec.compile()
    nq = base.mj_model.nq
    for joint in base.joint_names:
        composite = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)]
        if composite != base.qpos_adr([joint])[0]:
            raise RobotModelError(
                f"task scene for {robot}: joint {joint} moved in qpos; add task bodies after the "
                "robot (spec.worldbody.add_body appends)"
            )
    qpos = model.qpos0.copy()
    qpos[:nq] = robot_qpos
    spec.add_key(name="stand", qpos=qpos, ctrl=robot_ctrl)
    spec.modelname = f"{spec.modelname}_{tag}"
    # The robot's own description (parts, sites, sensors) on the composite model.
    emb = dataclasses.replace(base, source=f"{base.source}+task:{tag}", mj_model=spec.compile())
    return Scene(embodiment=emb, robot=robot, has_anchor=has_anchor)


def body_id(model: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if i < 0:
        raise RobotModelError(f"task scene has no body {name!r}")
    return i


def mocap_id(model: mujoco.MjModel, name: str) -> int:
    i = int(model.body_mocapid[body_id(model, name)])
    if i < 0:
        raise RobotModelError(f"body {name!r} is not a mocap body")
    return i


def free_qpos_adr(model: mujoco.MjModel, body: str) -> tuple[int, int]:
    """(qpos address, dof address) of a loose object's free joint."""
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{body}_free")
    if j < 0:
        raise RobotModelError(f"task scene has no loose object {body!r}")
    return int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])


def joint_qpos_adr(model: mujoco.MjModel, names: Iterable[str]) -> np.ndarray:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
    if min(ids) < 0:
        raise RobotModelError(f"task scene lacks one of the joints {list(names)}")
    return model.jnt_qposadr[ids].astype(np.int32)
