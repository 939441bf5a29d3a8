"""Task 3, human assistant: carry a box with both hands, following the person to another table.

Setup: the robot stands at a table with a box on it (pose jittered); the person stands beside
that table. After a random delay the person walks, at a random speed, to a second table a few
metres away and off to a random side (distance, bearing drawn per episode), stops beside it and
waits. The robot grasps the box with both hands, lifts it, follows the person and puts the box
on the second table. Grasp: assisted, **two hands** (``hexjax.sim.tasks.grasp``), so every robot,
with or without grippers, can do it.

Success (latched): the box rests on the second table's top: its centre over the top (``margin``
inside the edges), its bottom within ``place_tol`` of the top, released, upright within
``upright_deg``, nearly still, after it was lifted off the first table. Stages: ``grasp`` (until
the box is lifted), ``follow`` (box away from the second table), ``place`` (box within
``near_table`` of it), ``done``.

Variants: ``distractors`` (blocks on both tables and a bystander pacing on the other side, who is
not the one to follow), ``lighting`` (light from the side and behind, brighter ambient, a warm
background: ``Task.camera_overrides``).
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

BOX_HALF_X, BOX_HALF_Z = 0.10, 0.08  # the y half width scales with the robot's shoulders
TABLE_HALF = (0.25, 0.40, 0.02)  # both table tops; x is the depth seen from the robot
PERSON_GAP = 0.5  # m between the second table's side and where the person stops
BOX_RGBA = (0.75, 0.55, 0.30, 1.0)
BLOCK_RGBA = (0.2, 0.3, 0.9, 1.0)


@dataclass(frozen=True)
class Params:
    box_jitter: tuple[float, float] = (0.02, 0.03)  # +- m in x, y
    box_yaw: float = 0.1  # +- rad
    table_distance: tuple[float, float] = (2.2, 3.0)  # m from the robot's start
    table_bearing_deg: tuple[float, float] = (50.0, 75.0)  # off straight ahead, either side
    walk_start_s: tuple[float, float] = (3.0, 4.0)
    walk_speed: tuple[float, float] = (0.6, 0.8)  # m/s
    place_tol: float = 0.03  # m between the box bottom and the table top
    margin: float = 0.02  # m the box centre stays inside the top's edges
    upright_deg: float = 20.0
    near_table: float = 0.8  # m, box to second-table centre: the "place" stage
    distractors: bool = False
    lighting: bool = False


@struct.dataclass
class Carry:
    table: Float[Array, " 3"]  # second table: x, y, yaw (its x axis points away from the start)
    start: Float[Array, " 2"]  # where the person stands at first
    stop: Float[Array, " 2"]  # where the person stops, beside the second table
    walk_t: Float[Array, ""]  # when the person starts walking (s)
    speed: Float[Array, ""]  # m/s
    side: Float[Array, ""]  # +1 second table to the left, -1 to the right
    picked: Bool[Array, ""]  # the box was lifted off the first table
    placed: Bool[Array, ""]  # the box came to rest on the second table


@struct.dataclass
class Features:
    box: Float[Array, " 3"]  # centre
    box_up: Float[Array, ""]  # world z component of the box's z axis
    box_speed: Float[Array, ""]  # m/s
    held: Bool[Array, ""]
    t: Float[Array, ""]


def uniform(key: jax.Array, bounds: tuple[float, float]) -> Float[Array, ""]:
    return jax.random.uniform(key, (), minval=bounds[0], maxval=bounds[1])


def person_pose(carry: Carry, t: Float[Array, ""]) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(xy, yaw, walking) of the leading person at time ``t``: a straight walk, then a stop."""
    path = carry.stop - carry.start
    length = jnp.linalg.norm(path)
    along = jnp.clip((t - carry.walk_t) * carry.speed, 0.0, length)
    xy = carry.start + path * along / jnp.maximum(length, 1e-6)
    walk_yaw = jnp.arctan2(path[1], path[0])
    face_robot = jnp.arctan2(-carry.start[1], -carry.start[0])
    to_table = carry.table[:2] - carry.stop
    yaw = jnp.where(
        t < carry.walk_t,
        face_robot,
        jnp.where(along < length, walk_yaw, jnp.arctan2(to_table[1], to_table[0])),
    )
    return xy, yaw, (t >= carry.walk_t) & (along < length)


def arrival_time(carry: Carry) -> Float[Array, ""]:
    return carry.walk_t + jnp.linalg.norm(carry.stop - carry.start) / carry.speed


class HumanAssistant(Task):
    name = "human_assistant"
    instruction = "Carry the box and follow the person to the other table."
    stages = ("grasp", "follow", "place", "done")
    Params = Params
    variants = {
        "default": Params(),
        "distractors": Params(distractors=True),
        "lighting": Params(lighting=True),
    }
    episode_s = 16.0
    grasp_objects = ("box",)
    head_pitch = 0.45

    # --- layout ----------------------------------------------------------------------------------
    @property
    def box_half(self) -> tuple[float, float, float]:
        """The box spans the shoulders, so both hands reach its sides without crossing over."""
        return (BOX_HALF_X, 0.9 * abs(float(self.facts.shoulder[0, 1])) + 0.03, BOX_HALF_Z)

    @property
    def two_hand_objects(self) -> dict[str, float]:
        return {"box": self.box_half[1]}

    def layout(self) -> dict:
        """Positions scaled by the arms' reach (host floats)."""
        f = self.facts
        sx, _, sz = f.shoulder.mean(0)
        reach = float(f.arm_length.mean())
        top = sz - 0.62 * reach
        box_x = sx + 0.5 * reach
        table_x = box_x + BOX_HALF_X
        return dict(
            top=top,
            table_1=(table_x, 0.0),
            box=np.array([box_x, 0.0, top + BOX_HALF_Z]),
            person=table_x,  # the person starts beside the first table, off its side
            table_2=(1.5, 2.2),  # the build-time place; init draws the episode's
        )

    def build(self, spec) -> None:
        lay = self.layout()
        scene.add_table(spec, "table_1", lay["table_1"], TABLE_HALF, lay["top"])
        scene.add_table(spec, "table_2", lay["table_2"], TABLE_HALF, lay["top"])
        scene.add_object(spec, "box", "box", self.box_half, lay["box"], BOX_RGBA, 0.5)
        scene.add_mannequin(spec, "person", (lay["person"], TABLE_HALF[1] + 0.55, 0.0), -np.pi / 2)
        if self.params.distractors:
            self._add_distractors(spec, lay)
        scene.add_pairs(spec, ["box"], ["table_1", "table_2", "floor"])

    def _add_distractors(self, spec, lay) -> None:
        """Blocks on the tables' far corners (visual) and a second person who paces."""
        common = dict(
            type=scene.G.mjGEOM_BOX, size=(0.03,) * 3, rgba=BLOCK_RGBA, group=scene.PROP_GROUP,
            contype=0, conaffinity=0,
        )  # fmt: skip
        tx, _ = lay["table_1"]
        for j, y in enumerate((0.33, -0.33)):
            pos = (tx + 0.15, y, lay["top"] + 0.03)
            scene.add_fixed_box(spec, f"distractor_{j}", pos, (0.03,) * 3, BLOCK_RGBA)
        table_2 = spec.body("table_2")
        for y in (0.3, -0.3):  # geoms of the second table's body: they move with it
            table_2.add_geom(pos=(0.15, y, TABLE_HALF[2] + 0.03), **common)
        scene.add_mannequin(spec, "bystander", (1.5, -1.8, 0.0), 0.0, shirt=(0.6, 0.2, 0.2, 1))

    def bind(self, model) -> None:
        self._lay = self.layout()
        self._box_qpos, self._box_dof = scene.free_qpos_adr(model, "box")
        self._box = scene.body_id(model, "box")
        self._table_2 = scene.mocap_id(model, "table_2")
        self._person = scene.mocap_id(model, "person")
        people = ["person"] + (["bystander"] if self.params.distractors else [])
        self._arms = {
            p: scene.joint_qpos_adr(
                model, [f"{p}_{s}_{j}" for s in ("left", "right") for j in scene.MANNEQUIN_JOINTS]
            ).reshape(2, 3)
            for p in people
        }
        if self.params.distractors:
            self._bystander = scene.mocap_id(model, "bystander")

    def camera_overrides(self) -> dict:
        if not self.params.lighting:
            return {}
        return dict(light_dir=(-0.6, 0.7, -0.5), ambient=0.55, background=(0.85, 0.72, 0.5))

    # --- episode ---------------------------------------------------------------------------------
    def init(self, key, d: mjx.Data):
        p, lay = self.params, self._lay
        key_box, key_yaw, key_dist, key_bearing, key_side, key_walk, key_speed = jax.random.split(
            key, 7
        )
        jitter = jnp.asarray([*p.box_jitter, 0.0])
        box = lay["box"] + jax.random.uniform(key_box, (3,), minval=-1, maxval=1) * jitter
        box_quat = geo.yaw_quat(uniform(key_yaw, (-p.box_yaw, p.box_yaw)))
        side = jnp.where(jax.random.bernoulli(key_side), 1.0, -1.0)
        dist = uniform(key_dist, p.table_distance)
        lo, hi = np.deg2rad(p.table_bearing_deg)
        bearing = side * uniform(key_bearing, (lo, hi))
        table_xy = dist * jnp.stack([jnp.cos(bearing), jnp.sin(bearing)])
        # Beside the table on the side facing the robot's start line, out of the robot's way.
        lateral = side * jnp.stack([jnp.sin(bearing), -jnp.cos(bearing)])
        carry = Carry(
            table=jnp.concatenate([table_xy, bearing[None]]),
            start=jnp.stack([jnp.asarray(lay["person"]), side * (TABLE_HALF[1] + 0.55)]),
            stop=table_xy + lateral * (TABLE_HALF[1] + PERSON_GAP),
            walk_t=uniform(key_walk, p.walk_start_s),
            speed=uniform(key_speed, p.walk_speed),
            side=side,
            picked=jnp.zeros((), bool),
            placed=jnp.zeros((), bool),
        )
        a = self._box_qpos
        qpos = d.qpos.at[a : a + 3].set(box).at[a + 3 : a + 7].set(box_quat)
        top_z = lay["top"] - TABLE_HALF[2]
        d = d.replace(
            qpos=qpos,
            mocap_pos=d.mocap_pos.at[self._table_2].set(jnp.append(table_xy, top_z)),
            mocap_quat=d.mocap_quat.at[self._table_2].set(geo.yaw_quat(bearing)),
        )
        return self._pose_people(d, carry, jnp.zeros(())), carry

    def _pose_people(self, d: mjx.Data, carry: Carry, t) -> mjx.Data:
        xy, yaw, walking = person_pose(carry, t)
        swing = jnp.where(walking, 0.35 * jnp.sin(2 * jnp.pi * 0.9 * (t - carry.walk_t)), 0.0)
        mocap_pos = d.mocap_pos.at[self._person].set(jnp.append(xy, 0.0))
        mocap_quat = d.mocap_quat.at[self._person].set(geo.yaw_quat(yaw))
        adr = self._arms["person"]
        qpos = d.qpos.at[adr[:, 0]].set(jnp.stack([swing, -swing])).at[adr[:, 1:]].set(0.0)
        if self.params.distractors:  # paces 1 m back and forth on the other side
            phase = 0.5 * t
            bxy = jnp.stack([1.5 + 0.5 * jnp.sin(phase), -carry.side * 1.8])
            byaw = jnp.where(jnp.cos(phase) >= 0, 0.0, jnp.pi)
            mocap_pos = mocap_pos.at[self._bystander].set(jnp.append(bxy, 0.0))
            mocap_quat = mocap_quat.at[self._bystander].set(geo.yaw_quat(byaw))
            b = self._arms["bystander"]
            qpos = qpos.at[b[:, 0]].set(0.3 * jnp.sin(2 * phase) * jnp.array([1.0, -1.0]))
        return d.replace(qpos=qpos, mocap_pos=mocap_pos, mocap_quat=mocap_quat)

    def script(self, carry: Carry, d: mjx.Data, t):
        return self._pose_people(d, carry, t), carry

    def features(self, d: mjx.Data, info: TaskInfo, t) -> Features:
        v = self._box_dof
        return Features(
            box=d.xpos[self._box],
            box_up=d.xmat[self._box].reshape(3, 3)[2, 2],
            box_speed=jnp.linalg.norm(d.qvel[v : v + 3]),
            held=info.grasp.holder[0] == 2,
            t=t,
        )

    # --- predicates ------------------------------------------------------------------------------
    def on_table(self, feats: Features, carry: Carry) -> Bool[Array, ""]:
        """Is the box resting, released and upright, on the second table's top?"""
        p = self.params
        local = geo.to_heading(carry.table[2], feats.box[:2] - carry.table[:2])
        inside = jnp.all(jnp.abs(local) < jnp.array(TABLE_HALF[:2]) - p.margin)
        height = jnp.abs(feats.box[2] - BOX_HALF_Z - self._lay["top"]) < p.place_tol
        upright = feats.box_up > jnp.cos(jnp.deg2rad(p.upright_deg))
        return inside & height & upright & ~feats.held & (feats.box_speed < 0.2)

    def update(self, carry: Carry, feats: Features) -> Carry:
        lifted = feats.held & (feats.box[2] > self._lay["box"][2] + 0.03)
        picked = carry.picked | lifted
        return carry.replace(
            picked=picked, placed=carry.placed | (picked & self.on_table(feats, carry))
        )

    def success(self, feats: Features, carry: Carry) -> Bool[Array, ""]:
        return carry.placed

    def stage(self, feats: Features, carry: Carry):
        near = jnp.linalg.norm(feats.box[:2] - carry.table[:2]) < self.params.near_table
        stage = jnp.where(carry.picked, jnp.where(near, 2, 1), 0)
        return jnp.where(self.success(feats, carry), 3, stage).astype(jnp.int32)


__all__ = ["Carry", "Features", "HumanAssistant", "Params", "arrival_time", "person_pose"]
