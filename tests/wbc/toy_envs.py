"""Tiny pure-JAX brax envs for testing the WBC learners without MJX.

``PointMassReach``: a point in the plane, driven by velocity actions, must reach a random target.
``VelocityImitation``: the same point with no task reward; its AMP features are its velocity, so a
policy earns style reward by moving the way an expert moves.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

DT = 0.1
MAX_SPEED = 1.0


class PointMassReach(Env):
    """Observation (pos, target) in R^4, action a velocity in [-1, 1]^2, reward 1 - |pos - target|.

    A random policy wanders around its start (per-step reward about 0.3); an optimal one reaches
    any target within 15 steps and then earns nearly 1 per step.
    """

    def reset(self, rng: jax.Array) -> State:
        key_pos, key_target = jax.random.split(rng)
        pos = jax.random.uniform(key_pos, (2,), minval=-1.0, maxval=1.0)
        target = jax.random.uniform(key_target, (2,), minval=-1.0, maxval=1.0)
        carry = jnp.concatenate([pos, target])  # (4,)
        zero = jnp.zeros(())
        return State(pipeline_state=carry, obs=carry, reward=zero, done=zero)

    def step(self, state: State, action: jax.Array) -> State:
        pos, target = state.pipeline_state[:2], state.pipeline_state[2:]
        pos = jnp.clip(pos + DT * MAX_SPEED * action, -2.0, 2.0)
        carry = jnp.concatenate([pos, target])
        reward = 1.0 - jnp.linalg.norm(pos - target)
        return state.replace(pipeline_state=carry, obs=carry, reward=reward)

    @property
    def observation_size(self) -> int:
        return 4

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "toy"


EXPERT_VELOCITY = (0.6, -0.3)


class VelocityImitation(Env):
    """Observation: the current velocity (2,). AMP features: the same velocity. Task reward 0.

    The velocity after a step is ``MAX_SPEED * action``, so the policy controls its features
    directly, and the discriminator can only be fooled by moving at the expert's velocity.
    """

    def reset(self, rng: jax.Array) -> State:
        vel = jax.random.uniform(rng, (2,), minval=-1.0, maxval=1.0)
        zero = jnp.zeros(())
        return State(
            pipeline_state=vel, obs=vel, reward=zero, done=zero, info={"amp_features": vel}
        )

    def step(self, state: State, action: jax.Array) -> State:
        vel = MAX_SPEED * action
        info = {**state.info, "amp_features": vel}
        return state.replace(pipeline_state=vel, obs=vel, reward=jnp.zeros(()), info=info)

    @property
    def observation_size(self) -> int:
        return 2

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "toy"


def expert_velocity_pairs(key: jax.Array, count: int, noise: float = 0.05) -> jax.Array:
    """``count`` expert (s, s') pairs, shape (count, 4): the expert velocity plus a little noise."""
    base = jnp.tile(jnp.asarray(EXPERT_VELOCITY), 2)  # (4,)
    return base + noise * jax.random.normal(key, (count, 4))
