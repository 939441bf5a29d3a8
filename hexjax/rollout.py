"""The hierarchical rollout: VLA, lower level, MJX physics and head camera in one jitted program.

Every ``replan_every`` control steps the HEX policy reads a batch of task envs (head-camera image
rendered in the graph, canonical proprioception normalised with the run's statistics, the task's
instruction) and denoises an action chunk for all of them in one call; the history query cache
rides in the carry, so past frames are never re-encoded. The first ``replan_every`` steps of the
chunk are executed through ``hexjax.sim.tasks.actions.decode``: arm, hand, head and waist targets
go to the PD servos, the ``others`` entries become the lower-body command that the legs (or the
wheeled base) follow. With ``blend_steps`` > 0, arm and hand targets move linearly from the last
executed targets into each new chunk over that many steps (HEX interpolates arm and hand actions
at inference; the head, the waist and the command switch at once).

The two halves of a chunk are public so that other drivers step the same hierarchy one control
step at a time (the live viewer): ``plan_chunk`` samples and decodes one chunk for a batch,
``execute_step`` blends and executes one of its steps. ``rollout`` is those two in a scan.

    vla = VLA.from_checkpoint("runs/vla_small")
    env = registry.make_env("pour", "compact", TaskConfig(camera=vla.camera()))
    run = jit_rollout(env, vla, n_envs=256, steps=600)  # rollout, compiled once
    final, trace = run(key)
    success_rate = final.info["task"].success.mean()

``jit_rollout`` passes the policy's parameters to the compiled program as an argument; a jitted
closure over ``vla`` (``jax.jit(lambda k: rollout(env, vla, k, ...))``) would compile every weight
into the program as a constant.

Legs: legged robots move through the task env's kinematic base (``hexjax.sim.tasks.locomotion``)
or, in an env made with ``controllers="ckpts/<robot>"``, on the released whole-body controllers;
the command interface is the controller's, so the rollout is the same for both. Shapes: ``B``
envs, ``T`` chunk, ``nu`` actuators.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from flax import struct
from jaxtyping import Array, Float

from hexjax.data.normalize import NormStats
from hexjax.embodiment.parts import PART_INDEX
from hexjax.errors import ConfigError
from hexjax.sim.camera import CameraConfig
from hexjax.sim.tasks import actions as task_actions
from hexjax.sim.tasks.base import TaskAction, TaskEnv
from hexjax.sim.tasks.locomotion import LegCommand
from hexjax.vla.batch import HistoryCache, Observation, PolicyOutput
from hexjax.vla.config import HexConfig
from hexjax.vla.policy import HexPolicy
from hexjax.vla.tokenizer import ByteTokenizer

BLENDED_PARTS = ("left_arm", "right_arm", "left_hand", "right_hand")


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    replan_every: int = 20  # control steps executed per chunk: the data's history stride
    blend_steps: int = 5  # arm/hand interpolation into a new chunk (0: jump to it)
    flow_steps: int | None = None  # Euler steps of the sampler (None: the model config's)

    def __post_init__(self):
        if self.replan_every < 1:
            raise ConfigError(f"replan_every must be >= 1, got {self.replan_every}")
        if self.blend_steps < 0:
            raise ConfigError(f"blend_steps must be >= 0, got {self.blend_steps}")


@dataclasses.dataclass(frozen=True, eq=False)
class VLA:
    """A HEX policy with its parameters and normalisation statistics (what the rollout runs)."""

    policy: HexPolicy
    params: Any
    stats: NormStats
    config: RolloutConfig = RolloutConfig()

    @property
    def model_config(self) -> HexConfig:
        return self.policy.config

    @classmethod
    def from_checkpoint(cls, path: str | Path, step: int | None = None, **overrides) -> VLA:
        """A ``python -m hexjax.train_vla`` run; ``replan_every`` defaults to its history stride."""
        from hexjax.vla import checkpoint

        loaded = checkpoint.load_policy(path, step)
        stride = loaded.sidecar.get("train", {}).get("history_stride", RolloutConfig.replan_every)
        config = RolloutConfig(**{"replan_every": int(stride), **overrides})
        return cls(loaded.policy, loaded.params, loaded.stats, config)

    def camera(self, **overrides) -> CameraConfig:
        """The head-camera config whose images this model reads."""
        size = self.model_config.vlm.image_size
        return CameraConfig(width=size, height=size, **overrides)

    def check_robot(self, robot: str) -> None:
        """Refuse a robot the policy was not trained on (its embodiment ids are the run's)."""
        trained = self.stats.embodiments
        if robot not in trained:
            raise ConfigError(
                f"the VLA run was trained on {', '.join(trained)}, not {robot!r}: pass --robot "
                f"{trained[0]} (or another of those), or fine-tune the run with data of {robot!r} "
                "(python -m hexjax.train_vla --init RUN), which adds the robot"
            )

    def check(self, env: TaskEnv) -> None:
        """Refuse an env this policy cannot drive (names the fix)."""
        cfg = self.model_config
        camera = env.camera_config
        if camera is None or (camera.height, camera.width) != (cfg.vlm.image_size,) * 2:
            got = "no camera" if camera is None else f"{camera.height}x{camera.width} images"
            raise ConfigError(
                f"the env renders {got} but the policy reads {cfg.vlm.image_size}x"
                f"{cfg.vlm.image_size}; build it with TaskConfig(camera=vla.camera())"
            )
        self.check_robot(env.task.robot)
        if self.config.replan_every > cfg.action.chunk_len:
            raise ConfigError(
                f"replan_every ({self.config.replan_every}) exceeds the action chunk "
                f"({cfg.action.chunk_len}); lower it"
            )


@struct.dataclass
class Carry:
    """What the rollout carries from one chunk to the next (batched over envs)."""

    state: State
    cache: HistoryCache
    targets: Float[Array, "B nu"]  # the targets executed last (the start of the blend)


def observe(env: TaskEnv, vla: VLA, state: State, tokens, token_mask) -> Observation:
    """The policy's observation of a batch of task states (normalised proprioception)."""
    b = state.obs.shape[0]
    emb_id = jnp.full((b,), vla.stats.index(env.task.robot), jnp.int32)
    ps = jax.vmap(env.part_state)(state.pipeline_state)
    mask = jnp.asarray(task_actions.mask(env.layout))
    return Observation(
        image=state.info["task"].image,
        tokens=jnp.broadcast_to(tokens, (b, tokens.shape[-1])),
        token_mask=jnp.broadcast_to(token_mask, (b, token_mask.shape[-1])),
        state=vla.stats.normalize_state(ps.values, ps.mask, emb_id),
        state_mask=ps.mask,
        part_present=ps.present,
        embodiment_id=emb_id,
        action_dim_mask=jnp.broadcast_to(mask, (b, *mask.shape)),
    )


def blend_weights(env: TaskEnv, steps: int, blend_steps: int) -> Float[Array, "T nu"]:
    """Per step and actuator: the weight of the new chunk (ramps over ``blend_steps`` for arm and
    hand actuators, 1 for the rest)."""
    blended = np.isin(env.layout.act_part, [PART_INDEX[p] for p in BLENDED_PARTS])
    ramp = np.minimum(1.0, np.arange(1, steps + 1) / max(blend_steps, 1))
    ramp = ramp if blend_steps else np.ones(steps)
    return jnp.asarray(np.where(blended[None], ramp[:, None], 1.0), jnp.float32)


def instruction_tokens(vla: VLA, instruction: str) -> tuple[jax.Array, jax.Array]:
    """The instruction as the policy's token ids and mask, ``(L,)`` each."""
    tok, tok_mask = ByteTokenizer(vla.model_config.vlm.max_text_len).encode(instruction)
    return jnp.asarray(tok[0]), jnp.asarray(tok_mask[0])


@struct.dataclass
class Plan:
    """One decoded action chunk of a batch (before blending) and the policy output behind it."""

    targets: Float[Array, "B T nu"]  # absolute actuator targets per chunk step
    command: LegCommand  # (B, T) lower-body command per chunk step
    output: PolicyOutput  # normalised actions, UPP forecast, routing, the updated cache


def plan_chunk(
    env: TaskEnv,
    vla: VLA,
    state: State,
    cache: HistoryCache,
    fallback: Float[Array, "B nu"],
    key: jax.Array,
    tokens: tuple[jax.Array, jax.Array],
    steps: int | None = None,
) -> Plan:
    """Observe a batch of task states, sample one action chunk and decode its first ``steps``
    steps (``replan_every`` by default; up to the whole chunk) into targets and commands.

    ``fallback`` fills the actuators the action does not drive (the last executed targets);
    ``tokens`` is ``instruction_tokens``'s pair.
    """
    cfg = vla.config
    steps = cfg.replan_every if steps is None else steps
    b = state.obs.shape[0]
    obs = observe(env, vla, state, *tokens)
    out = vla.policy.sample_actions(vla.params, obs, cache, key, num_steps=cfg.flow_steps)
    plan = out.actions[:, :steps]  # (B, R, P, Da) normalised
    mask = jnp.asarray(task_actions.mask(env.layout))
    emb_id = jnp.full((b,), vla.stats.index(env.task.robot), jnp.int32)
    plan = vla.stats.unnormalize_actions(plan, jnp.broadcast_to(mask, plan.shape), emb_id)

    def decode(a, fallback):
        return task_actions.decode(env.layout, a, fallback)

    targets, command = jax.vmap(jax.vmap(decode, (0, None)))(plan, fallback)
    return Plan(targets=targets, command=command, output=out)


def execute_step(
    env: TaskEnv,
    state: State,
    prev: Float[Array, "B nu"],
    targets: Float[Array, "B nu"],
    command: LegCommand,
    weight: Float[Array, "1 nu"],
) -> tuple[State, Float[Array, "B nu"]]:
    """Blend one planned step from the last executed targets (``weight`` of the new one, a row
    of ``blend_weights``) and step the batch; returns the new states and the executed targets."""
    targets = prev + weight * (targets - prev)  # (B, nu)
    return jax.vmap(env.step_targets)(state, TaskAction(targets, command)), targets


def rollout(
    env: TaskEnv,
    vla: VLA,
    key: jax.Array,
    n_envs: int,
    steps: int | None = None,
    *,
    record: bool = False,
) -> tuple[State, dict[str, jax.Array]]:
    """``n_envs`` episodes of ``steps`` control steps (the task's length by default, rounded up to
    whole chunks). Returns the final states and a per-step trace ``(T, B, ...)``: stage, success,
    done, and with ``record=True`` also ``env.record``'s fields (images, canonical state, actions).

    Pure and jit-able with ``env``, ``vla``, ``n_envs``, ``steps`` and ``record`` static.
    """
    vla.check(env)
    cfg = vla.config
    steps = env.episode_steps if steps is None else steps
    n_chunks = -(-steps // cfg.replan_every)
    tokens = instruction_tokens(vla, env.task.instruction)
    weights = blend_weights(env, cfg.replan_every, cfg.blend_steps)  # (R, nu)

    key_reset, key_policy = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(key_reset, n_envs))
    carry = Carry(state, vla.policy.init_cache(n_envs), state.info["task"].ctrl)

    def execute(c: tuple[State, jax.Array], step):
        state, targets = execute_step(env, *c, *step)
        info = state.info["task"]
        trace = {"stage": info.stage, "success": info.success, "done": state.done}
        if record:
            trace |= jax.vmap(env.record)(state)
        return (state, targets), trace

    def chunk(carry: Carry, key_chunk):
        plan = plan_chunk(env, vla, carry.state, carry.cache, carry.targets, key_chunk, tokens)
        per_step = (
            jnp.swapaxes(plan.targets, 0, 1),
            jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), plan.command),
            weights[:, None],  # (R, 1, nu)
        )
        (state, last), trace = jax.lax.scan(execute, (carry.state, carry.targets), per_step)
        return Carry(state, plan.output.cache, last), trace

    keys = jax.random.split(key_policy, n_chunks)
    carry, trace = jax.lax.scan(chunk, carry, keys)  # trace: (C, R, B, ...)
    trace = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:])[:steps], trace)
    return carry.state, trace


def jit_rollout(
    env: TaskEnv, vla: VLA, n_envs: int, steps: int | None = None, *, record: bool = False
) -> Callable[[jax.Array], tuple[State, dict[str, jax.Array]]]:
    """``key -> rollout(env, vla, key, n_envs, steps, record=record)``, jitted, with ``vla``'s
    parameters an argument of the program rather than constants baked into it (baked in, they
    made ``small``'s sampler alone, bf16, 204 MB of HLO text; ``paper``'s would hold the whole
    model)."""

    @jax.jit
    def run(params, key: jax.Array):
        policy = dataclasses.replace(vla, params=params)
        return rollout(env, policy, key, n_envs, steps, record=record)

    return functools.partial(run, vla.params)


def outcomes(final: State, trace: dict[str, Any]) -> dict[str, np.ndarray]:
    """Per-episode results on the host: success, fell (ever done), highest stage reached."""
    return {
        "success": np.asarray(final.info["task"].success),
        "fell": np.asarray(trace["done"]).max(axis=0) > 0,
        "reached": np.asarray(trace["stage"]).max(axis=0),
    }


__all__ = [
    "Carry",
    "Plan",
    "RolloutConfig",
    "VLA",
    "blend_weights",
    "execute_step",
    "instruction_tokens",
    "jit_rollout",
    "observe",
    "outcomes",
    "plan_chunk",
    "rollout",
]
