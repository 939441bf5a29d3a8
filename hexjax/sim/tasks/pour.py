"""Task 2, pour following the human: a bottle and three cups; the person points at one.

The bottle stands on the table in front of the robot's right hand, the cups in a row beyond it;
the mannequin across the table starts pointing at a random cup after a random delay and keeps
pointing. Success: the bottle is tilted (axis more than ``tilt_deg`` from vertical) with its
mouth over the pointed cup (horizontal distance below ``over_radius``) for ``pour_s`` seconds in
total, and never tilted over another cup. Grasp: assisted, one hand (``hexjax.sim.tasks.grasp``).

Variants: ``distractors`` (a red plate and two blocks on the table), ``position`` (the bottle
placed anywhere in a 12 x 16 cm area instead of 4 x 4 cm).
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

BOTTLE_RADIUS, BOTTLE_HALF = 0.028, 0.07
CUP_HALF = (0.03, 0.03, 0.035)
N_CUPS = 3


@dataclass(frozen=True)
class Params:
    bottle_jitter: tuple[float, float] = (0.02, 0.02)  # +- m in x, y
    cup_jitter: float = 0.015
    point_s: tuple[float, float] = (1.0, 3.0)  # the person starts pointing in this window
    tilt_deg: float = 60.0
    over_radius: float = 0.05
    pour_s: float = 0.6
    distractors: bool = False


@struct.dataclass
class Carry:
    target: Int[Array, ""]  # the cup pointed at
    point_t: Float[Array, ""]  # when pointing starts (s)
    poured: Float[Array, ""]  # seconds poured into the target
    wrong: Bool[Array, ""]  # tilted over another cup at some point
    cups: Float[Array, "C 3"]  # cup centres (top face centre)


@struct.dataclass
class Features:
    mouth: Float[Array, " 3"]
    tilt_cos: Float[Array, ""]  # world-z component of the bottle axis
    held: Bool[Array, ""]
    t: Float[Array, ""]


class Pour(Task):
    name = "pour"
    instruction = "Pour from the bottle into the cup the person points at."
    stages = ("reach", "carry", "pour", "done")
    Params = Params
    variants = {
        "default": Params(),
        "distractors": Params(distractors=True),
        "position": Params(bottle_jitter=(0.06, 0.08)),
    }
    episode_s = 12.0
    grasp_objects = ("bottle",)
    head_pitch = 0.5

    def layout(self) -> dict:
        """Positions scaled by the right arm's reach (host floats)."""
        f = self.facts
        sx, sy, sz = f.shoulder[1]
        reach = float(f.arm_length[1])
        top = sz - 0.62 * reach
        return dict(
            top=top,
            table=(sx + 0.55 * reach + 0.12, 0.0),
            bottle=np.array([sx + 0.5 * reach, sy - 0.03, top + BOTTLE_HALF + BOTTLE_RADIUS]),
            cups=np.array(
                [[sx + 0.72 * reach, sy + 0.04 + 0.11 * i, top + 2 * CUP_HALF[2]] for i in range(3)]
            ),
            person=(sx + 0.55 * reach + 0.75, 0.0),
        )

    def build(self, spec) -> None:
        lay = self.layout()
        scene.add_table(spec, "table", lay["table"], (0.3, 0.45, 0.02), lay["top"])
        scene.add_object(
            spec, "bottle", "capsule", (BOTTLE_RADIUS, BOTTLE_HALF), lay["bottle"],
            (0.15, 0.45, 0.2, 1), 0.3,
        )  # fmt: skip
        spec.body("bottle").add_site(name="bottle_mouth", pos=(0, 0, BOTTLE_HALF + BOTTLE_RADIUS))
        for i, pos in enumerate(lay["cups"]):
            centre = pos - np.array([0, 0, CUP_HALF[2]])
            scene.add_fixed_box(spec, f"cup_{i}", centre, CUP_HALF, (0.9, 0.9, 0.95, 1))
        if self.params.distractors:
            scene.add_fixed_box(spec, "plate", (lay["table"][0] + 0.1, 0.3, lay["top"] + 0.005),
                                (0.09, 0.09, 0.005), (0.85, 0.1, 0.1, 1))  # fmt: skip
            for j, y in enumerate((-0.3, 0.25)):
                pos = (lay["table"][0] - 0.1, y, lay["top"] + 0.03)
                scene.add_fixed_box(spec, f"distractor_{j}", pos, (0.03,) * 3, (0.2, 0.3, 0.9, 1))
        px, py = lay["person"]
        scene.add_mannequin(spec, "person", (px, py, 0.0), np.pi)
        scene.add_pairs(spec, ["bottle"], ["table"])

    def bind(self, model) -> None:
        self._lay = self.layout()
        self._bottle_qpos, _ = scene.free_qpos_adr(model, "bottle")
        self._bottle = scene.body_id(model, "bottle")
        self._mouth = model.site("bottle_mouth").id
        self._cups = np.array([scene.mocap_id(model, f"cup_{i}") for i in range(N_CUPS)])
        self._person = scene.joint_qpos_adr(
            model, [f"person_{s}_{j}" for s in ("left", "right") for j in scene.MANNEQUIN_JOINTS]
        ).reshape(2, 3)
        self._dt = self.scene.embodiment.ctrl_dt

    def init(self, key, d: mjx.Data):
        p, lay = self.params, self._lay
        key_bottle, key_cups, key_target, key_time = jax.random.split(key, 4)
        jitter = jnp.asarray([*p.bottle_jitter, 0.0])
        bottle = lay["bottle"] + jax.random.uniform(key_bottle, (3,), minval=-1, maxval=1) * jitter
        cup_shift = jax.random.uniform(key_cups, (N_CUPS, 2), minval=-1, maxval=1) * p.cup_jitter
        cups = jnp.asarray(lay["cups"]).at[:, :2].add(cup_shift)
        qpos = d.qpos.at[self._bottle_qpos : self._bottle_qpos + 3].set(bottle)
        mocap = d.mocap_pos.at[self._cups].set(cups - jnp.array([0.0, 0.0, CUP_HALF[2]]))
        carry = Carry(
            target=jax.random.randint(key_target, (), 0, N_CUPS),
            point_t=jax.random.uniform(key_time, (), minval=p.point_s[0], maxval=p.point_s[1]),
            poured=jnp.zeros(()),
            wrong=jnp.zeros((), bool),
            cups=cups,
        )
        return d.replace(qpos=qpos, mocap_pos=mocap), carry

    def script(self, carry: Carry, d: mjx.Data, t):
        """The person's right arm points at the target cup once ``point_t`` has passed."""
        px, py = self._lay["person"]
        shoulder = jnp.array([px, py + 0.25, 1.40])  # its right shoulder (it faces -x)
        v = carry.cups[carry.target] - shoulder
        u = -v / jnp.linalg.norm(v)  # world -> mannequin frame (yaw pi): x, y flip
        u = jnp.array([u[0], u[1], -u[2]])
        pitch = jnp.arctan2(u[0], -u[2])
        roll = jnp.arcsin(jnp.clip(-u[1], -1.0, 1.0))
        pointing = t >= carry.point_t
        adr = self._person[1]
        qpos = d.qpos.at[adr[0]].set(jnp.where(pointing, pitch, 0.0))
        qpos = qpos.at[adr[1]].set(jnp.where(pointing, roll, 0.0)).at[adr[2]].set(0.0)
        return d.replace(qpos=qpos), carry

    def features(self, d: mjx.Data, info: TaskInfo, t) -> Features:
        axis = d.xmat[self._bottle].reshape(3, 3)[:, 2]
        return Features(
            mouth=d.site_xpos[self._mouth],
            tilt_cos=axis[2],
            held=info.grasp.holder[0] >= 0,
            t=t,
        )

    def over(self, feats: Features, carry: Carry) -> Bool[Array, " C"]:
        """Which cups the tilted bottle's mouth is over."""
        tilted = feats.tilt_cos < jnp.cos(jnp.deg2rad(self.params.tilt_deg))
        dist = jnp.linalg.norm(carry.cups[:, :2] - feats.mouth[None, :2], axis=-1)
        return tilted & (dist < self.params.over_radius) & (feats.mouth[2] > carry.cups[:, 2])

    def update(self, carry: Carry, feats: Features) -> Carry:
        over = self.over(feats, carry)
        is_target = jnp.arange(N_CUPS) == carry.target
        return carry.replace(
            poured=carry.poured + jnp.where(jnp.any(over & is_target), self._dt, 0.0),
            wrong=carry.wrong | jnp.any(over & ~is_target),
        )

    def success(self, feats: Features, carry: Carry):
        return (carry.poured >= self.params.pour_s - 1e-6) & ~carry.wrong

    def stage(self, feats: Features, carry: Carry):
        tilted = feats.tilt_cos < jnp.cos(jnp.deg2rad(self.params.tilt_deg))
        stage = jnp.where(feats.held, jnp.where(tilted, 2, 1), 0)
        return jnp.where(self.success(feats, carry), 3, stage).astype(jnp.int32)


__all__ = ["Carry", "Features", "Params", "Pour"]
