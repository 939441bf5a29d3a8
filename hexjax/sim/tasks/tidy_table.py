"""Task 6, tidy the table: objects into the open box, paper scraps into the bin.

Setup: a table in front of the robot holds two solid objects (a block and an upright can), two
paper scraps (small, light, flat boxes) and, on either side of them, an open cardboard box and a
taller grey bin (``scene.add_box_container``: mocap bodies with a collidable floor and visual
walls). The four items take four of six grid slots between the containers, drawn per episode
(which slot holds which item), with a small jitter; slots are spaced wider than the items, so
they never overlap. The containers jitter a little too. Everything is placed by the arm's reach
(``layout``), so the same task fits the small and the tall gripper robots.

Success: every object rests (speed below ``rest_speed``), released, with its centre inside the
box's inner footprint and between its floor and its rim, and every scrap likewise in the bin.
Dropping an item into the wrong container is a latched failure (``Carry.wrong``), even if it is
taken out again. Stages: ``objects`` (some object is not in the box yet), ``scraps`` (the objects
are, some scrap is not in the bin), ``done``.

Variants: ``default`` (box on the robot's left, bin on its right), ``shuffled`` (swapped).
Grasp: assisted, one hand (``hexjax.sim.tasks.grasp``); the expert sorts with the hand on the
side of each item's container.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Bool, Float
from mujoco import mjx

from hexjax.sim.tasks import scene
from hexjax.sim.tasks.base import Task, TaskInfo

# name, kind, size, rgba, mass; the "half height" of each item is its centre above the surface.
OBJECTS = (
    ("block", "box", (0.022, 0.022, 0.022), (0.85, 0.2, 0.15, 1), 0.1),
    ("can", "can", (0.02, 0.016), (0.15, 0.35, 0.8, 1), 0.1),
)
SCRAPS = (
    ("scrap_0", "box", (0.02, 0.016, 0.008), (0.95, 0.95, 0.9, 1), 0.01),
    ("scrap_1", "box", (0.018, 0.018, 0.01), (0.85, 0.85, 0.8, 1), 0.01),
)
ITEMS = OBJECTS + SCRAPS
N_OBJECTS, N_ITEMS = len(OBJECTS), len(ITEMS)
BOX_HALF, BIN_HALF, WALL = (0.075, 0.075, 0.03), (0.06, 0.06, 0.04), 0.006
BOX_RGBA, BIN_RGBA = (0.7, 0.55, 0.35, 1), (0.35, 0.38, 0.4, 1)
SLOT_ROWS, SLOT_COLS = 2, 3


def half_height(kind: str, size) -> float:
    return float(size[2] if kind == "box" else size[0] + size[1])


HALF_HEIGHT = np.array([half_height(k, s) for _, k, s, _, _ in ITEMS], np.float32)


def in_container(
    pos: Float[Array, "I 3"],
    centre: Float[Array, " 3"],
    rot: Float[Array, "3 3"],
    inner: Float[Array, " 2"],
    floor: float,
    rim: float,
) -> Bool[Array, " I"]:
    """Which item centres lie in a container: inside its inner footprint (x, y half extents
    ``inner`` in the container frame), above ``floor`` and below ``rim`` (both measured from
    ``centre`` along the container's z axis). ``rot`` is the container's world rotation, so a
    loose box that has been carried and turned is handled the same as a fixed one."""
    local = (pos - centre[None]) @ rot  # (I, 3) container frame
    flat = jnp.all(jnp.abs(local[:, :2]) < inner[None], axis=-1)
    return flat & (local[:, 2] > floor) & (local[:, 2] < rim)


@dataclass(frozen=True)
class Params:
    jitter: float = 0.01  # +- m of each item around its slot
    container_jitter: float = 0.01  # +- m of each container
    swap: bool = False  # box on the right, bin on the left
    rest_speed: float = 0.05  # m/s below which an item counts as resting


@struct.dataclass
class Carry:
    wrong: Bool[Array, ""]  # an item was released in the other container


@struct.dataclass
class Features:
    pos: Float[Array, "I 3"]  # item centres: objects, then scraps
    speed: Float[Array, " I"]
    held: Bool[Array, " I"]
    box: Float[Array, " 3"]  # container body origins (floor centre)
    bin: Float[Array, " 3"]


class TidyTable(Task):
    name = "tidy_table"
    instruction = "Tidy the table: put the objects into the box and the paper into the bin."
    stages = ("objects", "scraps", "done")
    Params = Params
    variants = {"default": Params(), "shuffled": Params(swap=True)}
    episode_s = 26.0
    grasp_objects = tuple(n for n, *_ in ITEMS)
    head_pitch = 0.5

    def layout(self) -> dict:
        """Positions scaled by the arm's reach (host floats)."""
        f = self.facts
        sx, sy, sz = f.shoulder[0]
        reach = float(f.arm_length.mean())
        top = sz - 0.62 * reach
        side = 1.0 if not self.params.swap else -1.0  # +1: box on the left (+y)
        cy = sy + 0.2 * reach
        xs = sx + np.array([0.45, 0.62]) * reach
        ys = np.array([-0.14, 0.0, 0.14]) * reach
        slots = np.array([[x, y] for x in xs for y in ys])  # (6, 2)
        cx = sx + 0.55 * reach
        return dict(
            top=top,
            table=(cx + 0.1, 0.0),
            slots=slots,
            box=np.array([cx, side * cy, top + WALL]),
            bin=np.array([cx, -side * cy, top + WALL]),
        )

    def build(self, spec) -> None:
        lay = self.layout()
        scene.add_table(spec, "table", lay["table"], (0.28, 0.5, 0.02), lay["top"])
        scene.add_box_container(spec, "box", lay["box"], BOX_HALF, WALL, BOX_RGBA)
        scene.add_box_container(spec, "bin", lay["bin"], BIN_HALF, WALL, BIN_RGBA)
        for i, (name, kind, size, rgba, mass) in enumerate(ITEMS):
            xy = lay["slots"][i]
            pos = (xy[0], xy[1], lay["top"] + HALF_HEIGHT[i])
            scene.add_object(spec, name, kind, size, pos, rgba, mass)
        scene.add_pairs(spec, self.grasp_objects, ["table", "box", "bin"])

    def bind(self, model) -> None:
        self._lay = self.layout()
        self._qpos = np.array([scene.free_qpos_adr(model, n)[0] for n in self.grasp_objects])
        self._dof = np.array([scene.free_qpos_adr(model, n)[1] for n in self.grasp_objects])
        self._body = np.array([scene.body_id(model, n) for n in self.grasp_objects])
        self._box = scene.mocap_id(model, "box")
        self._bin = scene.mocap_id(model, "bin")

    def init(self, key, d: mjx.Data):
        p, lay = self.params, self._lay
        key_slots, key_jitter, key_box = jax.random.split(key, 3)
        slots = jax.random.permutation(key_slots, SLOT_ROWS * SLOT_COLS)[:N_ITEMS]
        xy = jnp.asarray(lay["slots"])[slots]  # (I, 2)
        xy = xy + jax.random.uniform(key_jitter, (N_ITEMS, 2), minval=-1, maxval=1) * p.jitter
        z = lay["top"] + jnp.asarray(HALF_HEIGHT)
        qpos = d.qpos
        for i in range(N_ITEMS):
            a = int(self._qpos[i])
            pose = jnp.array([xy[i, 0], xy[i, 1], z[i], 1.0, 0.0, 0.0, 0.0])
            qpos = qpos.at[a : a + 7].set(pose)
        shift = jax.random.uniform(key_box, (2, 2), minval=-1, maxval=1) * p.container_jitter
        shift = jnp.concatenate([shift, jnp.zeros((2, 1))], -1)
        mocap = d.mocap_pos.at[self._box].set(jnp.asarray(lay["box"]) + shift[0])
        mocap = mocap.at[self._bin].set(jnp.asarray(lay["bin"]) + shift[1])
        return d.replace(qpos=qpos, mocap_pos=mocap), Carry(wrong=jnp.zeros((), bool))

    def features(self, d: mjx.Data, info: TaskInfo, t) -> Features:
        vel = d.qvel[self._dof[:, None] + np.arange(3)[None]]  # (I, 3) linear velocities
        return Features(
            pos=d.xpos[self._body],
            speed=jnp.linalg.norm(vel, axis=-1),
            held=info.grasp.holder >= 0,
            box=d.mocap_pos[self._box],
            bin=d.mocap_pos[self._bin],
        )

    def placed(self, feats: Features) -> tuple[Bool[Array, " I"], Bool[Array, " I"]]:
        """(in the box, in the bin) per item, released; resting is checked by ``sorted``."""
        eye = jnp.eye(3)
        in_box = in_container(feats.pos, feats.box, eye, jnp.asarray(BOX_HALF[:2]) - WALL,
                              WALL, WALL + 2 * BOX_HALF[2])  # fmt: skip
        in_bin = in_container(feats.pos, feats.bin, eye, jnp.asarray(BIN_HALF[:2]) - WALL,
                              WALL, WALL + 2 * BIN_HALF[2])  # fmt: skip
        return in_box & ~feats.held, in_bin & ~feats.held

    def sorted(self, feats: Features) -> Bool[Array, " I"]:
        """Which items rest released in their own container."""
        in_box, in_bin = self.placed(feats)
        is_object = jnp.arange(N_ITEMS) < N_OBJECTS
        resting = feats.speed < self.params.rest_speed
        return jnp.where(is_object, in_box, in_bin) & resting

    def update(self, carry: Carry, feats: Features) -> Carry:
        in_box, in_bin = self.placed(feats)
        is_object = jnp.arange(N_ITEMS) < N_OBJECTS
        wrong = jnp.where(is_object, in_bin, in_box)
        return carry.replace(wrong=carry.wrong | jnp.any(wrong))

    def success(self, feats: Features, carry: Carry):
        return jnp.all(self.sorted(feats)) & ~carry.wrong

    def stage(self, feats: Features, carry: Carry):
        ok = self.sorted(feats)
        stage = jnp.where(jnp.all(ok[:N_OBJECTS]), 1, 0)
        return jnp.where(self.success(feats, carry), 2, stage).astype(jnp.int32)


__all__ = ["Carry", "Features", "Params", "TidyTable", "in_container"]
