"""Batched arm inverse kinematics in JAX: damped least squares on the analytic site Jacobian.

For a hinge joint with world axis a (``d.xaxis``) through anchor p (``d.xanchor``), the velocity
of a point x carried by the arm is a x (x - p) per unit joint speed; stacking the arm's joints
gives the point's (3, J) Jacobian from the ``mjx.Data`` the env already has, with no extra
kinematics pass. Each control step moves the arm's *targets* by

    dq = (J^T J + (lambda + mu) I)^-1 (J^T e + mu (q_rest - q)),   e = clip(x_goal - x)

so the hand error is integrated into the PD targets (the servo sag is cancelled), ``mu`` keeps
the redundant joints near a rest pose, and the clipped error bounds the hand speed.

Why not mink: mink solves on the CPU per configuration; the experts must run thousands of
episodes at once on the GPU inside the jitted rollout, and a 7x7 solve per arm per step is cheap.
Shapes: ``J`` arm joints, ``N`` = 2 arms.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Array, Bool, Float
from mujoco import mjx

from hexjax.embodiment.robot import Embodiment
from hexjax.sim.tasks import geometry as geo


@dataclass(frozen=True)
class IKConfig:
    damping: float = 1e-3  # lambda, m^2
    rest_weight: float = 2e-3  # mu: pull towards the rest pose
    max_error: float = 0.025  # m of hand error used per step (bounds speed to ~1 m/s)
    gain: float = 0.25  # fraction of the solved step applied (the PD servo lags the target)
    max_lead: float = 0.2  # rad a target may lead the measured joint angle
    rot_weight: float = 0.15  # m per rad: how orientation errors weigh against position errors
    max_rot_error: float = 0.15  # rad of orientation error used per step


@dataclass(frozen=True, eq=False)
class ArmIK:
    emb: Embodiment
    config: IKConfig = IKConfig()

    def __post_init__(self):
        m, emb = self.emb.mj_model, self.emb
        set_ = object.__setattr__
        arms = [emb.parts[f"{s}_arm"] for s in ("left", "right")]
        ids = np.array(
            [[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in a] for a in arms]
        )
        set_(self, "joint", ids)  # (2, J)
        set_(self, "qpos_adr", m.jnt_qposadr[ids])
        set_(self, "act", np.stack([emb.actuator_ids(a) for a in arms]))
        set_(self, "rest", emb.default_ctrl[self.act].astype(np.float32))
        set_(self, "site", np.array([emb.site_id(f"{s}_hand") for s in ("left", "right")]))
        set_(self, "body", m.site_bodyid[self.site])

    def jacobian(self, d: mjx.Data, arm: int, point: Float[Array, " 3"]) -> Float[Array, "3 J"]:
        axis = d.xaxis[self.joint[arm]]  # (J, 3)
        anchor = d.xanchor[self.joint[arm]]  # (J, 3)
        return jnp.cross(axis, point[None] - anchor).T

    def step(
        self,
        d: mjx.Data,
        targets: Float[Array, " nu"],
        goal: Float[Array, "2 3"],
        on: Bool[Array, " 2"],
        offset: Float[Array, "2 3"],
        rot: Float[Array, "2 4"],
        rot_on: Bool[Array, " 2"],
    ) -> Float[Array, " nu"]:
        """New targets moving each ``on`` arm's point (hand site + ``offset``) towards ``goal``.

        Where ``rot_on``, the hand body's orientation is also driven to the quaternion ``rot``
        (angular rows: the joint axes, weighted by ``rot_weight``).
        """
        cfg = self.config
        for arm in (0, 1):
            point = d.site_xpos[self.site[arm]] + offset[arm]
            jac = self.jacobian(d, arm, point)  # (3, J)
            err = goal[arm] - point
            err = geo.clip_norm(err, cfg.max_error, eps=1e-9)
            w = jnp.where(rot_on[arm], cfg.rot_weight, 0.0)
            jac_rot = w * d.xaxis[self.joint[arm]].T  # (3, J)
            err_rot = rotation_error(rot[arm], d.xquat[self.body[arm]])
            err_rot = geo.clip_norm(err_rot, cfg.max_rot_error, eps=1e-9)
            jac6 = jnp.concatenate([jac, jac_rot], 0)  # (6, J)
            err6 = jnp.concatenate([err, w * err_rot])
            q = d.qpos[self.qpos_adr[arm]]
            n = jac.shape[1]
            lhs = jac6.T @ jac6 + (cfg.damping + cfg.rest_weight) * jnp.eye(n)
            rhs = jac6.T @ err6 + cfg.rest_weight * (jnp.asarray(self.rest[arm]) - q)
            dq = cfg.gain * jnp.linalg.solve(lhs, rhs)
            old = targets[self.act[arm]]
            new = jnp.clip(old + dq, q - cfg.max_lead, q + cfg.max_lead)
            targets = targets.at[self.act[arm]].set(jnp.where(on[arm], new, old))
        return targets


def rotation_error(goal: Float[Array, " 4"], current: Float[Array, " 4"]) -> Float[Array, " 3"]:
    """World-frame rotation vector taking ``current`` to ``goal`` (shortest way)."""
    q = geo.quat_mul(goal, geo.quat_conj(current))
    q = q * jnp.where(q[0] < 0, -1.0, 1.0)
    sin_half = jnp.linalg.norm(q[1:])
    angle = 2.0 * jnp.arctan2(sin_half, q[0])
    return q[1:] * angle / jnp.maximum(sin_half, 1e-9)
