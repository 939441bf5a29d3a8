"""Smoke test over every registered embodiment, plus the base env's safety behaviour."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexjax import embodiment
from hexjax.sim.env import EnvConfig, HumanoidEnv, PushConfig

STAND_STEPS = 100  # 2 s at ctrl_dt = 0.02


@functools.cache
def _env(name: str) -> HumanoidEnv:
    return HumanoidEnv(embodiment.load(name))


def _stand_rollout(env: HumanoidEnv, steps: int):
    """reset, then `steps` zero actions (= hold the stand pose under PD), in one compile."""

    @jax.jit
    def run(rng):
        state = env.reset(rng)

        def body(s, _):
            s = env.step(s, jnp.zeros(env.action_size))
            return s, (env.torso_height(s.pipeline_state), s.done)

        last, (heights, dones) = jax.lax.scan(body, state, None, length=steps)
        return state, last, heights, dones

    return run(jax.random.PRNGKey(0))


@pytest.mark.parametrize("name", embodiment.names())
def test_reset_step_and_stand_for_two_seconds(name):
    env = _env(name)
    first, last, heights, dones = _stand_rollout(env, STAND_STEPS)
    assert first.obs.shape == (env.observation_size,)
    assert last.obs.shape == (env.observation_size,)
    assert np.all(np.isfinite(np.asarray(last.obs)))
    assert np.all(np.isfinite(np.asarray(last.pipeline_state.qpos)))
    assert not np.any(np.asarray(dones)), "fell (or went non-finite) while holding the stand pose"
    h0 = float(env.torso_height(first.pipeline_state))
    assert float(np.min(heights)) > 0.8 * h0
    assert float(last.reward) > 1.5  # alive (1) + upright (~1)
    assert set(last.metrics) == {"reward/alive", "reward/upright"}


def test_non_finite_physics_terminates_without_nan():
    env = _env("compact")
    state = jax.jit(env.reset)(jax.random.PRNGKey(1))
    bad = state.pipeline_state.replace(qvel=state.pipeline_state.qvel.at[0].set(jnp.nan))
    after = jax.jit(env.step)(state.replace(pipeline_state=bad), jnp.zeros(env.action_size))
    assert float(after.done) == 1.0
    assert bool(after.info["env"].nonfinite)
    assert np.all(np.isfinite(np.asarray(after.obs)))
    assert float(after.reward) == 0.0


def test_fall_terminates():
    env = _env("compact")
    state = jax.jit(env.reset)(jax.random.PRNGKey(2))
    d = state.pipeline_state
    lying = d.replace(qpos=d.qpos.at[2].set(0.15))  # pelvis on the floor
    after = jax.jit(env.step)(state.replace(pipeline_state=lying), jnp.zeros(env.action_size))
    assert float(after.done) == 1.0
    assert not bool(after.info["env"].nonfinite)


def test_push_changes_base_velocity_and_latency_delays_actions():
    cfg = EnvConfig(max_latency_steps=1, push=PushConfig(enabled=True, interval_s=(0.02, 0.02)))
    env = HumanoidEnv(embodiment.load("compact"), cfg)
    state = jax.jit(env.reset)(jax.random.PRNGKey(3))
    state = state.replace(info={"env": state.info["env"].replace(latency=jnp.asarray(1))})
    action = jnp.full(env.action_size, 0.3)
    after = jax.jit(env.step)(state, action)
    # Latency 1: the applied action is the previous one (zeros), the new one waits in the queue.
    np.testing.assert_array_equal(after.info["env"].last_action, jnp.zeros(env.action_size))
    np.testing.assert_array_equal(after.info["env"].action_queue[-1], action)
    # A push every control step: base speed jumps well above what standing produces.
    speed = float(jnp.linalg.norm(after.pipeline_state.qvel[:2]))
    assert speed > 0.1


def test_config_validation():
    from hexjax.errors import ConfigError

    with pytest.raises(ConfigError, match="action_scale"):
        EnvConfig(action_scale=0.0)
    with pytest.raises(ConfigError, match="fall_height_fraction"):
        EnvConfig(fall_height_fraction=1.5)
