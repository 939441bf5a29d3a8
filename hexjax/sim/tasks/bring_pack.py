"""Task 7, bring the box and pack all objects: fetch an empty box from behind, set it on the work
table, pack the objects on the table into it.

Setup: the robot faces the work table, which holds two objects (a block and an upright can), one
on each side of an empty spot in front of the robot (which object goes left is drawn per
episode, positions jitter). Behind the robot, on a side table, rests an empty open box: a *loose*
body (free joint, ``scene.add_loose_box``), not ``scene.add_box_container`` (a fixed mocap
container): its floor geom collides with both tables and with the objects through contact
pairs, its four walls are visual, like the fixed containers'. The box's position and heading
jitter on the side table.
Positions scale with the arm's reach (``layout``).

Success: the box rests upright and released on the work table, and both objects rest released
with their centres inside the box. Containment is computed in the box's *current* frame
(``tidy_table.in_container`` with the box's rotation), since the box is carried and turned before
it becomes a container. Stages: ``fetch`` (the box is where it started), ``place_box`` (the robot
holds the box), ``pack`` (the box has been set down on the work table: a latch), ``done``.

Variants: ``default``. Grasp: assisted (``hexjax.sim.tasks.grasp``), two hands for the box (hands
on its side walls), one hand for the objects. The expert turns the robot around with leg-command
yaw rates (kinematic anchor on the compact robot, the base servos on the wheeled one).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Bool, Float
from mujoco import mjx

from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks import scene
from hexjax.sim.tasks.base import Task, TaskInfo
from hexjax.sim.tasks.tidy_table import OBJECTS, half_height, in_container

BOX_HX, BOX_HZ, WALL = 0.08, 0.04, 0.006  # box half length (x), half height, wall thickness
BOX_RGBA = (0.7, 0.55, 0.35, 1)
N_OBJECTS = len(OBJECTS)
HALF_HEIGHT = np.array([half_height(k, s) for _, k, s, _, _ in OBJECTS], np.float32)


@dataclass(frozen=True)
class Params:
    object_jitter: float = 0.02  # +- m of each object
    box_jitter: float = 0.02  # +- m of the box on the side table
    box_yaw: float = 0.15  # +- rad of the box's heading
    rest_speed: float = 0.05  # m/s below which something counts as resting
    table_tol: float = 0.015  # m between the box bottom and the table top when "on" it


@struct.dataclass
class Carry:
    placed: Bool[Array, ""]  # the box has rested, released, on the work table


@struct.dataclass
class Features:
    box: Float[Array, " 3"]  # box centre
    box_rot: Float[Array, "3 3"]
    box_speed: Float[Array, ""]
    box_held: Bool[Array, ""]
    pos: Float[Array, "K 3"]  # object centres
    speed: Float[Array, " K"]
    held: Bool[Array, " K"]


class BringPack(Task):
    name = "bring_pack"
    instruction = "Bring the box to the table and pack all the objects into it."
    stages = ("fetch", "place_box", "pack", "done")
    Params = Params
    variants = {"default": Params()}
    # The expert is done in 18-19 s on the kinematic base and in 21-30 s or more on the released
    # compact controllers, whose torso sways as the arms reach (8 CPU episodes each), past the 24 s
    # the episode had.
    episode_s = 36.0
    grasp_objects = ("box", *(n for n, *_ in OBJECTS))
    head_pitch = 0.5

    @property
    def two_hand_objects(self) -> dict[str, float]:
        return {"box": self.box_half[1]}

    @property
    def box_half(self) -> tuple[float, float, float]:
        """The box is as wide as the shoulders plus a little, so both hands hold its sides."""
        return (BOX_HX, max(0.12, float(self.facts.shoulder[0, 1]) + 0.02), BOX_HZ)

    def layout(self) -> dict:
        """Positions scaled by the arm's reach (host floats); the robot faces +x."""
        f = self.facts
        sx, sy, sz = f.shoulder[0]
        reach = float(f.arm_length.mean())
        top = sz - 0.62 * reach
        spot = sx + 0.55 * reach  # box centre x on the work table (and behind, on the side table)
        hy = self.box_half[1]
        return dict(
            top=top,
            table=(spot + 0.1, 0.0),
            table_half=(0.28, 0.5, 0.02),
            side_table=(-(spot + 0.05), 0.0),
            side_half=(0.16, 0.3, 0.02),
            box=np.array([-spot, 0.0, top + BOX_HZ]),
            spot=np.array([spot, 0.0, top + BOX_HZ]),
            objects=np.array([[sx + 0.5 * reach, s * (hy + 0.07)] for s in (1.0, -1.0)]),
        )

    def build(self, spec) -> None:
        lay = self.layout()
        scene.add_table(spec, "table", lay["table"], lay["table_half"], lay["top"])
        scene.add_table(spec, "side_table", lay["side_table"], lay["side_half"], lay["top"])
        scene.add_loose_box(spec, "box", lay["box"], self.box_half, WALL, BOX_RGBA, 0.4)
        for i, (name, kind, size, rgba, mass) in enumerate(OBJECTS):
            xy = lay["objects"][i]
            pos = (xy[0], xy[1], lay["top"] + HALF_HEIGHT[i])
            scene.add_object(spec, name, kind, size, pos, rgba, mass)
        names = [n for n, *_ in OBJECTS]
        scene.add_pairs(spec, ["box"], ["table", "side_table"])
        scene.add_pairs(spec, names, ["table", "box"])

    def bind(self, model) -> None:
        self._lay = self.layout()
        adr = [scene.free_qpos_adr(model, n) for n in self.grasp_objects]
        self._qpos = np.array([a for a, _ in adr])
        self._dof = np.array([v for _, v in adr])
        self._body = np.array([scene.body_id(model, n) for n in self.grasp_objects])

    def init(self, key, d: mjx.Data):
        p, lay = self.params, self._lay
        key_box, key_yaw, key_side, key_obj = jax.random.split(key, 4)
        box = (
            jnp.asarray(lay["box"])
            .at[:2]
            .add(jax.random.uniform(key_box, (2,), minval=-1, maxval=1) * p.box_jitter)
        )
        yaw = jnp.pi + jax.random.uniform(key_yaw, (), minval=-1, maxval=1) * p.box_yaw
        qpos = d.qpos.at[self._qpos[0] : self._qpos[0] + 7].set(
            jnp.concatenate([box, geo.yaw_quat(yaw)])
        )
        spots = jnp.asarray(lay["objects"])  # (K, 2) left, right of the box spot
        order = jnp.where(jax.random.bernoulli(key_side), jnp.array([1, 0]), jnp.array([0, 1]))
        xy = spots[order] + p.object_jitter * jax.random.uniform(
            key_obj, (N_OBJECTS, 2), minval=-1, maxval=1
        )
        for i in range(N_OBJECTS):
            a = int(self._qpos[i + 1])
            pose = jnp.array([xy[i, 0], xy[i, 1], lay["top"] + HALF_HEIGHT[i], 1.0, 0, 0, 0])
            qpos = qpos.at[a : a + 7].set(pose)
        return d.replace(qpos=qpos), Carry(placed=jnp.zeros((), bool))

    def features(self, d: mjx.Data, info: TaskInfo, t) -> Features:
        vel = d.qvel[self._dof[:, None] + np.arange(3)[None]]  # (1 + K, 3)
        speed = jnp.linalg.norm(vel, axis=-1)
        held = info.grasp.holder >= 0
        return Features(
            box=d.xpos[self._body[0]],
            box_rot=d.xmat[self._body[0]].reshape(3, 3),
            box_speed=speed[0],
            box_held=held[0],
            pos=d.xpos[self._body[1:]],
            speed=speed[1:],
            held=held[1:],
        )

    def box_on_table(self, feats: Features) -> Bool[Array, ""]:
        """The box rests upright and released with its bottom on the work table's top."""
        lay, p = self._lay, self.params
        upright = feats.box_rot[2, 2] > 0.95
        bottom = feats.box[2] - BOX_HZ * feats.box_rot[2, 2]
        on_top = jnp.abs(bottom - lay["top"]) < p.table_tol
        half = jnp.asarray(lay["table_half"][:2]) - jnp.asarray(self.box_half[:2])
        inside = jnp.all(jnp.abs(feats.box[:2] - jnp.asarray(lay["table"])) < half)
        resting = feats.box_speed < p.rest_speed
        return upright & on_top & inside & resting & ~feats.box_held

    def packed(self, feats: Features) -> Bool[Array, " K"]:
        """Which objects rest released inside the box (in the box's own frame)."""
        hx, hy, hz = self.box_half
        inner = jnp.asarray([hx - WALL, hy - WALL])
        inside = in_container(feats.pos, feats.box, feats.box_rot, inner, 2 * WALL - hz, hz)
        return inside & ~feats.held & (feats.speed < self.params.rest_speed)

    def update(self, carry: Carry, feats: Features) -> Carry:
        return carry.replace(placed=carry.placed | self.box_on_table(feats))

    def success(self, feats: Features, carry: Carry):
        return self.box_on_table(feats) & jnp.all(self.packed(feats))

    def stage(self, feats: Features, carry: Carry):
        stage = jnp.where(feats.box_held, 1, jnp.where(carry.placed, 2, 0))
        return jnp.where(self.success(feats, carry), 3, stage).astype(jnp.int32)


__all__ = ["BringPack", "Carry", "Features", "Params"]
