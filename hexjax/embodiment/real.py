"""Real robots (Unitree G1, H1, H1-2) converted to MJX-ready embodiments.

Each robot is described by names and numbers only (``RealRobot``); ``build_spec`` applies the same
conversion to all of them:

1. every geom becomes a visual (mesh collisions off; H1's duplicated collision meshes are removed,
   which is also what makes H1 pass ``mjx.put_model``: MJX has no cylinder-mesh collision);
2. four sphere colliders per sole, measured from the foot mesh, collide with a floor plane through
   explicit pairs (feet-only contacts, as MuJoCo Playground does for G1), and so does one sphere
   per knee, which the half-kneel rests on;
3. the torque motors are replaced by PD position actuators with the gains below;
4. hand, foot, torso, IMU and head-camera sites, a forward-looking head camera, IMU sensors;
5. MJX solver options and a ``stand`` keyframe whose soles touch the floor.

Arm gains and standing poses follow the values public training code uses for these robots
(unitree_rl_gym, MuJoCo Playground); torque limits are the models' own. Leg and torso gains are
2-3x those values (ankles 6-12x): with the public values a PD-held stance is statically unstable
(the ankle stiffness is below the m g h of the body as an inverted pendulum) and the robot tips over
within a second, while hexjax requires every embodiment to hold its stand keyframe under PD alone,
so that reference-state initialisation, pushes and the controllers start from a sane baseline.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from hexjax.embodiment import mjcf
from hexjax.errors import RobotModelError

_SIDES = ("left", "right")


@dataclass(frozen=True)
class RealRobot:
    """Everything robot-specific about converting one real robot; names, never ids."""

    name: str
    description: str
    local_file: str  # path under a models folder ($HEXJAX_ROBOTS), e.g. "unitree/g1/g1_29dof.xml"
    menagerie: tuple[str, str] | None  # (menagerie robot, entry point), or None if not shipped
    parts: dict[str, tuple[str, ...]]
    foot_bodies: dict[str, str]  # side -> body
    hand_bodies: dict[str, str]  # side -> body
    torso_body: str
    imu_body: str
    gains: tuple[tuple[str, float, float], ...]  # (joint regex, kp, kd), first match wins
    stand: tuple[tuple[str, float], ...] = ()  # (joint regex, angle) for the stand keyframe
    drop_bodies: tuple[str, ...] = ()
    camera_tilt: float = 0.5  # rad below the horizon
    ankle_pitch: str = r"ankle_pitch|ankle_joint"  # joints leaned to centre the stance
    extra: dict = field(default_factory=dict)


def _arm(side: str, wrist: bool) -> tuple[str, ...]:
    joints = [f"{side}_shoulder_{a}_joint" for a in ("pitch", "roll", "yaw")] + [
        f"{side}_elbow_joint"
    ]
    if wrist:
        joints += [f"{side}_wrist_{a}_joint" for a in ("roll", "pitch", "yaw")]
    return tuple(joints)


def _legs(order: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    return {f"{s}_leg": tuple(f"{s}_{j}_joint" for j in order) for s in _SIDES}


G1 = RealRobot(
    name="g1",
    description="Unitree G1, 29 DoF (rubber hands, no head joints)",
    local_file="unitree/g1/g1_29dof.xml",
    menagerie=("unitree_g1", "g1"),
    parts={
        **_legs(("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")),
        "waist": ("waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint"),
        "left_arm": _arm("left", wrist=True),
        "right_arm": _arm("right", wrist=True),
    },
    foot_bodies={s: f"{s}_ankle_roll_link" for s in _SIDES},
    hand_bodies={s: f"{s}_wrist_yaw_link" for s in _SIDES},
    torso_body="torso_link",
    imu_body="pelvis",
    gains=(
        (r"hip_", 200.0, 4.0),
        (r"knee", 300.0, 8.0),
        (r"ankle", 240.0, 12.0),
        (r"waist", 300.0, 8.0),
        (r"shoulder|elbow", 50.0, 1.5),
        (r"wrist", 20.0, 0.5),
    ),
    stand=(
        (r"hip_pitch", -0.312),
        (r"knee", 0.669),
        (r"ankle_pitch", -0.363),
        (r"left_shoulder_roll", 0.2),
        (r"right_shoulder_roll", -0.2),
        (r"shoulder_pitch", 0.2),
        (r"elbow", 0.9),
    ),
)

H1 = RealRobot(
    name="h1",
    description="Unitree H1 (handless, 4-DoF arms, 5-DoF legs, 1-DoF torso)",
    local_file="unitree/h1/h1.xml",
    menagerie=("unitree_h1", "h1"),
    parts={
        **_legs(("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle")),
        "waist": ("torso_joint",),
        "left_arm": _arm("left", wrist=False),
        "right_arm": _arm("right", wrist=False),
    },
    foot_bodies={s: f"{s}_ankle_link" for s in _SIDES},
    hand_bodies={s: f"{s}_elbow_link_ball_hand" for s in _SIDES},
    torso_body="torso_link",
    imu_body="pelvis",
    gains=(
        (r"hip_", 450.0, 6.0),
        (r"knee", 600.0, 12.0),
        (r"ankle", 480.0, 24.0),
        (r"torso", 900.0, 18.0),
        (r"shoulder|elbow", 100.0, 2.0),
    ),
    stand=(
        (r"hip_pitch", -0.4),
        (r"knee", 0.8),
        (r"ankle", -0.4),
        (r"left_shoulder_roll", 0.2),
        (r"right_shoulder_roll", -0.2),
        (r"elbow", 0.8),
    ),
    drop_bodies=("not_use_body",),
)

H1_2 = RealRobot(
    name="h1_2",
    description="Unitree H1-2 (handless, 7-DoF arms, 6-DoF legs, 1-DoF torso)",
    local_file="unitree/h1_2/h1_2_handless.xml",
    menagerie=None,
    parts={
        **_legs(("hip_yaw", "hip_pitch", "hip_roll", "knee", "ankle_pitch", "ankle_roll")),
        "waist": ("torso_joint",),
        "left_arm": _arm("left", wrist=True),
        "right_arm": _arm("right", wrist=True),
    },
    foot_bodies={s: f"{s}_ankle_roll_link" for s in _SIDES},
    hand_bodies={s: f"{s}_wrist_yaw_link" for s in _SIDES},
    torso_body="torso_link",
    imu_body="pelvis",
    gains=(
        (r"hip_", 600.0, 7.5),
        (r"knee", 900.0, 12.0),
        (r"ankle", 480.0, 24.0),
        (r"torso", 600.0, 15.0),
        (r"shoulder", 100.0, 2.0),
        (r"elbow", 50.0, 1.0),
        (r"wrist", 20.0, 0.5),
    ),
    stand=(
        (r"hip_pitch", -0.4),
        (r"knee", 0.8),
        (r"ankle_pitch", -0.4),
        (r"left_shoulder_roll", 0.2),
        (r"right_shoulder_roll", -0.2),
        (r"elbow", 0.8),
    ),
)

REAL_ROBOTS: dict[str, RealRobot] = {r.name: r for r in (G1, H1, H1_2)}


def _first_match(rules, joint: str, what: str):
    for pattern, *values in rules:
        if re.search(pattern, joint):
            return values
    raise RobotModelError(
        f"no {what} rule matches joint {joint!r}; add one to the robot's description"
    )


def _mesh_points(model: mujoco.MjModel, body: str) -> np.ndarray:
    """All mesh vertices of a body, in the body's frame. (N, 3)"""
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if bid < 0:
        raise RobotModelError(f"body {body!r} not found in the robot model")
    pts = mjcf.body_mesh_points(model, bid)
    return np.zeros((1, 3)) if pts is None else np.concatenate([np.zeros((1, 3)), pts])


def _torque_limits(spec: mujoco.MjSpec, joints) -> dict[str, float]:
    """The joint's actuatorfrcrange, else the ctrlrange of the motor that drives it."""
    motors = {a.target: a for a in spec.actuators}
    limits = {}
    for name in joints:
        lim = float(np.max(np.abs(spec.joint(name).actfrcrange)))
        if lim == 0.0 and name in motors:
            lim = float(np.max(np.abs(motors[name].ctrlrange)))
        if lim == 0.0:
            raise RobotModelError(f"no torque limit found for joint {name!r}")
        limits[name] = lim
    return limits


def _add_knee(spec: mujoco.MjSpec, original: mujoco.MjModel, robot: RealRobot, side: str) -> str:
    """The ``<side>_knee`` sphere collider: at the knee joint, as large as the kneecap reaches."""
    knees = [j for j in robot.parts[f"{side}_leg"] if "knee" in j]
    if len(knees) != 1:
        raise RobotModelError(f"{robot.name}: the {side} leg needs one '*knee*' joint, got {knees}")
    jid = mujoco.mj_name2id(original, mujoco.mjtObj.mjOBJ_JOINT, knees[0])
    if jid < 0:
        raise RobotModelError(f"{robot.name}: joint {knees[0]!r} not found in the robot model")
    body = original.body(original.jnt_bodyid[jid]).name
    radius = mjcf.knee_radius(original, jid)
    return mjcf.add_knee_sphere(spec, body, f"{side}_knee", radius, original.jnt_pos[jid])


def build_spec(robot: RealRobot, xml_path: Path) -> mujoco.MjSpec:
    """The MJX-ready scene spec of a real robot, from its (robot-only) MJCF file."""
    try:
        spec = mujoco.MjSpec.from_file(str(xml_path))
        original = spec.copy().compile()
    except Exception as err:  # mujoco raises ValueError with the parser's message
        raise RobotModelError(
            f"could not parse robot model {xml_path}: {err}. Check that the file is an intact MJCF "
            "file with its meshes beside it, or point HEXJAX_ROBOTS at a complete models folder."
        ) from err
    for body in robot.drop_bodies:
        if spec.body(body) is not None:
            spec.delete(spec.body(body))
    mjcf.delete_collision_duplicates(spec)
    mjcf.disable_all_collisions(spec)
    for key in list(spec.keys):
        spec.delete(key)
    free = next(j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_FREE)
    free.name = "floating_base"

    joints = [j for part in robot.parts.values() for j in part]
    gains = {j: tuple(_first_match(robot.gains, j, "gain")) for j in joints}
    mjcf.replace_actuators_with_pd(spec, joints, gains, _torque_limits(spec, joints))

    mjcf.add_floor(spec)
    feet, knees = [], []
    for side in _SIDES:
        feet += mjcf.add_foot_spheres(spec, original, robot.foot_bodies[side], f"{side}_foot")
        sole = _mesh_points(original, robot.foot_bodies[side])
        spec.body(robot.foot_bodies[side]).add_site(
            name=f"{side}_foot", pos=[*sole[:, :2].mean(0), sole[:, 2].min()]
        )
        hand = _mesh_points(original, robot.hand_bodies[side])
        tip = hand[np.argmax(np.linalg.norm(hand, axis=1))]
        palm = tip * max(0.0, 1.0 - 0.05 / max(np.linalg.norm(tip), 1e-6))
        spec.body(robot.hand_bodies[side]).add_site(name=f"{side}_hand", pos=palm)
        knees.append(_add_knee(spec, original, robot, side))
    mjcf.add_floor_pairs(spec, feet + knees)

    torso = spec.body(robot.torso_body)
    torso.add_site(name="torso", pos=[0, 0, 0])
    top = _mesh_points(original, robot.torso_body)
    head = [top[:, 0].max() * 0.5, 0.0, top[:, 2].max() - 0.08]
    tilt = robot.camera_tilt
    torso.add_site(name="head_camera", pos=head)
    torso.add_camera(
        name="head_camera",
        pos=head,
        xyaxes=[0, -1, 0, np.sin(tilt), 0, np.cos(tilt)],
        fovy=80.0,
    )
    for site in list(spec.sites):
        if site.name == "imu":
            spec.delete(site)
    spec.body(robot.imu_body).add_site(name="imu", pos=[0, 0, 0])
    mjcf.add_imu_sensors(spec, "imu")
    mjcf.set_mjx_options(spec)

    model = spec.compile()
    qpos = model.qpos0.copy()
    for name in joints:
        (angle,) = next(([a] for p, a in robot.stand if re.search(p, name)), [0.0])
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        lo, hi = model.jnt_range[jid]
        qpos[model.jnt_qposadr[jid]] = np.clip(angle, lo, hi)
    qpos[2] = 1.5
    ankles = [j for j in joints if re.search(robot.ankle_pitch, j)]
    qpos = mjcf.centre_com_over_feet(model, qpos, feet, ankles)
    qpos[2] = mjcf.standing_base_height(model, qpos, feet)
    ctrl = np.array([qpos[model.jnt_qposadr[model.actuator_trnid[i, 0]]] for i in range(model.nu)])
    spec.add_key(name="stand", qpos=qpos, ctrl=ctrl)
    return spec
