"""Scripted experts as programs: a fixed sequence of steps, each a pure function to a ``Goal``.

A task's expert is a tuple of ``Step``s. At every control step the active step (``lax.switch`` on
the phase index, so a batch of envs may be in different phases) reads privileged state (object
poses, the task carry: which cup the person points at, which gesture is shown) and returns a
``Goal``: where each hand should be, grip, head and waist, and a ``LegCommand`` for the legs. The
engine turns it into absolute actuator targets (arm IK, finger and head targets) and advances to
the next step when the goal reports ``done`` or the step's time budget runs out.

The expert's output is exactly a high-level policy's: per-part arm/hand/head targets plus a leg
command, so the trained whole-body controller slots in under it unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from flax import struct
from jaxtyping import Array, Bool, Float, Int
from mujoco import mjx

from hexjax.sim.tasks import locomotion
from hexjax.sim.tasks.actions import WALK_SPEED
from hexjax.sim.tasks.base import TaskAction, TaskEnv, TaskInfo
from hexjax.sim.tasks.experts.ik import ArmIK, IKConfig


@struct.dataclass
class Goal:
    hand: Float[Array, "2 3"]  # world goals of the left / right hand points
    hand_on: Bool[Array, " 2"]  # which arms the IK drives (others keep their targets)
    offset: Float[Array, "2 3"]  # hand point = hand site + offset (e.g. a held bottle's mouth)
    grip: Float[Array, " 2"]  # 0 open .. 1 closed
    rot: Float[Array, "2 4"]  # hand body orientation goals (quaternions)
    rot_on: Bool[Array, " 2"]  # which hands the orientation goal applies to
    head_pitch: Float[Array, ""]  # rad, > 0 looks down
    lean: Float[Array, ""]  # waist pitch (rad, forward)
    velocity: Float[Array, " 3"]  # base command, heading frame
    height: Float[Array, ""]  # torso height target (m)
    done: Bool[Array, ""]
    mode: Int[Array, ""] = 0  # leg skill, index into locomotion.MODES (2: kneel)


WALK = locomotion.MODES.index("walk")


@struct.dataclass
class ExpertCarry:
    phase: Int[Array, ""]
    t_phase: Float[Array, ""]  # seconds in the current phase
    targets: Float[Array, " nu"]
    grip: Float[Array, " 2"]
    home: Float[Array, " 2"]  # the base's position at reset (``View.root_xy``)


def root_xy_adr(emb) -> np.ndarray:
    """qpos addresses of the base's x, y: the wheeled base joints, else the floating root's
    (the robot's coordinates come first in a task scene)."""
    return emb.qpos_adr(emb.base_joints[:2]) if emb.base_joints else np.arange(2)


def root_vxy_adr(emb) -> np.ndarray:
    """qvel addresses of the base's x, y velocity (a free joint's linear velocity is in world
    axes, like its position)."""
    return emb.dof_adr(emb.base_joints[:2]) if emb.base_joints else np.arange(2)


def base_tolerance(env, rigid: float, stepping: float) -> float:
    """How close a base move must come to be done: ``rigid`` on the kinematic base or wheels
    (they stop where commanded), ``stepping`` on trained whole-body controllers (a walking robot
    sways by centimetres and hundredths of a radian as it steps; the arms take up the rest)."""
    return rigid if env.lower is None else stepping


@dataclass(frozen=True)
class View:
    """What a step may read (built inside the jitted step; not a pytree)."""

    d: mjx.Data
    info: TaskInfo
    carry: ExpertCarry
    env: TaskEnv
    t: Float[Array, ""]  # seconds since reset

    @property
    def hands(self) -> Float[Array, "2 3"]:
        return self.d.site_xpos[self.env.grasp_spec.hand_site]

    @property
    def base_xy(self) -> Float[Array, " 2"]:
        return self.d.site_xpos[self.env._torso, :2]

    @property
    def root_xy(self) -> Float[Array, " 2"]:
        """The base's own position (floating root or wheeled base joints): the point a turn on
        the spot keeps still, unlike the torso site, which may sit off the turning axis."""
        return self.d.qpos[root_xy_adr(self.env.embodiment)]

    @property
    def root_speed(self) -> Float[Array, ""]:
        """The base's horizontal speed (m/s)."""
        return jnp.linalg.norm(self.d.qvel[root_vxy_adr(self.env.embodiment)])

    @property
    def base_yaw(self) -> Float[Array, ""]:
        r = self.d.site_xmat[self.env._torso].reshape(3, 3)
        return jnp.arctan2(r[1, 0], r[0, 0])

    def goal(self, **kw) -> Goal:
        """A goal that keeps what it does not mention (grip) or rests (the rest); without a
        ``mode`` it walks while ``velocity`` moves the base, else stands."""
        base = dict(
            hand=self.hands,
            hand_on=jnp.zeros(2, bool),
            offset=jnp.zeros((2, 3)),
            grip=self.carry.grip,
            rot=jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (2, 1)),
            rot_on=jnp.zeros(2, bool),
            head_pitch=jnp.asarray(self.env.task.head_pitch),
            lean=jnp.zeros(()),
            velocity=jnp.zeros(3),
            height=jnp.asarray(self.env._stand_height),
            done=jnp.zeros((), bool),
        )
        flags = ("hand_on", "rot_on", "done")
        kinds = {k: bool for k in flags} | {"mode": jnp.int32}
        base.update({k: jnp.asarray(v, kinds.get(k, jnp.float32)) for k, v in kw.items()})
        if "mode" not in base:  # the rule of actions.command_from_vector: a trained stand
            moving = jnp.linalg.norm(base["velocity"]) > WALK_SPEED  # skill ignores velocity
            base["mode"] = jnp.where(moving, WALK, 0).astype(jnp.int32)
        return Goal(**base)


@dataclass(frozen=True)
class Step:
    name: str
    fn: Callable[[View], Goal]
    max_s: float = 4.0  # time budget; the program moves on when it runs out


def settle(min_s: float = 0.4, speed: float | None = 0.05, **goal):
    """A step function that holds still after a base move: done once ``min_s`` have passed and
    (unless ``speed`` is None) the base moves slower than ``speed`` m/s. A trained controller
    stops a walk with a step or two of momentum; an arm move or squat on top of that sways what
    the hands hold or tips the robot over. ``goal`` (e.g. ``mode``) passes on to ``View.goal``:
    in walk mode the legs keep stepping in place, so the base sways and only the time counts."""

    def fn(v: View) -> Goal:
        done = v.carry.t_phase > min_s
        if speed is not None:
            done = done & (v.root_speed < speed)
        return v.goal(**goal, done=done)

    return fn


class ScriptedExpert:
    """Runs a task's program on a ``TaskEnv``; ``init``/``act`` are pure (vmap and jit them)."""

    def __init__(self, env: TaskEnv, steps: Sequence[Step], ik: IKConfig | None = None):
        self.env = env
        self.steps = tuple(steps)
        self.ik = ArmIK(env.embodiment, ik or IKConfig())
        emb = env.embodiment
        self._max_s = jnp.asarray([s.max_s for s in self.steps])
        fingers = env.grasp_spec.finger_act
        self._fingers = fingers
        self._finger_lo, self._finger_hi = env.grasp_spec.finger_lo, env.grasp_spec.finger_hi
        head = [j for j in emb.parts["head"] if "pitch" in j]
        self._head = emb.actuator_ids(head) if head else np.zeros(0, np.int32)
        waist = [j for j in emb.parts["waist"] if "pitch" in j]
        self._waist = emb.actuator_ids(waist) if waist else np.zeros(0, np.int32)

    def init(self, state: State) -> ExpertCarry:
        return ExpertCarry(
            phase=jnp.zeros((), jnp.int32),
            t_phase=jnp.zeros(()),
            targets=state.info["task"].ctrl,
            grip=jnp.zeros(2),
            home=state.pipeline_state.qpos[root_xy_adr(self.env.embodiment)],
        )

    def act(self, state: State, carry: ExpertCarry) -> tuple[TaskAction, ExpertCarry]:
        env = self.env
        t = state.info["env"].step.astype(jnp.float32) * env.dt
        view = View(state.pipeline_state, state.info["task"], carry, env, t)
        branches = [lambda _, s=s: s.fn(view) for s in self.steps]
        goal = jax.lax.switch(carry.phase, branches, None)
        targets = self._targets(view, goal, carry.targets)
        advance = goal.done | (carry.t_phase + env.dt > self._max_s[carry.phase])
        last = len(self.steps) - 1
        phase = jnp.where(advance, jnp.minimum(carry.phase + 1, last), carry.phase)
        carry = ExpertCarry(
            phase=phase,
            t_phase=jnp.where(advance, 0.0, carry.t_phase + env.dt),
            targets=targets,
            grip=goal.grip,
            home=carry.home,
        )
        cmd = locomotion.command(goal.mode, goal.velocity, goal.height)
        return TaskAction(targets, cmd), carry

    def _targets(self, view: View, goal: Goal, targets: jax.Array) -> jax.Array:
        targets = self.ik.step(
            view.d, targets, goal.hand, goal.hand_on, goal.offset, goal.rot, goal.rot_on
        )
        if self._fingers.size:
            g = jnp.clip(goal.grip, 0.0, 1.0)[:, None]
            finger = self._finger_lo + g * (self._finger_hi - self._finger_lo)
            targets = targets.at[self._fingers].set(finger)
        if self._head.size:
            targets = targets.at[self._head].set(goal.head_pitch)
        if self._waist.size:
            targets = targets.at[self._waist].set(goal.lean)
        return targets


def rollout(
    env: TaskEnv, expert: ScriptedExpert, key: jax.Array, n_envs: int, steps: int | None = None
):
    """Batched expert episodes: (final states, per-step records of ``env.record``, (T, B, ...)).

    Pure and jit-able with ``env``, ``expert``, ``n_envs`` and ``steps`` static.
    """
    steps = env.episode_steps if steps is None else steps
    keys = jax.random.split(key, n_envs)
    state = jax.vmap(env.reset)(keys)
    carry = jax.vmap(expert.init)(state)

    def body(c, _):
        state, carry = c
        act, carry = jax.vmap(expert.act)(state, carry)
        state = jax.vmap(env.step_targets)(state, act)
        return (state, carry), {**jax.vmap(env.record)(state), "expert_phase": carry.phase}

    (state, carry), records = jax.lax.scan(body, (state, carry), None, length=steps)
    return state, records


def success_rate(final_state: State) -> float:
    return float(np.mean(np.asarray(final_state.info["task"].success)))
