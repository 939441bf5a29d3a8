"""Long-horizon box convey: squat and grasp a box, turn around, walk to a table, squat and place.

Setup: a box lies on a low stand in front of the robot; a table of the same low height stands
behind it, 1.2-1.7 m away and up to 0.3 m to either side. Both heights are set from the robot
(``layout``): the box's sides are out of reach standing and within reach after a squat that
lowers the hip by a third of its standing height. The box is taken with both hands (assisted
two-hand grasp, ``hexjax.sim.tasks.grasp``: it follows the frame between the hands until they
part). Squatting (stand mode, lower height), turning and walking (walk mode) are ``LegCommand``s;
until the trained whole-body skills drive the legs, ``locomotion`` carries them out kinematically
(the welded base anchor moves and lowers, the legs fold into a flat-footed squat: the same
stand-in as kneeling).

The paper's four stages are latched one after another in ``Carry.stage_done`` (each needs the
previous one), so an evaluation can report the success rate of every stage:

0. ``squat_grasp``: the box is held in both hands and lifted off its stand;
1. ``turn``: still holding it, the robot faces the table (within ``turn_tol_deg``);
2. ``walk``: still holding it, the robot has stopped with the box over the table top;
3. ``squat_place``: the box rests on the table top, released.

``stage`` is the first stage not yet done (4: ``done``); success is all four. Variants:
``default`` (18 s) and ``far`` (the table 1.8-2.4 m away, anywhere within 0.5 m to either side;
21 s). The lengths come from the trained compact controllers, the slowest legs that run the task:
their turn to the table takes about 4.3 s and their walk 4.5-6 s, and in 15 s episodes the near
table was done 0.3-1.6 s before the end and no far one was.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Bool, Float, Int
from mujoco import mjx

from hexjax.sim.tasks import geometry as geo
from hexjax.sim.tasks import scene
from hexjax.sim.tasks.base import Task, TaskInfo

SQUAT_DROP = 0.33  # fraction of the standing hip height a squat lowers the hip by
BOX_HALF_XZ = (0.10, 0.08)  # depth and height halves; the width follows the shoulders
STAND_HALF = (0.20, 0.30, 0.02)
TABLE_HALF = (0.22, 0.35, 0.02)
N_STAGES = 4


@dataclass(frozen=True)
class Params:
    box_jitter: tuple[float, float, float] = (0.02, 0.02, 0.1)  # +- m in x, y; rad of yaw
    table_dist: tuple[float, float] = (1.2, 1.7)  # m behind the robot, uniform
    table_side: float = 0.3  # +- m to either side, uniform
    lift: float = 0.02  # m the box must rise above its stand to count as lifted
    turn_tol_deg: float = 20.0
    stop_speed: float = 0.15  # m/s: slower than this counts as stopped
    rest_speed: float = 0.05  # m/s: a box slower than this is resting
    margin: float = 0.03  # m the box centre must stay inside the table's edges
    episode_s: float = 18.0


@struct.dataclass
class Carry:
    table: Float[Array, " 3"]  # centre of the table's top face
    stand_top: Float[Array, ""]  # height of the stand's top face
    stage_done: Bool[Array, " 4"]  # latched, in order: squat_grasp, turn, walk, squat_place


@struct.dataclass
class Features:
    box: Float[Array, " 3"]  # box centre
    box_speed: Float[Array, ""]
    held: Bool[Array, ""]  # in both hands
    torso_xy: Float[Array, " 2"]
    yaw: Float[Array, ""]  # torso heading
    speed: Float[Array, ""]  # planar speed of the floating base
    t: Float[Array, ""]


class BoxConvey(Task):
    name = "box_convey"
    instruction = "Pick up the box, turn around, carry it to the table and put it down."
    stages = ("squat_grasp", "turn", "walk", "squat_place", "done")
    Params = Params
    variants = {
        "default": Params(),
        "far": Params(table_dist=(1.8, 2.4), table_side=0.5, episode_s=21.0),
    }
    head_pitch = 0.5
    grasp_objects = ("box",)

    @property
    def episode_s(self) -> float:
        return self.params.episode_s

    @property
    def two_hand_objects(self) -> dict[str, float]:
        return {"box": self.layout()["box_half"][1]}

    def layout(self) -> dict:
        """Box and stand from the squatting shoulder height, arm reach and shoulder width."""
        f = self.facts
        sx, sy, sz = f.shoulder[1]
        reach = float(f.arm_length[1])
        squat_shoulder = sz - SQUAT_DROP * f.base_height
        centre_z = squat_shoulder - 0.55 * reach
        half = (BOX_HALF_XZ[0], float(abs(sy)) + 0.04, BOX_HALF_XZ[1])
        x = sx + 0.5 * reach
        return dict(
            top=centre_z - half[2],
            box=np.array([x, 0.0, centre_z]),
            box_half=half,
            stand=(x + 0.05, 0.0),
        )

    def build(self, spec) -> None:
        lay = self.layout()
        scene.add_table(spec, "stand", lay["stand"], STAND_HALF, lay["top"])
        # Placed at the far end of its range; ``init`` draws each episode's spot.
        scene.add_table(spec, "table", (-self.params.table_dist[1], 0.0), TABLE_HALF, lay["top"])
        scene.add_object(spec, "box", "box", lay["box_half"], lay["box"], (0.7, 0.5, 0.3, 1), 0.5)
        scene.add_pairs(spec, ["box"], ["stand", "table", "floor"])

    def bind(self, model) -> None:
        self._lay = self.layout()
        self._box_qpos, self._box_dof = scene.free_qpos_adr(model, "box")
        self._box = scene.body_id(model, "box")
        self._table = scene.mocap_id(model, "table")
        self._torso = self.scene.embodiment.site_id("torso")
        self._table_top_z = float(model.body_pos[scene.body_id(model, "table"), 2] + TABLE_HALF[2])

    def init(self, key, d: mjx.Data):
        p, lay = self.params, self._lay
        key_box, key_dist, key_side = jax.random.split(key, 3)
        jitter = jnp.asarray(p.box_jitter) * jax.random.uniform(key_box, (3,), minval=-1, maxval=1)
        box = jnp.asarray(lay["box"]).at[:2].add(jitter[:2])
        dist = jax.random.uniform(key_dist, (), minval=p.table_dist[0], maxval=p.table_dist[1])
        side = jax.random.uniform(key_side, (), minval=-p.table_side, maxval=p.table_side)
        table = jnp.array([-dist, side, self._table_top_z])
        a = self._box_qpos
        qpos = d.qpos.at[a : a + 7].set(jnp.concatenate([box, geo.yaw_quat(jitter[2])]))
        mocap = d.mocap_pos.at[self._table].set(table - jnp.array([0.0, 0.0, TABLE_HALF[2]]))
        carry = Carry(
            table=table,
            stand_top=jnp.asarray(lay["top"], jnp.float32),
            stage_done=jnp.zeros(N_STAGES, bool),
        )
        return d.replace(qpos=qpos, mocap_pos=mocap), carry

    def features(self, d: mjx.Data, info: TaskInfo, t) -> Features:
        rot = d.site_xmat[self._torso].reshape(3, 3)
        v = self._box_dof
        return Features(
            box=d.xpos[self._box],
            box_speed=jnp.linalg.norm(d.qvel[v : v + 3]),
            held=info.grasp.holder[0] == 2,
            torso_xy=d.site_xpos[self._torso, :2],
            yaw=jnp.arctan2(rot[1, 0], rot[0, 0]),
            speed=jnp.linalg.norm(d.qvel[:2]),
            t=t,
        )

    def over_table(self, feats: Features, carry: Carry) -> Bool[Array, ""]:
        half = jnp.asarray(TABLE_HALF[:2]) - self.params.margin
        return jnp.all(jnp.abs(feats.box[:2] - carry.table[:2]) < half)

    def heading_error(self, feats: Features, carry: Carry) -> Float[Array, ""]:
        """Angle (rad) from the torso's heading to the table centre."""
        to = carry.table[:2] - feats.torso_xy
        return geo.wrap_angle(jnp.arctan2(to[1], to[0]) - feats.yaw)

    def conditions(self, feats: Features, carry: Carry) -> Bool[Array, " 4"]:
        """What each stage needs at this instant (``update`` chains and latches them)."""
        p = self.params
        half_z = self._lay["box_half"][2]
        lifted = feats.held & (feats.box[2] > carry.stand_top + half_z + p.lift)
        facing = jnp.abs(self.heading_error(feats, carry)) < jnp.deg2rad(p.turn_tol_deg)
        stopped = feats.speed < p.stop_speed
        on_top = jnp.abs(feats.box[2] - (carry.table[2] + half_z)) < 0.02
        resting = feats.box_speed < p.rest_speed
        return jnp.stack([
            lifted,
            feats.held & facing,
            feats.held & self.over_table(feats, carry) & stopped,
            ~feats.held & self.over_table(feats, carry) & on_top & resting,
        ])  # fmt: skip

    def update(self, carry: Carry, feats: Features) -> Carry:
        now = self.conditions(feats, carry)
        done = carry.stage_done
        for k in range(N_STAGES):  # in order: a stage counts only once the previous one did
            prev = done[k - 1] if k else jnp.ones((), bool)
            done = done.at[k].set(done[k] | (prev & now[k]))
        return carry.replace(stage_done=done)

    def stage(self, feats: Features, carry: Carry) -> Int[Array, ""]:
        return jnp.sum(jnp.cumprod(carry.stage_done.astype(jnp.int32))).astype(jnp.int32)

    def success(self, feats: Features, carry: Carry) -> Bool[Array, ""]:
        return jnp.all(carry.stage_done)


__all__ = ["N_STAGES", "BoxConvey", "Carry", "Features", "Params"]
