"""Smoke test over every registered embodiment, plus the base env's safety behaviour.

MJX compiles dominate on the CPU, so each robot's ``reset`` and ``step`` are compiled once and
shared by every test that uses that robot.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from hexjax import embodiment
from hexjax.errors import ConfigError
from hexjax.sim.env import EnvConfig, EnvInfo, HumanoidEnv, PushConfig, delay_action

STAND_STEPS = 100  # 2 s at ctrl_dt = 0.02
# Each robot costs 20-30 s of MJX compiles on the 2-core CPU. The default run keeps one of each
# kind (legged built-in, wheeled, a Unitree model); the rest run with -m slow. Every robot's
# stand pose is also held in C MuJoCo by tests/embodiment.
DEFAULT_SMOKE = ("compact", "wheeled", "g1")


@functools.cache
def _compiled(name: str):
    env = HumanoidEnv(embodiment.load(name))
    jit_reset = jax.jit(env.reset)

    def reset(rng):
        # brax's EvalWrapper adds a "reward" metric at reset; step must carry it through.
        state = jit_reset(rng)
        return state.replace(metrics={**state.metrics, "reward": state.reward})

    return env, reset, jax.jit(env.step)


@pytest.mark.parametrize(
    "name",
    [
        n if n in DEFAULT_SMOKE else pytest.param(n, marks=pytest.mark.slow)
        for n in embodiment.names()
    ],
)
def test_reset_step_and_stand_for_two_seconds(name):
    env, reset, step = _compiled(name)
    state = reset(jax.random.PRNGKey(0))
    assert state.obs.shape == (env.observation_size,)
    h0 = float(env.torso_height(state.pipeline_state))
    zero = jnp.zeros(env.action_size)  # zero action = the stand pose as PD target
    heights = []
    for _ in range(STAND_STEPS):
        state = step(state, zero)
        assert float(state.done) == 0.0, "fell (or went non-finite) while holding the stand pose"
        heights.append(float(env.torso_height(state.pipeline_state)))
    assert state.obs.shape == (env.observation_size,)
    assert np.all(np.isfinite(np.asarray(state.obs)))
    assert np.all(np.isfinite(np.asarray(state.pipeline_state.qpos)))
    assert min(heights) > 0.8 * h0
    assert float(state.reward) > 1.5  # alive (1) + upright (~1)
    assert set(state.metrics) == {
        "reward/alive", "reward/upright", "reward", "end/fall", "end/nonfinite"
    }  # fmt: skip
    assert float(state.metrics["end/fall"]) == float(state.metrics["end/nonfinite"]) == 0.0


def test_non_finite_physics_terminates_without_nan():
    env, reset, step = _compiled("compact")
    state = reset(jax.random.PRNGKey(1))
    bad = state.pipeline_state.replace(qvel=state.pipeline_state.qvel.at[0].set(jnp.nan))
    after = step(state.replace(pipeline_state=bad), jnp.zeros(env.action_size))
    assert float(after.done) == 1.0
    assert bool(after.info["env"].nonfinite)
    assert float(after.metrics["end/nonfinite"]) == 1.0
    assert np.all(np.isfinite(np.asarray(after.obs)))
    assert float(after.reward) == 0.0


def test_fall_terminates():
    env, reset, step = _compiled("compact")
    state = reset(jax.random.PRNGKey(2))
    d = state.pipeline_state
    lying = d.replace(qpos=d.qpos.at[2].set(0.15))  # pelvis on the floor
    after = step(state.replace(pipeline_state=lying), jnp.zeros(env.action_size))
    assert float(after.done) == 1.0
    assert not bool(after.info["env"].nonfinite)
    # The cause is in the step's metrics: brax's episode sums make it a share of ended episodes.
    assert float(after.metrics["end/fall"]) == 1.0
    assert float(after.metrics["end/nonfinite"]) == 0.0


def test_latency_queue_applies_the_action_latency_steps_old():
    queue = jnp.zeros((3, 2))  # latency up to 2 steps
    applied = []
    for t in range(1, 5):
        queue, a = delay_action(queue, jnp.full(2, float(t)), jnp.asarray(2))
        applied.append(float(a[0]))
    assert applied == [0.0, 0.0, 1.0, 2.0]
    queue, a = delay_action(queue, jnp.full(2, 5.0), jnp.asarray(0))
    assert float(a[0]) == 5.0


def test_push_kicks_the_base_only_when_due():
    env = HumanoidEnv(
        embodiment.load("compact"), EnvConfig(push=PushConfig(enabled=True, max_speed=0.5))
    )
    # No reset (an eager mjx.forward takes a minute here): a push reads only qvel and the step.
    data = mjx.make_data(env.sys).replace(qvel=jnp.linspace(-1.0, 1.0, env.sys.nv))
    info = EnvInfo(**env._initial_env_fields(*jax.random.split(jax.random.PRNGKey(3), 3)))
    due = env._maybe_push(data, info.replace(next_push=info.step + 1), jax.random.PRNGKey(4))
    np.testing.assert_allclose(float(jnp.linalg.norm(due.qvel[:2] - data.qvel[:2])), 0.5, rtol=1e-5)
    np.testing.assert_array_equal(due.qvel[2:], data.qvel[2:])
    later = env._maybe_push(data, info.replace(next_push=info.step + 50), jax.random.PRNGKey(4))
    np.testing.assert_array_equal(later.qvel, data.qvel)


def test_config_validation():
    with pytest.raises(ConfigError, match="action_scale"):
        EnvConfig(action_scale=0.0)
    with pytest.raises(ConfigError, match="fall_height_fraction"):
        EnvConfig(fall_height_fraction=1.5)
    with pytest.raises(ConfigError, match="max_latency_steps"):
        EnvConfig(max_latency_steps=-1)
