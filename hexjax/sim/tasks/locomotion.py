"""Legs and base until the trained whole-body controllers exist: kinematic locomotion.

The experts (and any high-level policy) send a :class:`LegCommand`, the same fields as
``hexjax.wbc.skills.command.Command`` without the upper-body targets (mode, heading-frame velocity,
torso height); this module turns it into motion:

* **legged robots**: the floating base is welded to a mocap anchor (``scene.ANCHOR_WELD``); the
  anchor integrates the commanded velocity and yaw rate and moves to the commanded height, and
  the legs hold the stand pose, bent into a flat-footed squat when the height is below standing
  (kneel mode is the same squat, deeper: a kinematic stand-in for the trained half-kneel skill).
  The feet slide over the floor while the anchor carries the robot: this is *not* walking. When
  the WBC skills are trained, ``hexjax.wbc.controller.WholeBodyController`` replaces this module:
  the weld stays off and the same command goes to the controller.
* **wheeled robot**: real dynamics already: the command's velocity, rotated into world axes by
  the base yaw, is the target of the base velocity servos; the height lowers the waist lift.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from jaxtyping import Array, Float, Int
from mujoco import mjx

from hexjax.embodiment.robot import Embodiment
from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks import scene

MODES = ("stand", "walk", "kneel")  # same order as hexjax.wbc.skills.command.MODES
MAX_DROP_RATE = 0.5  # m/s the anchor may go down or up


@struct.dataclass
class LegCommand:
    mode: Int[Array, ""]  # index into MODES
    velocity: Float[Array, " 3"]  # (vx, vy, yaw rate) in the heading frame
    height: Float[Array, ""]  # torso height target (m)


@struct.dataclass
class BasePose:
    """Kinematic base: where the anchor (and so the floating base) is."""

    pos: Float[Array, " 3"]
    yaw: Float[Array, ""]


@dataclass(frozen=True, eq=False)
class Locomotion:
    """Static tables for the kinematic legs / wheeled base of one scene (numpy, names resolved)."""

    emb: Embodiment
    kinematic: bool  # legged robots: drive the base through the anchor weld
    ctrl_dt: float = 0.02

    def __post_init__(self):
        m, emb = self.emb.mj_model, self.emb
        set_ = object.__setattr__
        data = mujoco.MjData(m)
        data.qpos[:] = emb.default_qpos
        mujoco.mj_forward(m, data)
        set_(self, "stand_height", float(data.site_xpos[emb.site_id("torso"), 2]))
        has_anchor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, scene.ANCHOR_BODY) >= 0
        set_(self, "anchored", bool(has_anchor and emb.floating_base))
        if self.anchored:
            set_(self, "anchor_mocap", scene.mocap_id(m, scene.ANCHOR_BODY))
            set_(
                self, "weld", mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, scene.ANCHOR_WELD)
            )
        set_(self, "legs", self._leg_tables(data) if emb.legged else None)
        set_(self, "base_act", emb.actuator_ids(emb.base_joints) if emb.base_joints else None)
        if emb.base_joints:
            set_(self, "base_yaw_adr", int(emb.qpos_adr(emb.base_joints[2:3])[0]))
        lift = [j for j in emb.parts["waist"] if "lift" in j]
        set_(self, "lift", None)
        if lift:
            j = m.joint(lift[0]).id
            set_(
                self,
                "lift",
                (
                    int(emb.actuator_ids(lift)[0]),
                    float(emb.default_ctrl[emb.actuator_ids(lift)[0]]),
                    *map(float, m.jnt_range[j]),
                ),
            )

    def _leg_tables(self, data: mujoco.MjData) -> dict:
        """Hip-pitch, knee and ankle-pitch actuators of both legs and the leg's link lengths."""
        emb, m = self.emb, self.emb.mj_model
        act, l1, l2, h0 = [], [], [], []
        for side in ("left", "right"):
            joints = emb.parts[f"{side}_leg"]
            hip = next(j for j in joints if "hip_pitch" in j)
            knee = next(j for j in joints if "knee" in j)
            ankle = next(j for j in joints if "ankle" in j and "roll" not in j)
            anchors = [data.xanchor[m.joint(j).id] for j in (hip, knee, ankle)]
            l1.append(np.linalg.norm(anchors[1] - anchors[0]))
            l2.append(np.linalg.norm(anchors[2] - anchors[1]))
            h0.append(anchors[0][2] - anchors[2][2])
            act.append(emb.actuator_ids((hip, knee, ankle)))
        act = np.stack(act)  # (2, 3)
        return dict(
            act=act,
            stand=emb.default_ctrl[act].astype(np.float32),
            l1=float(np.mean(l1)),
            l2=float(np.mean(l2)),
            h0=float(np.mean(h0)),
        )

    # --- per step ------------------------------------------------------------------------------
    def initial_pose(self, d: mjx.Data) -> BasePose:
        if not self.anchored:
            return BasePose(pos=jnp.zeros(3), yaw=jnp.zeros(()))
        return BasePose(pos=d.qpos[:3], yaw=geo.quat_yaw(d.qpos[3:7]))

    def squat_angles(self, drop: Float[Array, ""]) -> Float[Array, "3"]:
        """Increments of (hip pitch, knee, ankle pitch) that lower the hip by ``drop``, feet flat.

        With the pelvis upright, the thigh leans forward by a0 = -hip and the shank back by
        b0 = -ankle (knee = a0 + b0). The squat turns the thigh by u and the shank by r u
        (r = l1 / l2 keeps the ankle under the hip to first order); u solves
        l1 cos(a0 + u) + l2 cos(b0 + r u) = h(0) - drop by Newton steps.
        """
        legs = self.legs
        l1, l2 = legs["l1"], legs["l2"]
        r = l1 / l2
        a0, b0 = -float(legs["stand"][0, 0]), -float(legs["stand"][0, 2])

        def height(u):
            return l1 * jnp.cos(a0 + u) + l2 * jnp.cos(b0 + r * u)

        target = height(0.0) - jnp.clip(drop, 0.0, 0.6 * (l1 + l2))
        u = jnp.zeros(())
        for _ in range(8):
            slope = -l1 * jnp.sin(a0 + u) - l2 * r * jnp.sin(b0 + r * u) - 1e-3
            u = jnp.clip(u - (height(u) - target) / slope, 0.0, 1.4)
        return jnp.stack([-u, u + r * u, -r * u])

    def apply(
        self, d: mjx.Data, pose: BasePose, cmd: LegCommand, targets: Float[Array, " nu"]
    ) -> tuple[mjx.Data, BasePose, Float[Array, " nu"]]:
        """Move the anchor (legged) or set base velocity targets (wheeled); legs into the squat."""
        drop = jnp.maximum(self.stand_height - cmd.height, 0.0)
        if self.legs is not None:
            legs = self.legs
            delta = self.squat_angles(drop)  # (3,)
            targets = targets.at[legs["act"]].set(jnp.asarray(legs["stand"]) + delta[None])
        if self.lift is not None:
            act, stand, lo, hi = self.lift
            targets = targets.at[act].set(jnp.clip(stand - drop, lo, hi))
        if self.base_act is not None:
            yaw = d.qpos[self.base_yaw_adr]
            world = geo.from_heading(yaw, cmd.velocity[:2])
            targets = targets.at[self.base_act].set(jnp.concatenate([world, cmd.velocity[2:]]))
        if not (self.anchored and self.kinematic):
            return d, pose, targets
        dt = self.ctrl_dt
        yaw = pose.yaw + cmd.velocity[2] * dt
        xy = pose.pos[:2] + geo.from_heading(yaw, cmd.velocity[:2]) * dt
        z_goal = self._stand_base_z - drop
        z = pose.pos[2] + jnp.clip(z_goal - pose.pos[2], -MAX_DROP_RATE * dt, MAX_DROP_RATE * dt)
        pose = BasePose(pos=jnp.concatenate([xy, z[None]]), yaw=yaw)
        d = d.replace(
            mocap_pos=d.mocap_pos.at[self.anchor_mocap].set(pose.pos),
            mocap_quat=d.mocap_quat.at[self.anchor_mocap].set(geo.yaw_quat(yaw)),
        )
        return d, pose, targets

    @property
    def _stand_base_z(self) -> float:
        return float(self.emb.default_qpos[2])

    def activate(self, d: mjx.Data, pose: BasePose) -> mjx.Data:
        """At reset: anchor on the base, weld on when kinematic."""
        if not self.anchored:
            return d
        return d.replace(
            eq_active=d.eq_active.at[self.weld].set(self.kinematic),
            mocap_pos=d.mocap_pos.at[self.anchor_mocap].set(pose.pos),
            mocap_quat=d.mocap_quat.at[self.anchor_mocap].set(geo.yaw_quat(pose.yaw)),
        )


def stand_command(height: float) -> LegCommand:
    return command(0, jnp.zeros(3), height)


def command(mode: int, velocity: jax.Array, height: jax.Array) -> LegCommand:
    return LegCommand(
        mode=jnp.asarray(mode, jnp.int32),
        velocity=jnp.asarray(velocity, jnp.float32),
        height=jnp.asarray(height, jnp.float32),
    )
