"""The MJX environment base: brax's ``Env`` interface over an ``Embodiment``.

``HumanoidEnv`` owns what every hexjax environment shares: PD position control at ``ctrl_dt``
over physics substeps at ``sim_dt``, actions in [-1, 1] scaled around the standing pose, pushes,
action latency, termination on a fall and on non-finite physics (the last finite physics state is
kept, so NaN never propagates into a batch), and observations built from the canonical part state.
Subclasses (skills, tasks) override ``_reward_terms``, ``_extra_obs`` (with
``_extra_obs_blocks``, the names and sizes of its entries) and ``_limits`` (named early
terminations). Each step's metrics say why an episode ended (``end/<cause>``: ``fall``,
``nonfinite`` and each limit, 1 at the step that ends it), so that brax's episode metrics give
the share of training episodes each cause ended (``episode/end/<cause>``; those reaching the
episode length end on none).

The environment's own carry is one typed struct, ``EnvInfo``, stored under ``state.info["env"]``;
the rest of ``state.info`` belongs to brax's wrappers (episode counters, auto-reset copies).
Domain randomisation of the model itself (friction, masses, gains) is a brax ``randomization_fn``
(see ``hexjax.sim.randomize``) that the wrappers apply to ``env.sys``.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from flax import struct
from jaxtyping import Array, Float
from mujoco import mjx

from hexjax.embodiment import state as part_state
from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError


@dataclass(frozen=True)
class PushConfig:
    enabled: bool = True  # random horizontal kicks to the base (floating-base robots only)
    interval_s: tuple[float, float] = (5.0, 10.0)  # time between pushes, uniform
    max_speed: float = 0.5  # m/s added to the base's horizontal velocity


@dataclass(frozen=True)
class EnvConfig:
    action_scale: float = 0.5  # rad of joint target per unit action, around the stand pose
    reset_noise: float = 0.02  # uniform joint-position noise at reset (rad)
    fall_height_fraction: float = 0.6  # fall: torso below this fraction of its standing height
    fall_tilt_cos: float = 0.5  # fall: torso z-axis' world-z component below this (60 deg)
    max_latency_steps: int = 0  # actions delayed by 0..N control steps, drawn per episode
    push: PushConfig = PushConfig(enabled=False)  # random base pushes: whether, how often, how hard
    # Physics step (s); None keeps the model's (0.002). A larger step means fewer MJX steps per
    # control step: 0.004 halves the physics cost of an env step (robots stand stably at 0.004
    # and 0.005 in C MuJoCo). Must divide the embodiment's ctrl_dt.
    sim_dt: float | None = None
    # Precision of the matrix products in everything the env computes (physics, observations,
    # rewards, and what runs inside its step, such as a task's whole-body controllers):
    # "highest" keeps float32 products float32 on every device; "default" is JAX's default,
    # which on A100 and H100 GPUs rounds their operands to TF32 (10-bit mantissa). The CPU
    # computes float32 either way. Under TF32 the released compact controllers solved 66 % of
    # 256 kneel_pick episodes on an H100, against 99.6 % with every product float32 and 100 %
    # on the CPU (BENCHMARKS.md, thirty-second session).
    matmul_precision: Literal["highest", "default"] = "highest"

    def __post_init__(self):
        if self.sim_dt is not None and self.sim_dt <= 0:
            raise ConfigError(f"sim_dt must be > 0, got {self.sim_dt}")
        if self.action_scale <= 0:
            raise ConfigError(f"action_scale must be > 0, got {self.action_scale}")
        if not 0 < self.fall_height_fraction < 1:
            raise ConfigError(
                f"fall_height_fraction must be in (0, 1), got {self.fall_height_fraction}"
            )
        if self.max_latency_steps < 0:
            raise ConfigError(f"max_latency_steps must be >= 0, got {self.max_latency_steps}")
        if self.matmul_precision not in ("highest", "default"):
            raise ConfigError(
                f"matmul_precision must be 'highest' or 'default', got {self.matmul_precision!r}"
            )


def with_env_precision(method):
    """Run an env method (``self.config`` an ``EnvConfig``) with its matrix products at the
    env's ``matmul_precision``: it is read when the method is traced, so it holds inside any
    jit, scan or training loop the method ends up in, and for nothing outside it."""

    @functools.wraps(method)
    def wrapped(self, *args, **kwargs):
        with jax.default_matmul_precision(self.config.matmul_precision):
            return method(self, *args, **kwargs)

    return wrapped


@struct.dataclass
class EnvInfo:
    """Per-env carry of ``HumanoidEnv``."""

    rng: jax.Array
    step: jax.Array  # control steps since reset
    last_action: jax.Array  # (A,) the action applied at the previous step
    action_queue: jax.Array  # (L + 1, A) pending actions for latency, oldest first
    latency: jax.Array  # () int, this episode's delay in control steps
    next_push: jax.Array  # () int, control step of the next push
    nonfinite: jax.Array  # () bool, physics went non-finite this step


def any_of(flags: dict[str, jax.Array]) -> jax.Array:
    """Whether any of the named bools is True (False for none): one episode end of many."""
    if not flags:
        return jnp.zeros((), bool)
    return jnp.any(jnp.stack(list(flags.values())))


def delay_action(
    queue: Float[Array, "L1 A"], action: Float[Array, " A"], latency: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Push ``action`` into the queue of the last L + 1 actions; return the one ``latency`` old."""
    queue = jnp.concatenate([queue[1:], action[None]], axis=0)
    return queue, queue[-1 - latency]


class HumanoidEnv(Env):
    """Base MJX environment of one embodiment: brax ``Env`` with ``reset`` and ``step``."""

    def __init__(self, embodiment: Embodiment, config: EnvConfig = EnvConfig()):
        self.embodiment = embodiment
        self.config = config
        m = embodiment.mj_model
        self._n_substeps = embodiment.n_substeps
        if config.sim_dt is not None:
            self._n_substeps = round(embodiment.ctrl_dt / config.sim_dt)
            exact = abs(self._n_substeps * config.sim_dt - embodiment.ctrl_dt) < 1e-9
            if self._n_substeps < 1 or not exact:
                raise ConfigError(
                    f"sim_dt {config.sim_dt} must divide {embodiment.name}'s ctrl_dt "
                    f"{embodiment.ctrl_dt} (e.g. 0.002, 0.004, 0.005)"
                )
            m = copy.copy(m)
            m.opt.timestep = config.sim_dt
        self.sys = mjx.put_model(m)  # `sys`: the name brax's DR wrapper sets
        self.layout = part_state.layout(embodiment)
        self._default_qpos = jnp.asarray(embodiment.default_qpos, jnp.float32)
        self._default_ctrl = jnp.asarray(embodiment.default_ctrl, jnp.float32)
        self._ctrl_lo = jnp.asarray(m.actuator_ctrlrange[:, 0], jnp.float32)
        self._ctrl_hi = jnp.asarray(m.actuator_ctrlrange[:, 1], jnp.float32)
        # Joint-position noise only on actuated hinge/slide joints (never the free joint).
        self._noise_adr = jnp.asarray(embodiment.qpos_adr(embodiment.joint_names))
        self._torso = embodiment.site_id("torso")
        # Set-up facts come from C MuJoCo: an un-jitted MJX forward costs minutes on a CPU.
        data = mujoco.MjData(m)
        data.qpos[:] = embodiment.default_qpos
        mujoco.mj_forward(m, data)
        self._stand_height = float(data.site_xpos[self._torso, 2])
        self._obs_index = np.flatnonzero(self.layout.state_index.reshape(-1) >= 0)

    # --- brax Env interface --------------------------------------------------------------------
    @property
    def action_size(self) -> int:
        return self.embodiment.mj_model.nu

    @property
    def observation_size(self) -> int:
        return sum(size for _, size in self.observation_blocks())

    def observation_blocks(self) -> tuple[tuple[str, int], ...]:
        """The observation vector as named consecutive blocks ``(name, size)``: what lets a
        policy trained on one env's observations start on another's (``hexjax.wbc.warm_start``).
        """
        base = (("parts", int(self._obs_index.size)), ("last_action", int(self.action_size)))
        return base + tuple((name, int(size)) for name, size in self._extra_obs_blocks())

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.embodiment.ctrl_dt

    @with_env_precision
    def reset(self, rng: jax.Array) -> State:
        key_noise, key_latency, key_push, key_next = jax.random.split(rng, 4)
        del rng
        qpos = self._default_qpos.at[self._noise_adr].add(
            jax.random.uniform(key_noise, self._noise_adr.shape, minval=-1.0, maxval=1.0)
            * self.config.reset_noise
        )
        data = mjx.make_data(self.sys).replace(qpos=qpos, ctrl=self._default_ctrl)
        data = mjx.forward(self.sys, data)
        info = EnvInfo(**self._initial_env_fields(key_latency, key_push, key_next))
        return State(
            pipeline_state=data,
            obs=self._observation(data, info),
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics=self._initial_metrics(data, info),
            info={"env": info},
        )

    @with_env_precision
    def step(self, state: State, action: jax.Array) -> State:
        info: EnvInfo = state.info["env"]
        key_kick, key_wait, key_next = jax.random.split(info.rng, 3)
        action = jnp.clip(action, -1.0, 1.0)
        queue, applied = delay_action(info.action_queue, action, info.latency)
        data = self._maybe_push(state.pipeline_state, info, key_kick)
        data = self._physics(data, self._ctrl(applied))
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        # Keep the last finite physics state: NaN must never reach the batch or the optimiser.
        data = jax.tree.map(
            lambda new, old: jnp.where(finite, new, old), data, state.pipeline_state
        )
        info = self._advance_info(info, key_next, key_wait, queue, applied)
        info = info.replace(nonfinite=~finite)
        terms = self._reward_terms(state.pipeline_state, data, applied, info)
        reward = sum(terms.values(), jnp.zeros(()))
        ends = self._episode_ends(data, info, finite)
        done = any_of(ends).astype(jnp.float32)
        # Keep keys other code added (brax's EvalWrapper adds "reward" at reset).
        metrics = {
            **state.metrics,
            **{f"reward/{k}": v for k, v in terms.items()},
            **{f"end/{k}": v.astype(jnp.float32) for k, v in ends.items()},
        }
        return state.replace(
            pipeline_state=data,
            obs=self._observation(data, info),
            reward=jnp.where(finite, reward, 0.0),
            done=done,
            metrics=metrics,
            info={**state.info, "env": info},
        )

    # --- pieces --------------------------------------------------------------------------------
    def _initial_metrics(self, data: mjx.Data, info) -> dict[str, jax.Array]:
        """A reset state's metrics: every reward term and end cause, at zero (``step`` fills
        the same keys, as brax's scans and episode sums need)."""
        ends = self._episode_ends(data, info, jnp.ones((), bool))
        return {
            **{f"reward/{k}": jnp.zeros(()) for k in self._reward_names()},
            **{f"end/{k}": jnp.zeros(()) for k in ends},
        }

    def _episode_ends(self, data: mjx.Data, info, finite: jax.Array) -> dict[str, jax.Array]:
        """What ends the episode at ``data``, by cause (each a bool; ``done`` is any of them):
        a fall, non-finite physics, and each of the subclass's ``_limits``."""
        return {"fall": self._fallen(data), "nonfinite": ~finite, **self._limits(data, info)}

    def _initial_env_fields(
        self, key_latency: jax.Array, key_push: jax.Array | None, key_next: jax.Array
    ) -> dict[str, jax.Array]:
        """The ``EnvInfo`` fields at reset; subclasses with a larger carry add their own.

        ``key_push=None`` schedules no push (for envs that never push).
        """
        n, max_latency = self.action_size, self.config.max_latency_steps
        zero = jnp.zeros((), jnp.int32)
        no_push = jnp.full((), jnp.iinfo(jnp.int32).max, jnp.int32)
        return dict(
            rng=key_next,
            step=zero,
            last_action=jnp.zeros(n),
            action_queue=jnp.zeros((max_latency + 1, n)),
            latency=jax.random.randint(key_latency, (), 0, max_latency + 1),
            next_push=no_push if key_push is None else self._draw_push_step(key_push, zero),
            nonfinite=jnp.zeros((), bool),
        )

    def _ctrl(self, action: Float[Array, " A"]) -> Float[Array, " nu"]:
        """Actions in [-1, 1] -> PD targets around the standing pose, inside the ctrl range."""
        target = self._default_ctrl + self.config.action_scale * action
        return jnp.clip(target, self._ctrl_lo, self._ctrl_hi)

    @with_env_precision  # also called on its own (WholeBodyController.step)
    def _physics(self, data: mjx.Data, ctrl: jax.Array) -> mjx.Data:
        data = data.replace(ctrl=ctrl)
        return jax.lax.fori_loop(0, self._n_substeps, lambda _, d: mjx.step(self.sys, d), data)

    def _advance_info(
        self,
        info: EnvInfo,
        key_next: jax.Array,
        key_push: jax.Array,
        queue: jax.Array,
        applied: Float[Array, " A"],
    ) -> EnvInfo:
        """``info`` one control step on: the step count, the latency queue and the action it let
        through (``delay_action``'s outputs), and the next push drawn once this step's is due."""
        now = info.step + 1
        due = now >= info.next_push
        return info.replace(
            rng=key_next,
            step=now,
            last_action=applied,
            action_queue=queue,
            next_push=jnp.where(due, self._draw_push_step(key_push, now), info.next_push),
        )

    def _draw_push_step(self, key: jax.Array, now: jax.Array) -> jax.Array:
        lo, hi = self.config.push.interval_s
        wait = jax.random.uniform(key, (), minval=lo, maxval=hi) / self.dt
        return now + jnp.maximum(wait.astype(jnp.int32), 1)

    def _maybe_push(self, data: mjx.Data, info: EnvInfo, key: jax.Array) -> mjx.Data:
        if not (self.config.push.enabled and self.embodiment.floating_base):
            return data
        angle = jax.random.uniform(key, (), minval=-jnp.pi, maxval=jnp.pi)
        kick = self.config.push.max_speed * jnp.array([jnp.cos(angle), jnp.sin(angle)])
        kick = jnp.where(info.step + 1 >= info.next_push, kick, 0.0)
        return data.replace(qvel=data.qvel.at[:2].add(kick))

    def torso_height(self, data: mjx.Data) -> jax.Array:
        return data.site_xpos[self._torso, 2]

    def torso_up_z(self, data: mjx.Data) -> jax.Array:
        """World-z component of the torso's z axis (1 upright, 0 lying)."""
        return data.site_xmat[self._torso].reshape(3, 3)[2, 2]

    def _fallen(self, data: mjx.Data) -> jax.Array:
        low = self.torso_height(data) < self.config.fall_height_fraction * self._stand_height
        tilted = self.torso_up_z(data) < self.config.fall_tilt_cos
        return low | tilted

    def part_state(self, data: mjx.Data) -> part_state.PartState:
        return part_state.read_data(self.layout, data)

    def _observation(self, data: mjx.Data, info: EnvInfo) -> jax.Array:
        parts = self.part_state(data).values.reshape(-1)[self._obs_index]
        return jnp.concatenate([parts, info.last_action, self._extra_obs(data, info)])

    # --- hooks for subclasses ------------------------------------------------------------------
    def _reward_names(self) -> tuple[str, ...]:
        return ("alive", "upright")

    def _reward_terms(
        self, prev: mjx.Data, data: mjx.Data, action: jax.Array, info: EnvInfo
    ) -> dict[str, jax.Array]:
        """Per-term rewards (already scaled); the base env rewards staying up."""
        return {"alive": jnp.ones(()), "upright": self.torso_up_z(data)}

    def _extra_obs_blocks(self) -> tuple[tuple[str, int], ...]:
        """``(name, size)`` of each part of ``_extra_obs``, in order."""
        return ()

    def _extra_obs_size(self) -> int:
        return sum(size for _, size in self._extra_obs_blocks())

    def _extra_obs(self, data: mjx.Data, info: EnvInfo) -> jax.Array:
        return jnp.zeros((0,))

    def _limits(self, data: mjx.Data, info: EnvInfo) -> dict[str, jax.Array]:
        """Early terminations other than a fall, by name (hook; each a bool that ends the
        episode when True; the names must not depend on the state)."""
        return {}

    def _terminated(self, data: mjx.Data, info: EnvInfo) -> jax.Array:
        """Whether any of ``_limits`` ends the episode at ``data``."""
        return any_of(self._limits(data, info))
