"""Mirror-pose expert: each arm follows a joint-space path to a posture solved per robot.

Why not "hand at 90% of the reach along the gesture direction" (position only, the first
version): the online IK takes the straight line between hand goals, which for the big switches
(arm down-out to straight up) folds the arm through the shoulder or rides the shoulder-roll
limit (129 deg on the G1-like arms) and stalls 25-30 deg short; and with the arm servos' low
damping (damping ratio ~0.15 on ``wheeled``) the fast IK gain made the arms ring around the goal
by more than the tolerance. So:

* each gesture's arm posture is solved once on the host (``solve_postures``: joint limits with a
  margin, several seeds; the G1-like arms point straight up only with a bent elbow, their
  shoulder pitch stops at 177 deg);
* every step the goal is the hand position *and* orientation of the posture ``PATH_STEP`` rad
  along the joint-space line from the measured arm angles (``ArmChain`` forward kinematics), so
  the 6-D IK (7 joints, 6 constraints) walks that line instead of a Cartesian one;
* the IK gain stays low enough for the lightly damped servos; the long path step keeps the arm
  fast enough for the ``fast`` variant (1 s to react).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Array, Float

from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks import mirror_pose
from hexjax.sim.tasks.experts.ik import ArmIK, IKConfig
from hexjax.sim.tasks.experts.program import Step, View

# Free-space arm moves (no held object). The arm servos are lightly damped (damping ratio
# ~0.15-0.25), so the integrated IK targets must not run far ahead of the arm: a higher gain
# makes the arm ring around the goal by more than the gesture tolerance.
IK = IKConfig(gain=0.15, max_error=0.3, max_lead=0.35, rot_weight=0.15, max_rot_error=0.6)
# Hand distance from the shoulder, fraction of the arm's length: the longest of these whose
# posture points within POSE_TOL_DEG of the gesture (the G1-like arms reach straight up only with
# a bent elbow: shoulder pitch stops at 177 deg).
REACHES = (0.9, 0.8, 0.7, 0.6)
POSE_TOL_DEG = 3.0
PATH_STEP = 0.6  # rad: the goal is the hand pose this far along the joint-space path
MARGIN = 0.08  # rad kept from each joint limit (the servo sags and overshoots)


def solve_postures(env) -> np.ndarray:
    """Arm joint angles (G, 2, J) that point each arm along each gesture at the stand pose."""
    task, emb = env.task, env.embodiment
    m = emb.mj_model
    d = mujoco.MjData(m)
    ik = ArmIK(emb, IKConfig())
    lo, hi = m.jnt_range[ik.joint].transpose(2, 0, 1)  # (2, J) each
    lo, hi = lo + MARGIN, hi - MARGIN
    postures = np.zeros((len(mirror_pose.GESTURES), *ik.joint.shape))
    for g, arm in itertools.product(range(len(mirror_pose.GESTURES)), (0, 1)):
        direction = mirror_pose.DIRECTIONS[g, arm]
        for reach in REACHES:
            want = reach * task.facts.arm_length[arm] * direction
            q, hand = _solve_arm(m, d, emb.default_qpos, ik, arm, want, lo[arm], hi[arm])
            if hand @ direction > np.cos(np.deg2rad(POSE_TOL_DEG)) * np.linalg.norm(hand):
                break
        postures[g, arm] = q
    return postures.astype(np.float32)


def _solve_arm(m, d, qpos0, ik: ArmIK, arm: int, want, lo, hi) -> np.ndarray:
    """Damped least squares from several seeds, clipped to the joint limits; the solution with
    the smallest hand error wins, ties broken by the distance to the rest pose. Returns it and
    its hand offset from the shoulder."""
    rest = np.clip(ik.rest[arm].astype(np.float64), lo, hi)
    sign = 1.0 if arm == 0 else -1.0  # roll is mirrored on the right arm
    jac = np.zeros((3, m.nv))
    best, best_cost = rest, np.inf
    seeds = itertools.product((0.2, -1.5, -2.9), (-0.5, 0.2, 1.2), (0.0, 1.3), (rest[3], 0.6))
    for pitch, roll, yaw, elbow in seeds:
        q = rest.copy()
        q[:4] = pitch, sign * roll, sign * yaw, elbow
        q = np.clip(q, lo, hi)
        for _ in range(150):
            d.qpos[:] = qpos0
            d.qpos[ik.qpos_adr[arm]] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            err = want - (d.site_xpos[ik.site[arm]] - d.xanchor[ik.joint[arm, 0]])
            mujoco.mj_jacSite(m, d, jac, None, ik.site[arm])
            j = jac[:, m.jnt_dofadr[ik.joint[arm]]]
            lhs = j.T @ j + 1e-3 * np.eye(len(q))
            q = np.clip(q + np.linalg.solve(lhs, j.T @ err + 1e-3 * (rest - q)), lo, hi)
        cost = np.linalg.norm(err) + 1e-3 * np.linalg.norm(q - rest)
        if cost < best_cost:
            best, best_cost, hand = q, cost, want - err
    return best, hand


@dataclass(frozen=True, eq=False)
class ArmChain:
    """Forward kinematics of one arm from its root body's parent (the torso) to the hand site,
    from the model's body offsets: hand position and hand-body orientation at any joint angles
    (the arm may be elsewhere), so a step can aim at a point along a joint-space path."""

    parent: int  # body id the chain hangs from
    pos: np.ndarray  # (L, 3) body offsets in the parent body
    quat: np.ndarray  # (L, 4)
    axis: np.ndarray  # (L, 3) hinge axes in the body frame (zero where the body has no joint)
    joint_of: np.ndarray  # (L,) index into the arm's joints, -1 for bodies without one
    site_pos: np.ndarray  # (3,) hand site in the last body

    @classmethod
    def of(cls, m: mujoco.MjModel, ik: ArmIK, arm: int) -> ArmChain:
        bodies, b = [], int(ik.body[arm])
        root = int(m.jnt_bodyid[ik.joint[arm, 0]])
        while True:
            bodies.append(b)
            if b == root:
                break
            b = int(m.body_parentid[b])
        bodies = bodies[::-1]
        joints = [int(j) for j in ik.joint[arm]]
        joint_of = np.array([joints.index(int(m.body_jntadr[b])) if m.body_jntnum[b] else -1
                             for b in bodies])  # fmt: skip
        axis = np.array([m.jnt_axis[joints[j]] if j >= 0 else np.zeros(3) for j in joint_of])
        return cls(int(m.body_parentid[root]), m.body_pos[bodies].astype(np.float32),
                   m.body_quat[bodies].astype(np.float32), axis.astype(np.float32), joint_of,
                   m.site_pos[ik.site[arm]].astype(np.float32))  # fmt: skip

    def forward(self, d, q: Float[Array, " J"]) -> tuple[Float[Array, " 3"], Float[Array, " 4"]]:
        x, r = d.xpos[self.parent], d.xquat[self.parent]
        for i, j in enumerate(self.joint_of):
            x = x + geo.quat_rotate(r, jnp.asarray(self.pos[i]))
            r = geo.quat_mul(r, jnp.asarray(self.quat[i]))
            if j >= 0:
                half = 0.5 * q[j]
                turn = jnp.concatenate([jnp.cos(half)[None], jnp.sin(half) * self.axis[i]])
                r = geo.quat_mul(r, turn)
        return x + geo.quat_rotate(r, jnp.asarray(self.site_pos)), r


def program(env) -> tuple[Step, ...]:
    postures = jnp.asarray(solve_postures(env))  # (G, 2, J)
    ik = ArmIK(env.embodiment, IKConfig())
    chains = [ArmChain.of(env.embodiment.mj_model, ik, arm) for arm in (0, 1)]

    def mirror(v: View):
        k = mirror_pose.segment(v.info.carry, v.t)
        gesture = v.info.carry.gesture[jnp.maximum(k, 0)]
        q = v.d.qpos[ik.qpos_adr]  # (2, J)
        ref = q + jnp.clip(postures[gesture] - q, -PATH_STEP, PATH_STEP)
        hand, rot = zip(*(chains[arm].forward(v.d, ref[arm]) for arm in (0, 1)), strict=True)
        on = jnp.broadcast_to(k >= 0, (2,))
        return v.goal(hand=jnp.stack(hand), hand_on=on, rot=jnp.stack(rot), rot_on=on)

    return (Step("mirror", mirror, max_s=1e6),)
