"""Task 4, walk and stop for a crossing: walk to a goal, let a person or a cart pass, walk on.

Setup: a goal marker lies on the floor a few metres straight ahead (distance drawn per episode).
A crosser, a person or a push cart (drawn per episode), moves perpendicularly across the robot's
path along a line between the start and the goal, at a random speed, from a random side. Its
timing is drawn relative to a robot walking at ``nominal_speed``: it reaches the path up to
``cross_delay_s`` seconds after such a robot would reach the point where it must stop, so a robot
that walks on without stopping walks into it. Both crossers are in every scene; the one not in
use waits far away.

Success: the robot's torso came within ``goal_radius`` of the goal, and it never came closer to
the crosser than ``clearance`` plus the crosser's radius (a latched violation). No grasp.
Stages: ``walk``, ``stop`` (it has walked, is standing still, and the crosser has not passed),
``resume`` (it stopped, and the crosser has passed), ``done``.

Variants: ``default`` (person or cart), ``person``, ``cart`` (one crosser kind only).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from jaxtyping import Array, Bool, Float, Int
from mujoco import mjx

from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks import scene
from hexjax.sim.tasks.base import Task, TaskInfo

KINDS = ("person", "cart")
RADIUS = (0.3, 0.45)  # m, the crosser's footprint as a circle (person, cart)
FAR = 3.5  # m off the path where the crosser waits before and after crossing
PARK = (-30.0, 0.0)  # where the crosser not in use stands
GOAL_RGBA = (0.2, 0.8, 0.3, 1.0)


@dataclass(frozen=True)
class Params:
    goal_distance: tuple[float, float] = (3.5, 5.0)  # m straight ahead
    cross_line: tuple[float, float] = (2.0, 1.2)  # line x in [first, goal distance - second]
    cross_speed: tuple[float, float] = (0.6, 1.0)  # m/s
    cross_delay_s: tuple[float, float] = (0.0, 1.5)  # after a nominal robot reaches its stop
    nominal_speed: float = 0.7  # m/s of the walk the timing assumes
    clearance: float = 0.5  # m between the robot's torso and the crosser's footprint
    goal_radius: float = 0.3
    kinds: tuple[int, ...] = (0, 1)  # indices into KINDS the episode draws from


@struct.dataclass
class Carry:
    goal: Float[Array, " 2"]
    kind: Int[Array, ""]  # index into KINDS
    line_x: Float[Array, ""]  # the crosser moves along x = line_x
    side: Float[Array, ""]  # +1: from -y to +y
    speed: Float[Array, ""]
    cross_t: Float[Array, ""]  # when the crosser is on the robot's path (y = 0)
    last_xy: Float[Array, " 2"]  # robot torso at the previous step (for its speed)
    walked: Bool[Array, ""]  # the robot has walked at some point
    stopped: Bool[Array, ""]  # the robot stood still while the crosser had not passed
    reached: Bool[Array, ""]
    violated: Bool[Array, ""]  # came closer than the clearance to the crosser


@struct.dataclass
class Features:
    robot: Float[Array, " 2"]  # torso xy
    speed: Float[Array, ""]  # m/s of the torso over the floor
    crosser: Float[Array, " 2"]  # xy of the crosser in use
    t: Float[Array, ""]


def uniform(key: jax.Array, bounds) -> Float[Array, ""]:
    return jax.random.uniform(key, (), minval=bounds[0], maxval=bounds[1])


def crosser_xy(carry: Carry, t: Float[Array, ""]) -> Float[Array, " 2"]:
    y = carry.side * jnp.clip(carry.speed * (t - carry.cross_t), -FAR, FAR)
    return jnp.stack([carry.line_x, y])


def danger_radius(carry: Carry, clearance: float) -> Float[Array, ""]:
    """Closest the robot's torso may come to the crosser's centre."""
    return jnp.asarray(RADIUS)[carry.kind] + clearance


def passed(feats: Features, carry: Carry, clearance: float) -> Bool[Array, ""]:
    """Has the crosser left the path on its far side?"""
    return carry.side * feats.crosser[1] > danger_radius(carry, clearance)


class WalkStop(Task):
    name = "walk_stop"
    instruction = "Walk to the green marker; stop for anyone crossing your path."
    stages = ("walk", "stop", "resume", "done")
    Params = Params
    variants = {
        "default": Params(),
        "person": Params(kinds=(0,)),
        "cart": Params(kinds=(1,)),
    }
    episode_s = 13.0
    head_pitch = 0.1

    def build(self, spec) -> None:
        goal = ((4.0, 0.0, 0.005), (0.3, 0.3, 0.005))
        scene.add_fixed_box(spec, "goal", *goal, GOAL_RGBA, visual_only=True)
        scene.add_mannequin(spec, "crosser_person", (*PARK, 0.0), 0.0)
        scene.add_cart(spec, "crosser_cart", (PARK[0], PARK[1] + 2.0, 0.0))

    def bind(self, model) -> None:
        emb = self.scene.embodiment
        self._goal = scene.mocap_id(model, "goal")
        self._crossers = np.array([scene.mocap_id(model, f"crosser_{k}") for k in KINDS])
        arms = [
            f"crosser_person_{s}_{j}" for s in ("left", "right") for j in scene.MANNEQUIN_JOINTS
        ]
        self._arms = scene.joint_qpos_adr(model, arms).reshape(2, 3)
        self._torso = emb.site_id("torso")
        self._dt = emb.ctrl_dt
        data = mujoco.MjData(model)
        data.qpos[:] = emb.default_qpos
        mujoco.mj_kinematics(model, data)
        self._start_xy = np.array(data.site_xpos[self._torso, :2], np.float32)

    def init(self, key, d: mjx.Data):
        p = self.params
        key_goal, key_kind, key_line, key_side, key_speed, key_delay = jax.random.split(key, 6)
        goal_x = uniform(key_goal, p.goal_distance)
        line_x = uniform(key_line, (p.cross_line[0], goal_x - p.cross_line[1]))
        kind = jax.random.choice(key_kind, jnp.asarray(p.kinds, jnp.int32))
        carry = Carry(
            goal=jnp.stack([goal_x, 0.0]),
            kind=kind,
            line_x=line_x,
            side=jnp.where(jax.random.bernoulli(key_side), 1.0, -1.0),
            speed=uniform(key_speed, p.cross_speed),
            cross_t=jnp.zeros(()),
            last_xy=jnp.asarray(self._start_xy),
            walked=jnp.zeros((), bool),
            stopped=jnp.zeros((), bool),
            reached=jnp.zeros((), bool),
            violated=jnp.zeros((), bool),
        )
        stop_x = line_x - danger_radius(carry, p.clearance) - self._start_xy[0]
        carry = carry.replace(
            cross_t=stop_x / p.nominal_speed + uniform(key_delay, p.cross_delay_s)
        )
        d = d.replace(mocap_pos=d.mocap_pos.at[self._goal].set(jnp.stack([goal_x, 0.0, 0.005])))
        return self._move_crosser(d, carry, jnp.zeros(())), carry

    def _move_crosser(self, d: mjx.Data, carry: Carry, t) -> mjx.Data:
        xy = crosser_xy(carry, t)
        park = jnp.asarray([[*PARK, 0.0], [PARK[0], PARK[1] + 2.0, 0.0]])
        active = jnp.arange(len(KINDS)) == carry.kind
        pos = jnp.where(active[:, None], jnp.append(xy, 0.0)[None], park)
        quat = jnp.broadcast_to(geo.yaw_quat(carry.side * jnp.pi / 2), (len(KINDS), 4))
        moving = jnp.abs(carry.speed * (t - carry.cross_t)) < FAR
        swing = jnp.where(
            moving, 0.4 * jnp.sin(2 * jnp.pi * carry.speed * (t - carry.cross_t)), 0.0
        )
        qpos = d.qpos.at[self._arms[:, 0]].set(jnp.stack([swing, -swing]))
        qpos = qpos.at[self._arms[:, 1:]].set(0.0)
        return d.replace(
            qpos=qpos,
            mocap_pos=d.mocap_pos.at[self._crossers].set(pos),
            mocap_quat=d.mocap_quat.at[self._crossers].set(quat),
        )

    def script(self, carry: Carry, d: mjx.Data, t):
        return self._move_crosser(d, carry, t), carry

    def features(self, d: mjx.Data, info: TaskInfo, t) -> Features:
        xy = d.site_xpos[self._torso, :2]
        carry: Carry = info.carry
        return Features(
            robot=xy,
            speed=jnp.linalg.norm(xy - carry.last_xy) / self._dt,
            crosser=crosser_xy(carry, t),
            t=t,
        )

    # --- predicates ------------------------------------------------------------------------------
    def standing_for_crosser(self, feats: Features, carry: Carry) -> Bool[Array, ""]:
        slow = feats.speed < 0.1
        return carry.walked & slow & ~passed(feats, carry, self.params.clearance) & ~carry.reached

    def update(self, carry: Carry, feats: Features) -> Carry:
        p = self.params
        gap = jnp.linalg.norm(feats.robot - feats.crosser)
        return carry.replace(
            last_xy=feats.robot,
            walked=carry.walked | (feats.speed > 0.2),
            stopped=carry.stopped | self.standing_for_crosser(feats, carry),
            reached=carry.reached | (jnp.linalg.norm(feats.robot - carry.goal) < p.goal_radius),
            violated=carry.violated | (gap < danger_radius(carry, p.clearance)),
        )

    def success(self, feats: Features, carry: Carry) -> Bool[Array, ""]:
        return carry.reached & ~carry.violated

    def stage(self, feats: Features, carry: Carry):
        resumed = carry.stopped & passed(feats, carry, self.params.clearance)
        stage = jnp.where(resumed, 2, jnp.where(self.standing_for_crosser(feats, carry), 1, 0))
        return jnp.where(self.success(feats, carry), 3, stage).astype(jnp.int32)


__all__ = ["KINDS", "RADIUS", "Carry", "Features", "Params", "WalkStop", "crosser_xy", "passed"]
