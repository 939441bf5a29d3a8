"""Task 5, kneel and pick: two blocks on a low stool, an open box between them.

Setup: a stool (top a quarter of the robot's height) in front of the robot holds two blocks, one
on each side, and an open box between them. The robot kneels, picks each block with the gripper on
its side (assisted one-hand grasp, ``hexjax.sim.tasks.grasp``), drops it into the box, and stands
back up. Kneeling is commanded as ``LegCommand(mode=kneel, height=...)``: the trained
half-kneel skill goes down its clip, and without it ``locomotion`` carries it out kinematically
(the welded base anchor goes down and the legs fold into a deep flat-footed squat). The stool
sits where the hands reach, with the waist leaning forward, from the half-kneel clip's hip height
(``KNEEL_DROP``); the kinematic squat goes lower and reaches it as well.

Success (latched by the env): the robot has knelt, every block lies inside the box footprint near
its floor, at rest and released, and the robot is standing again. Stages: ``kneel`` (not yet
down), ``pick`` (down, hands empty), ``place`` (a block in hand), ``stand`` (all blocks in the
box), ``done``.

Variants: ``dynamic`` (at a random time one block that is still where it started jumps to a new
spot on its side of the stool: its free joint is rewritten by the task script), ``unseen`` (balls
of a size and colour never seen in ``default``).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Bool, Float, Int
from mujoco import mjx

from hexjax.sim.tasks import scene
from hexjax.sim.tasks.base import Task, TaskInfo

N_BLOCKS = 2  # block 0 on the robot's right (right hand), block 1 on its left (left hand)
BOX_HALF = (0.07, 0.09, 0.05)
BOX_WALL = 0.006
# Fraction of the standing hip height the half-kneel clip lowers the hip by (0.389 on compact;
# the tests check it against the generated clip). The kinematic squat goes 5.5 cm deeper, and
# its hands still reach the blocks.
KNEEL_DROP = 0.39
STOOL_HALF = (0.15, 0.36, 0.02)


@dataclass(frozen=True)
class Params:
    shape: str = "box"  # "box" (half extent ``size``) or "sphere" (radius ``size``)
    size: float = 0.025
    colours: tuple = ((0.85, 0.15, 0.1, 1.0), (0.1, 0.3, 0.85, 1.0))
    block_jitter: tuple[float, float] = (0.02, 0.025)  # +- m in x, y
    box_jitter: float = 0.015
    move: bool = False  # dynamic: one unpicked block jumps once
    move_s: tuple[float, float] = (1.0, 5.0)  # when it jumps (s), uniform
    move_dist: tuple[float, float] = (0.04, 0.07)  # how far (m), uniform, any direction
    kneel_drop: float = 0.28  # m below standing the torso must go to count as knelt
    stand_tol: float = 0.05  # m below standing that still counts as standing again
    rest_speed: float = 0.05  # m/s: a block slower than this is resting


@struct.dataclass
class Carry:
    start: Float[Array, "N 3"]  # where the blocks started (after jitter)
    box: Float[Array, " 3"]  # box floor centre (top face of the floor)
    knelt: Bool[Array, ""]
    move_block: Int[Array, ""]  # dynamic variant: the block that jumps if still untouched
    move_t: Float[Array, ""]  # when a block jumps
    move_step: Float[Array, " 2"]  # by how much (x, outwards y)
    moved: Bool[Array, ""]


@struct.dataclass
class Features:
    pos: Float[Array, "N 3"]  # block centres
    speed: Float[Array, " N"]  # block linear speeds
    held: Bool[Array, " N"]
    torso_z: Float[Array, ""]
    t: Float[Array, ""]


class KneelPick(Task):
    name = "kneel_pick"
    instruction = "Kneel down, pick up the blocks and put them in the box."
    stages = ("kneel", "pick", "place", "stand", "done")
    Params = Params
    variants = {
        "default": Params(),
        "dynamic": Params(move=True),
        "unseen": Params(
            shape="sphere", size=0.03, colours=((0.95, 0.8, 0.1, 1.0), (0.2, 0.75, 0.3, 1.0))
        ),
    }
    # The trained compact kneel takes 3 s down its clip and about 3 s back up and into the stand;
    # on it the expert stood up again 16-17 s in (14 s fits only the kinematic legs).
    episode_s = 20.0
    head_pitch = 0.7
    grasp_objects = tuple(f"block_{i}" for i in range(N_BLOCKS))

    def layout(self) -> dict:
        """Stool, blocks and box from the kneeling shoulder height and the arm's reach."""
        f = self.facts
        sx, sy, sz = f.shoulder[1]
        reach = float(f.arm_length[1])
        kneel_shoulder = sz - KNEEL_DROP * f.base_height
        centre_z = kneel_shoulder - 0.9 * reach  # block centre height
        top = centre_z - self.params.size
        x = sx + 0.62 * reach
        y = abs(sy) + 0.1
        return dict(
            top=top,
            stool=(x + 0.03, 0.0),
            blocks=np.array([[x, -y, centre_z], [x, y, centre_z]]),
            box=np.array([x - 0.02, 0.0, top + 2 * BOX_WALL]),  # floor top face
        )

    def build(self, spec) -> None:
        p, lay = self.params, self.layout()
        scene.add_table(spec, "stool", lay["stool"], STOOL_HALF, lay["top"])
        centre = lay["box"] - np.array([0.0, 0.0, BOX_WALL])
        scene.add_box_container(spec, "box", centre, BOX_HALF, BOX_WALL, (0.75, 0.6, 0.35, 1))
        size = (p.size,) * 3 if p.shape == "box" else (p.size,)
        for i, pos in enumerate(lay["blocks"]):
            scene.add_object(spec, f"block_{i}", p.shape, size, pos, p.colours[i], 0.05)
        scene.add_pairs(spec, self.grasp_objects, ["stool", "box", "floor"])

    def bind(self, model) -> None:
        self._lay = self.layout()
        adr = [scene.free_qpos_adr(model, n) for n in self.grasp_objects]
        self._qpos = np.array([a for a, _ in adr], np.int32)
        self._dof = np.array([v for _, v in adr], np.int32)
        self._body = np.array([scene.body_id(model, n) for n in self.grasp_objects], np.int32)
        self._box = scene.mocap_id(model, "box")
        self._torso = self.scene.embodiment.site_id("torso")

    def init(self, key, d: mjx.Data):
        p, lay = self.params, self._lay
        key_blocks, key_box, key_which, key_time, key_dir, key_dist = jax.random.split(key, 6)
        jitter = jnp.asarray([*p.block_jitter, 0.0])
        start = jnp.asarray(lay["blocks"]) + jitter * jax.random.uniform(
            key_blocks, (N_BLOCKS, 3), minval=-1, maxval=1
        )
        box = (
            jnp.asarray(lay["box"])
            .at[:2]
            .add(p.box_jitter * jax.random.uniform(key_box, (2,), minval=-1, maxval=1))
        )
        which = jax.random.randint(key_which, (), 0, N_BLOCKS)
        angle = jax.random.uniform(key_dir, (), maxval=2 * jnp.pi)
        dist = jax.random.uniform(key_dist, (), minval=p.move_dist[0], maxval=p.move_dist[1])
        step = dist * jnp.array([jnp.cos(angle), jnp.abs(jnp.sin(angle))])
        qpos = d.qpos
        for i in range(N_BLOCKS):
            qpos = qpos.at[self._qpos[i] : self._qpos[i] + 3].set(start[i])
        carry = Carry(
            start=start,
            box=box,
            knelt=jnp.zeros((), bool),
            move_block=which,
            move_t=jax.random.uniform(key_time, (), minval=p.move_s[0], maxval=p.move_s[1]),
            move_step=step,
            moved=jnp.zeros((), bool),
        )
        mocap = d.mocap_pos.at[self._box].set(box - jnp.array([0.0, 0.0, BOX_WALL]))
        return d.replace(qpos=qpos, mocap_pos=mocap), carry

    def script(self, carry: Carry, d: mjx.Data, t):
        """Dynamic variant: at ``move_t`` one block still lying where it started (``move_block``
        if it is, else another) jumps by ``move_step``, outwards: it stays on its side of the box.
        """
        if not self.params.move:
            return d, carry
        qpos, qvel = d.qpos, d.qvel
        pos = jnp.stack([qpos[a : a + 3] for a in self._qpos])  # (N, 3)
        untouched = jnp.linalg.norm(pos - carry.start, axis=-1) < 0.02  # (N,)
        prefer = untouched * (1 + (jnp.arange(N_BLOCKS) == carry.move_block))
        which = jnp.argmax(prefer)
        jump = (t >= carry.move_t) & ~carry.moved & jnp.any(untouched)
        for i in range(N_BLOCKS):
            a, v = int(self._qpos[i]), int(self._dof[i])
            hit = jump & (which == i)
            step = carry.move_step * jnp.array([1.0, jnp.sign(carry.start[i, 1])])
            xy = carry.start[i, :2] + step
            new = jnp.concatenate([xy, carry.start[i, 2:], jnp.array([1.0, 0, 0, 0])])
            qpos = qpos.at[a : a + 7].set(jnp.where(hit, new, qpos[a : a + 7]))
            qvel = qvel.at[v : v + 6].set(jnp.where(hit, 0.0, qvel[v : v + 6]))
        return d.replace(qpos=qpos, qvel=qvel), carry.replace(moved=carry.moved | jump)

    def features(self, d: mjx.Data, info: TaskInfo, t) -> Features:
        vel = jnp.stack([d.qvel[v : v + 3] for v in self._dof])
        return Features(
            pos=d.xpos[self._body],
            speed=jnp.linalg.norm(vel, axis=-1),
            held=info.grasp.holder >= 0,
            torso_z=d.site_xpos[self._torso, 2],
            t=t,
        )

    def in_box(self, feats: Features, carry: Carry) -> Bool[Array, " N"]:
        """Per block: inside the box footprint, near its floor, at rest and released."""
        p = self.params
        half = jnp.asarray(BOX_HALF[:2]) - 2 * BOX_WALL - 0.5 * p.size
        inside = jnp.all(jnp.abs(feats.pos[:, :2] - carry.box[None, :2]) < half, -1)
        low = feats.pos[:, 2] < carry.box[2] + 2 * p.size + 0.02
        return inside & low & (feats.speed < p.rest_speed) & ~feats.held

    def standing(self, feats: Features) -> Bool[Array, ""]:
        return feats.torso_z > self.facts.torso_height - self.params.stand_tol

    def update(self, carry: Carry, feats: Features) -> Carry:
        down = feats.torso_z < self.facts.torso_height - self.params.kneel_drop
        return carry.replace(knelt=carry.knelt | down)

    def success(self, feats: Features, carry: Carry) -> Bool[Array, ""]:
        return carry.knelt & jnp.all(self.in_box(feats, carry)) & self.standing(feats)

    def stage(self, feats: Features, carry: Carry) -> Int[Array, ""]:
        all_in = jnp.all(self.in_box(feats, carry))
        stage = jnp.where(jnp.any(feats.held), 2, jnp.where(all_in, 3, 1))
        stage = jnp.where(carry.knelt, stage, 0)
        return jnp.where(self.success(feats, carry), 4, stage).astype(jnp.int32)


__all__ = ["N_BLOCKS", "Carry", "Features", "KneelPick", "Params"]
