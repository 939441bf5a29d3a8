"""Task 1, mirror the human's pose: a mannequin shows V, L and A arm gestures and switches.

The robot mirrors what it sees, as in a mirror: its left arm copies the mannequin's right arm.
A gesture is a pair of arm directions (shoulder -> hand, in the robot torso's heading frame):

* V: both arms up and out, 30 deg from vertical;
* L: left arm straight up, right arm straight out to the side;
* A: both arms down and out, 45 deg from vertical.

Success: after *every* switch, within ``react_s`` seconds, both arm directions come within
``tol_deg`` of the gesture's and stay there for ``hold_s`` seconds. Stage: the gesture on show
(0 before the first one). Variants: ``fast`` (switches every 1.5-2 s) and ``intervention``
(a second person behind the first keeps making random gestures).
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

GESTURES = ("V", "L", "A")
_S30, _C30, _R2 = 0.5, float(np.sqrt(3) / 2), float(np.sqrt(0.5))
# (gesture, arm, xyz) unit directions in the robot's heading frame; arm 0 left, 1 right.
DIRECTIONS = np.array(
    [
        [[0.0, _S30, _C30], [0.0, -_S30, _C30]],  # V
        [[0.0, 0.0, 1.0], [0.0, -1.0, 0.0]],  # L
        [[0.0, _R2, -_R2], [0.0, -_R2, -_R2]],  # A
    ],
    np.float32,
)
# Mannequin (shoulder pitch, roll) per gesture and arm (its left, its right): mirror images.
_MANNEQUIN = np.array(
    [
        [[0.0, np.pi - 0.52], [0.0, np.pi - 0.52]],
        [[0.0, np.pi / 2], [0.0, np.pi]],
        [[0.0, np.pi / 4], [0.0, np.pi / 4]],
    ],
    np.float32,
)


@dataclass(frozen=True)
class Params:
    switches: int = 3  # gestures shown per episode
    first_s: float = 0.5  # the first gesture appears at this time
    interval_s: tuple[float, float] = (3.0, 3.5)  # time between switches, uniform
    react_s: float = 1.5  # a matching pose must be reached this soon after a switch
    hold_s: float = 0.5  # and held this long
    tol_deg: float = 25.0
    background_person: bool = False


@struct.dataclass
class Carry:
    gesture: Int[Array, " K"]  # gesture index of each segment (consecutive ones differ)
    start: Float[Array, " K"]  # switch times (s)
    held: Float[Array, ""]  # seconds the current gesture has been matched continuously
    done: Bool[Array, " K"]  # segment k satisfied
    distract: Int[Array, " M"]  # background person's gesture sequence (intervention variant)


@struct.dataclass
class Features:
    arm_dir: Float[Array, "2 3"]  # unit shoulder -> hand directions, heading frame
    t: Float[Array, ""]


def segment(carry: Carry, t: Float[Array, ""]) -> Int[Array, ""]:
    """Index of the segment on show at time t (-1 before the first switch)."""
    return jnp.sum(t >= carry.start).astype(jnp.int32) - 1


def matches(arm_dir: Float[Array, "2 3"], gesture: Int[Array, ""], tol_deg: float) -> jax.Array:
    want = jnp.asarray(DIRECTIONS)[gesture]  # (2, 3)
    cos = jnp.sum(arm_dir * want, -1)
    return jnp.all(cos > jnp.cos(jnp.deg2rad(tol_deg)))


class MirrorPose(Task):
    name = "mirror_pose"
    instruction = "Mirror the person's arm pose."
    stages = ("rest", *(f"mirror_{g}" for g in GESTURES))
    stages_are_progress = False  # the gesture on show: the mannequin's schedule
    Params = Params
    variants = {
        "default": Params(),
        "fast": Params(switches=5, interval_s=(1.5, 2.0), react_s=1.0, hold_s=0.4),
        "intervention": Params(background_person=True),
    }
    head_pitch = 0.0

    @property
    def episode_s(self) -> float:
        p = self.params
        return p.first_s + (p.switches - 1) * p.interval_s[1] + p.react_s + p.hold_s + 0.5

    def build(self, spec) -> None:
        scene.add_mannequin(spec, "person", (1.6, 0.0, 0.0), np.pi)
        if self.params.background_person:
            scene.add_mannequin(spec, "bystander", (2.6, 0.7, 0.0), np.pi, shirt=(0.6, 0.2, 0.2, 1))

    def bind(self, model) -> None:
        emb = self.scene.embodiment
        arm0 = [emb.parts[f"{s}_arm"][0] for s in ("left", "right")]
        self._shoulder_jnt = np.array([model.joint(j).id for j in arm0], np.int32)
        self._hand = np.array([emb.site_id(f"{s}_hand") for s in ("left", "right")])
        self._torso = emb.site_id("torso")
        self._dt = emb.ctrl_dt
        people = ["person"] + (["bystander"] if self.params.background_person else [])
        self._people = {
            p: scene.joint_qpos_adr(
                model, [f"{p}_{s}_{j}" for s in ("left", "right") for j in scene.MANNEQUIN_JOINTS]
            ).reshape(2, 3)
            for p in people
        }

    def init(self, key, d: mjx.Data):
        p = self.params
        key_first, key_steps, key_gaps, key_distract = jax.random.split(key, 4)
        first = jax.random.randint(key_first, (), 0, 3)
        steps = jax.random.randint(key_steps, (p.switches - 1,), 1, 3)  # never repeat a gesture
        gesture = jnp.mod(first + jnp.concatenate([jnp.zeros(1, jnp.int32), jnp.cumsum(steps)]), 3)
        gaps = jax.random.uniform(key_gaps, (p.switches - 1,), minval=p.interval_s[0],
                                  maxval=p.interval_s[1])  # fmt: skip
        start = p.first_s + jnp.concatenate([jnp.zeros(1), jnp.cumsum(gaps)])
        carry = Carry(
            gesture=gesture.astype(jnp.int32),
            start=start,
            held=jnp.zeros(()),
            done=jnp.zeros(p.switches, bool),
            distract=jax.random.randint(key_distract, (16,), 0, 3),
        )
        return self._pose_people(d, carry, jnp.zeros(())), carry

    def _pose_people(self, d: mjx.Data, carry: Carry, t) -> mjx.Data:
        k = segment(carry, t)
        angles = jnp.asarray(_MANNEQUIN)[carry.gesture[jnp.maximum(k, 0)]]  # (2, 2)
        angles = jnp.where(k >= 0, angles, 0.0)
        qpos = d.qpos
        adr = self._people["person"]
        qpos = qpos.at[adr[:, :2]].set(angles).at[adr[:, 2]].set(0.0)
        if "bystander" in self._people:
            g = carry.distract[jnp.mod((t / 1.2).astype(jnp.int32), 16)]
            qpos = qpos.at[self._people["bystander"][:, :2]].set(jnp.asarray(_MANNEQUIN)[g])
        return d.replace(qpos=qpos)

    def script(self, carry, d, t):
        return self._pose_people(d, carry, t), carry

    def features(self, d: mjx.Data, info: TaskInfo, t) -> Features:
        rot = d.site_xmat[self._torso].reshape(3, 3)
        yaw = jnp.arctan2(rot[1, 0], rot[0, 0])
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        heading = jnp.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> heading
        vec = (d.site_xpos[self._hand] - d.xanchor[self._shoulder_jnt]) @ heading.T  # (2, 3)
        return Features(arm_dir=vec / jnp.linalg.norm(vec, axis=-1, keepdims=True), t=t)

    def update(self, carry: Carry, feats: Features) -> Carry:
        p, t, dt = self.params, feats.t, self._dt
        k = segment(carry, t)
        ok = (k >= 0) & matches(feats.arm_dir, carry.gesture[jnp.maximum(k, 0)], p.tol_deg)
        same = segment(carry, t - dt) == k  # the hold clock restarts at every switch
        held = jnp.where(ok, jnp.where(same, carry.held, 0.0) + dt, 0.0)
        in_time = t - carry.start[jnp.maximum(k, 0)] <= p.react_s + p.hold_s + 1e-6
        newly = (jnp.arange(p.switches) == k) & (held >= p.hold_s - 1e-6) & in_time
        return carry.replace(held=held, done=carry.done | newly)

    def stage(self, feats: Features, carry: Carry) -> jax.Array:
        """0 before the first gesture, else 1 + the gesture on show."""
        k = segment(carry, feats.t)
        return jnp.where(k >= 0, 1 + carry.gesture[jnp.maximum(k, 0)], 0).astype(jnp.int32)

    def success(self, feats: Features, carry: Carry) -> jax.Array:
        return jnp.all(carry.done)


__all__ = ["DIRECTIONS", "GESTURES", "Carry", "Features", "MirrorPose", "Params", "matches"]
