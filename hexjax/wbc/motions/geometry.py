"""What the motion planners need to know about a legged robot, measured in its ``stand`` pose.

Everything is found from names (the embodiment's leg parts, foot sites and the feet's floor
contact pairs) and joint axes, never from ids: the knee is the leg joint named ``*knee*``, the
ankle is the joint after it, the hip pitch is the last joint before the knee whose axis points
sideways. Lengths are sagittal (x-z) distances between joint anchors, which is what limits how far
a foot can be from the hip. The world frame of the stand pose is the planning frame: its origin
is under the pelvis and its x axis is the pelvis heading. A foot site's x axis is the foot's
forward (heel-to-toe) axis; the ankle roll is the joint after the knee whose axis lies along it,
if the leg has one (h1's and tall's legs do not, which leaves their soles' roll to the hip).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import mujoco
import numpy as np

from hexjax.embodiment.robot import Embodiment
from hexjax.errors import RobotModelError

SIDES = ("left", "right")


@dataclass(frozen=True, eq=False)
class LegGeometry:
    """One leg in the stand pose (positions in the stand world frame, metres)."""

    side: str
    joints: tuple[str, ...]
    foot_site: str
    chain_bodies: tuple[str, ...]  # body of each leg joint, hip to ankle
    knee_body: str
    sole_geoms: tuple[str, ...]  # the foot's floor-contact geoms
    toe_geoms: tuple[str, ...]  # the two front-most sole geoms
    foot_pos: np.ndarray  # (3,) sole-centre site
    foot_rot: np.ndarray  # (3, 3)
    hip_pos: np.ndarray  # (3,) hip-pitch anchor
    knee_pos: np.ndarray  # (3,) knee anchor
    ankle_pos: np.ndarray  # (3,) ankle anchor
    toe_pos: np.ndarray  # (3,) midpoint of the toe geoms' centres
    sole_radius: float  # radius of the sole spheres (their centres sit this high when flat)
    foot_half_width: float  # lateral half extent of the sole, sphere radius included
    foot_length: float  # heel-to-toe extent of the sole, sphere radii included
    thigh: float  # sagittal hip-pitch -> knee distance
    shin: float  # sagittal knee -> ankle distance
    knee_joint: str
    knee_bound: tuple[float, float]  # the knee range the IK may use (never fully straight)
    reach: float  # hip-pitch -> ankle distance with the knee at its least bend
    ankle_roll: str | None  # the ankle joint about the foot's forward axis (None: the leg has none)
    knee_radius: float | None = None  # the knee's floor-contact sphere, if the model has one

    def ankle_in_foot(self) -> np.ndarray:
        """(3,) the ankle anchor in the foot-site frame (rigid: the ankle is above the sole)."""
        return self.foot_rot.T @ (self.ankle_pos - self.foot_pos)

    def orientation_weights(self) -> np.ndarray:
        """(3,) weights of the sole's orientation error about the foot-site's local x, y, z axes.

        A leg without an ankle roll can only roll its sole by rolling the whole leg, so a flat-sole
        target would fight every change of the feet's lateral distance; its roll (local x, the
        forward axis) is left free. Legs with an ankle roll weigh all three axes.
        """
        return np.array([0.0 if self.ankle_roll is None else 1.0, 1.0, 1.0])


@dataclass(frozen=True, eq=False)
class RobotGeometry:
    """The measurements of one legged robot that gait and posture planning use."""

    robot: str
    root_body: str
    root_qpos: int  # qpos address of the free joint (7 values)
    root_dof: int  # dof address of the free joint (6 values)
    stand_q: np.ndarray  # (nq,)
    pelvis_pos: np.ndarray  # (3,)
    pelvis_rot: np.ndarray  # (3, 3)
    com: np.ndarray  # (3,) whole-body centre of mass
    legs: dict[str, LegGeometry]
    upper_dofs: np.ndarray  # (n,) dof addresses of every non-leg joint (held by posture)
    waist_yaw: str | None  # waist joint with a vertical axis, if any
    leg_length: float  # hip-pitch height above the sole in the stand pose

    def leg(self, side: str) -> LegGeometry:
        return self.legs[side]


def _along(m, d, joints, direction: np.ndarray) -> str | None:
    """The last joint of ``joints`` whose world axis is within ~25 degrees of ``direction``."""
    found = None
    for j in joints:
        if abs(d.xaxis[m.joint(j).id] @ direction) > 0.9:
            found = j
    return found


def _axis_joint(m, d, joints, axis: int) -> str | None:
    """The last joint of ``joints`` whose world axis is within ~25 degrees of world ``axis``."""
    return _along(m, d, joints, np.eye(3)[axis])


def _floor_geoms(m):
    """Geoms with an explicit contact pair against a plane, in pair order."""
    for g1, g2 in zip(m.pair_geom1, m.pair_geom2, strict=True):
        for geom, other in ((g1, g2), (g2, g1)):
            if m.geom_type[other] == mujoco.mjtGeom.mjGEOM_PLANE:
                yield int(geom)


def _knee_radius(m, knee_body: int) -> float | None:
    """Radius of the sphere on the knee body paired with the floor plane, if there is one."""
    for geom in _floor_geoms(m):
        if m.geom_bodyid[geom] == knee_body and m.geom_type[geom] == mujoco.mjtGeom.mjGEOM_SPHERE:
            return float(m.geom_size[geom, 0])
    return None


def _sole_geoms(emb: Embodiment, foot_body: int) -> tuple[int, ...]:
    """Floor-contact geoms (explicit pairs with a plane) on the foot's body or below it."""
    m = emb.mj_model
    ids = []
    for geom in _floor_geoms(m):
        body = m.geom_bodyid[geom]
        while body > foot_body:
            body = m.body_parentid[body]
        if body == foot_body and geom not in ids:
            ids.append(geom)
    return tuple(ids)


KNEE_MIN_BEND = 0.15  # rad: a straight knee is a singularity the IK could not bend out of


def _knee_bound(m, knee: str, stand: float) -> tuple[float, float]:
    """The knee's range minus its last ``KNEE_MIN_BEND`` towards straight (flexion has the sign
    of the stand angle)."""
    lo, hi = m.joint(knee).range
    if stand >= 0:
        return max(lo, min(KNEE_MIN_BEND, stand)), hi
    return lo, min(hi, max(-KNEE_MIN_BEND, stand))


def _reach(m, joints, knee: str, bend: float, hip: str, ankle: str) -> float:
    """Hip -> ankle anchor distance with every leg joint at 0 but the knee at ``bend``."""
    d = mujoco.MjData(m)
    for j in joints:
        d.qpos[m.joint(j).qposadr[0]] = bend if j == knee else 0.0
    mujoco.mj_kinematics(m, d)
    return float(np.linalg.norm(d.xanchor[m.joint(ankle).id] - d.xanchor[m.joint(hip).id]))


def _leg(emb: Embodiment, m, d, side: str) -> LegGeometry:
    joints = emb.parts[f"{side}_leg"]
    knees = [i for i, j in enumerate(joints) if "knee" in j]
    if len(knees) != 1 or knees[0] + 1 >= len(joints):
        raise RobotModelError(
            f"{emb.name}: cannot find the {side} knee: the leg part needs exactly one joint "
            f"named '*knee*' followed by an ankle joint, got {joints}"
        )
    k = knees[0]
    hip = _axis_joint(m, d, joints[:k], axis=1)
    if hip is None:
        raise RobotModelError(f"{emb.name}: no {side} hip joint with a sideways axis in {joints}")
    anchor = {j: d.xanchor[m.joint(j).id].copy() for j in joints}
    chain = tuple(m.body(m.jnt_bodyid[m.joint(j).id]).name for j in joints)
    site = emb.site_id(f"{side}_foot")
    foot_body = m.site_bodyid[site]
    soles = _sole_geoms(emb, foot_body)
    if len(soles) < 3:
        raise RobotModelError(
            f"{emb.name}: the {side} foot needs at least 3 floor-contact geoms (pairs with the "
            f"floor plane), found {len(soles)}"
        )
    foot_pos, foot_rot = d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3).copy()
    if abs(foot_rot[0, 0]) < 0.9 or abs(foot_rot[2, 2]) < 0.9:
        raise RobotModelError(
            f"{emb.name}: the {side} foot site must have its x axis forward and its z axis up in "
            f"the stand pose (within ~25 degrees), got axes {np.round(foot_rot.T, 2).tolist()}; "
            "rotate the site in the model"
        )
    local = (d.geom_xpos[list(soles)] - foot_pos) @ foot_rot  # (G, 3) in the foot frame
    toes = np.argsort(-local[:, 0])[:2]
    radius = float(np.max(m.geom_size[list(soles), 0]))

    knee = joints[k]
    stand_knee = float(d.qpos[m.joint(knee).qposadr[0]])
    bound = _knee_bound(m, knee, stand_knee)
    least = bound[0] if stand_knee >= 0 else bound[1]

    def sagittal(a, b):
        return float(np.linalg.norm((anchor[b] - anchor[a])[[0, 2]]))

    return LegGeometry(
        side=side,
        joints=joints,
        foot_site=emb.sites[f"{side}_foot"],
        chain_bodies=chain,
        knee_body=chain[k],
        sole_geoms=tuple(m.geom(g).name for g in soles),
        toe_geoms=tuple(m.geom(soles[i]).name for i in toes),
        foot_pos=foot_pos,
        foot_rot=foot_rot,
        hip_pos=anchor[hip],
        knee_pos=anchor[joints[k]],
        ankle_pos=anchor[joints[k + 1]],
        toe_pos=d.geom_xpos[[soles[i] for i in toes]].mean(axis=0),
        sole_radius=radius,
        foot_half_width=float(np.ptp(local[:, 1]) / 2 + radius),
        foot_length=float(np.ptp(local[:, 0]) + 2 * radius),
        thigh=sagittal(hip, joints[k]),
        shin=sagittal(joints[k], joints[k + 1]),
        knee_joint=knee,
        knee_bound=bound,
        reach=_reach(m, joints, knee, least, hip, joints[k + 1]),
        ankle_roll=_along(m, d, joints[k + 1 :], foot_rot[:, 0]),
        knee_radius=_knee_radius(m, m.jnt_bodyid[m.joint(knee).id]),
    )


def _legged_robots() -> list[str]:
    """The registered robots :func:`_measure` takes: legged, with a floating base (real ones
    whose models are not at hand are left out)."""
    from hexjax import embodiment

    legged = []
    for name in embodiment.names():
        try:
            emb = embodiment.load(name)
            if emb.legged and emb.floating_base:
                legged.append(name)
        except RobotModelError:
            continue
    return legged


@cache
def _measure(emb: Embodiment) -> RobotGeometry:
    m = emb.mj_model
    if not emb.legged or not emb.floating_base:
        raise RobotModelError(
            f"{emb.name} is not a legged robot with a floating base: reference motions (stand, "
            "walk, squat, half-kneel) exist only for legged robots; pick one of those: "
            f"{', '.join(_legged_robots())}"
        )
    d = mujoco.MjData(m)
    d.qpos[:] = emb.default_qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    free = int(np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0])
    root = int(m.jnt_bodyid[free])
    legs = {side: _leg(emb, m, d, side) for side in SIDES}
    leg_joints = set(legs["left"].joints + legs["right"].joints)
    upper = [j for j in emb.joint_names if j not in leg_joints]
    return RobotGeometry(
        robot=emb.name,
        root_body=m.body(root).name,
        root_qpos=int(m.jnt_qposadr[free]),
        root_dof=int(m.jnt_dofadr[free]),
        stand_q=emb.default_qpos.copy(),
        pelvis_pos=d.xpos[root].copy(),
        pelvis_rot=d.xmat[root].reshape(3, 3).copy(),
        com=d.subtree_com[root].copy(),
        legs=legs,
        upper_dofs=emb.dof_adr(upper) if upper else np.zeros(0, np.int32),
        waist_yaw=_axis_joint(m, d, emb.parts["waist"], axis=2),
        leg_length=float(np.mean([leg.hip_pos[2] - leg.foot_pos[2] for leg in legs.values()])),
    )


def measure(emb: Embodiment) -> RobotGeometry:
    """The (cached) planning geometry of a legged robot.

    Raises:
        RobotModelError: the robot is not legged, or its legs or feet cannot be identified.
    """
    return _measure(emb)


# --- small rotation helpers shared by the planners ---------------------------------------------
def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def min_jerk(s: np.ndarray | float) -> np.ndarray:
    """0 -> 1 with zero velocity and acceleration at both ends (10 s^3 - 15 s^4 + 6 s^5)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
