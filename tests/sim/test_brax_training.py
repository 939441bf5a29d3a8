"""The base env runs under brax's training wrappers, domain randomisation and ppo.train."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_wrappers

from hexjax import embodiment
from hexjax.compat import ensure_device_put_replicated
from hexjax.sim.env import HumanoidEnv
from hexjax.sim.randomize import RandomizeConfig, domain_randomizer, randomize_model


@functools.cache
def _env():
    return HumanoidEnv(embodiment.load("compact"))


def test_randomized_models_differ_only_in_randomized_fields():
    env = _env()
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    batched, in_axes = domain_randomizer(RandomizeConfig())(env.sys, keys)
    assert batched.body_mass.shape == (3, *env.sys.body_mass.shape)
    assert in_axes.body_mass == 0 and in_axes.geom_size is None
    ratio = np.asarray(batched.body_mass[:, 1:] / env.sys.body_mass[1:])
    assert np.all((ratio >= 0.9 - 1e-6) & (ratio <= 1.1 + 1e-6)) and np.std(ratio) > 0
    # kp scales gain and position feedback together: the PD target stays the commanded one.
    one = randomize_model(env.sys, keys[0], RandomizeConfig())
    np.testing.assert_allclose(one.actuator_gainprm[:, 0], -one.actuator_biasprm[:, 1], rtol=1e-6)


def test_runs_under_brax_training_wrappers_with_randomization():
    env = brax_wrappers.wrap(
        _env(),
        episode_length=5,
        randomization_fn=functools.partial(
            domain_randomizer(RandomizeConfig()), rng=jax.random.split(jax.random.PRNGKey(1), 2)
        ),
    )
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(2), 2))
    step = jax.jit(env.step)
    for _ in range(6):  # past the episode length: auto-reset must kick in
        state = step(state, jnp.zeros((2, _env().action_size)))
    assert state.obs.shape == (2, _env().observation_size)
    assert np.all(np.isfinite(np.asarray(state.obs)))
    assert np.all(np.asarray(state.info["steps"]) <= 5)


@pytest.mark.slow
def test_ppo_train_runs_on_the_base_env():
    from brax.training.agents.ppo import train as ppo

    ensure_device_put_replicated()
    _, params, metrics = ppo.train(
        environment=_env(),
        num_timesteps=64,
        episode_length=8,
        num_envs=4,
        num_evals=2,
        num_eval_envs=4,
        batch_size=4,
        num_minibatches=2,
        unroll_length=4,
        num_updates_per_batch=1,
        seed=0,
    )
    assert np.isfinite(float(metrics["eval/episode_reward"]))
    assert params is not None
