"""AMP pieces against hand-computed values, and the AMP trainer on a toy imitation problem."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax import envs
from brax.training import networks
from toy_envs import (
    EXPERT_VELOCITY,
    PointMassReach,
    VelocityImitation,
    expert_velocity_pairs,
)

from hexjax.errors import ConfigError
from hexjax.wbc import amp
from hexjax.wbc.amp_train import AMPConfig, AMPPairWrapper, train_amp
from hexjax.wbc.ppo import PPOConfig


def close(actual, expected, tol=1e-5):
    np.testing.assert_allclose(np.asarray(actual), expected, rtol=tol, atol=tol)


# A linear discriminator D(x) = w . x + b: its input gradient is w for every sample.
LINEAR = networks.FeedForwardNetwork(init=None, apply=lambda p, x: x @ p["w"] + p["b"])
LINEAR_PARAMS = {"w": jnp.array([1.0, -2.0]), "b": jnp.array(0.5)}
EXPERT = jnp.array([[1.0, 0.0], [0.0, 1.0]])  # D = 1.5, -1.5
POLICY = jnp.array([[0.0, 0.0], [1.0, 1.0]])  # D = 0.5, -0.5


def test_least_squares_loss_by_hand():
    # expert: ((1.5 - 1)^2 + (-1.5 - 1)^2) / 2 = 3.25
    # policy: ((0.5 + 1)^2 + (-0.5 + 1)^2) / 2 = 1.25
    close(amp.least_squares_loss(jnp.array([1.5, -1.5]), jnp.array([0.5, -0.5])), 4.5)
    close(amp.least_squares_loss(jnp.ones(3), -jnp.ones(3)), 0.0)


def test_gradient_penalty_is_per_sample():
    # D(x) = sum x^2 has gradient 2x: |2 (1, 0)|^2 = 4, |2 (1, 1)|^2 = 8, mean 6.
    quadratic = lambda x: jnp.sum(jnp.square(x), axis=-1)  # noqa: E731
    close(amp.gradient_penalty(quadratic, jnp.array([[1.0, 0.0], [1.0, 1.0]])), 6.0)


def test_discriminator_loss_on_linear_d_by_hand():
    stats = amp.init_feature_stats(1)  # mean 0, std 1: normalisation is the identity
    loss, metrics = amp.discriminator_loss(LINEAR_PARAMS, stats, EXPERT, POLICY, LINEAR, 10.0)
    # least squares 4.5, |w|^2 = 5, loss = 4.5 + 10 / 2 * 5
    close(loss, 29.5)
    close(metrics["disc_grad_penalty"], 5.0)
    close(metrics["disc_expert_score"], 0.0)
    close(metrics["disc_policy_score"], 0.0)
    loss_no_gp, _ = amp.discriminator_loss(LINEAR_PARAMS, stats, EXPERT, POLICY, LINEAR, 0.0)
    close(loss_no_gp, 4.5)


def test_discriminator_loss_gradient_moves_scores_apart():
    stats = amp.init_feature_stats(1)
    grads = jax.grad(lambda p: amp.discriminator_loss(p, stats, EXPERT, POLICY, LINEAR, 0.0)[0])(
        LINEAR_PARAMS
    )
    # d/db = mean(2 (d_e - 1)) + mean(2 (d_p + 1)) = (1 - 5) / 2 + (3 + 1) / 2 = 0
    close(grads["b"], 0.0)
    # d/dw = mean(2 (d_e - 1) x_e) + mean(2 (d_p + 1) x_p)
    #      = ((1, 0) + (0, -5)) / 2 + ((0, 0) + (1, 1)) / 2 = (1, -2)
    close(grads["w"], [1.0, -2.0])


def test_style_reward_values_and_range():
    close(amp.style_reward(jnp.array(1.0)), 1.0)
    close(amp.style_reward(jnp.array(-1.0)), 0.0)
    close(amp.style_reward(jnp.array(0.0)), 0.75)
    close(amp.style_reward(jnp.array(4.0)), 0.0)  # clipped, not negative
    r = amp.style_reward(jnp.linspace(-10.0, 10.0, 101))
    assert float(r.min()) >= 0.0 and float(r.max()) <= 1.0
    close(amp.mix_rewards(jnp.array(2.0), jnp.array(1.0), 0.25, 0.5), 1.0)


def test_replay_buffer_fifo_and_wraparound():
    insert = jax.jit(amp.replay_insert)
    buf = amp.replay_init(4, 1)
    buf = insert(buf, jnp.array([[1.0], [2.0], [3.0]]))
    close(buf.data[:, 0], [1, 2, 3, 0])
    assert int(buf.size) == 3 and int(buf.position) == 3
    buf = insert(buf, jnp.array([[4.0], [5.0]]))  # 5 overwrites the oldest row, 1
    close(buf.data[:, 0], [5, 2, 3, 4])
    assert int(buf.size) == 4 and int(buf.position) == 1
    # 6 rows into 4 slots from position 1: as if written one at a time, 10, 11 are overwritten.
    buf = insert(buf, jnp.arange(10.0, 16.0)[:, None])
    close(buf.data[:, 0], [13, 14, 15, 12])
    assert int(buf.size) == 4 and int(buf.position) == 3


def test_replay_sample_only_filled_rows():
    buf = amp.replay_insert(amp.replay_init(8, 2), jnp.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]))
    rows = jax.jit(amp.replay_sample, static_argnums=2)(buf, jax.random.PRNGKey(0), 200)
    assert rows.shape == (200, 2)
    assert set(np.asarray(rows[:, 0]).tolist()) == {1.0, 2.0, 3.0}
    with pytest.raises(ConfigError):
        amp.replay_init(0, 2)


def test_feature_stats_normalise_both_frames_alike():
    stats = amp.update_feature_stats(amp.init_feature_stats(1), jnp.array([[0.0, 2.0], [2.0, 4.0]]))
    # frames 0, 2, 2, 4: mean 2, population variance 2 (plus std_eps 1e-4)
    close(stats.mean, [2.0])
    close(amp.normalize_pairs(stats, jnp.array([[2.0, 4.0]])), [[0.0, 2.0 / math.sqrt(2.0001)]])


def test_make_discriminator_scores_each_pair():
    net = amp.make_discriminator(3, (16, 16))
    params = net.init(jax.random.PRNGKey(0))
    assert net.apply(params, jnp.zeros((5, 6))).shape == (5,)
    with pytest.raises(ConfigError):
        amp.make_discriminator(0)


def test_pair_wrapper_starts_pairs_at_the_reset_state():
    env = AMPPairWrapper(envs.training.wrap(VelocityImitation(), episode_length=2))
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 1))
    v0 = state.info["amp_features"][0]
    step = jax.jit(env.step)
    actions = [jnp.array([[0.1, 0.2]]), jnp.array([[0.3, 0.4]]), jnp.array([[0.5, 0.6]])]
    state = step(state, actions[0])
    close(state.info["amp_pair"][0], np.concatenate([v0, [0.1, 0.2]]))
    state = step(state, actions[1])  # the episode ends here: pair holds the true last frame
    assert float(state.done[0]) == 1.0
    close(state.info["amp_pair"][0], [0.1, 0.2, 0.3, 0.4])
    close(state.info["amp_features"][0], v0)  # carried forward: the reset state's features
    state = step(state, actions[2])
    close(state.info["amp_pair"][0], np.concatenate([v0, [0.5, 0.6]]))


TOY_PPO = PPOConfig(
    num_timesteps=40_000,
    num_envs=32,
    episode_length=20,
    unroll_length=10,
    batch_size=32,
    num_minibatches=4,
    num_updates_per_batch=4,
    learning_rate=3e-3,
    entropy_cost=1e-3,
    discounting=0.9,
    policy_hidden_layer_sizes=(32, 32),
    value_hidden_layer_sizes=(32, 32),
    num_evals=0,
)
TOY_AMP = AMPConfig(
    ppo=TOY_PPO,
    disc_hidden_layer_sizes=(32, 32),
    disc_learning_rate=1e-3,
    disc_updates_per_iteration=4,
    disc_batch_size=256,
    replay_size=4096,
    style_weight=1.0,
    task_weight=0.0,
)


def test_amp_raises_policy_score_and_style_reward():
    expert = expert_velocity_pairs(jax.random.PRNGKey(1), 2048)
    seen = []
    result = train_amp(VelocityImitation(), expert, TOY_AMP, lambda step, m: seen.append(step))
    history = result.history
    assert len(history) == len(seen) == 32 and seen[-1] == 32 * 1280
    # 40 steps per env and iteration: two 20-step episodes end in each (the toy never ends one
    # early), and the curves' episode lengths say so.
    assert {h["episode/length"] for h in history} == {20.0}
    assert not any("episode/sum_reward" in h or "episode/ended" in h for h in history)
    # Skip iteration 0 (the untrained discriminator scores everything near 0).
    early = history[1:4]
    late = history[-3:]
    score_early = np.mean([h["amp/policy_score"] for h in early])
    score_late = np.mean([h["amp/policy_score"] for h in late])
    style_early = np.mean([h["reward/style"] for h in early])
    style_late = np.mean([h["reward/style"] for h in late])
    assert score_late > score_early + 0.4, (score_early, score_late)
    assert style_late > style_early + 0.2, (style_early, style_late)
    # And the policy has learned the expert's motion, which no task reward asked for.
    policy = result.make_policy(result.params, deterministic=True)
    action, _ = policy(jnp.zeros((1, 2)), jax.random.PRNGKey(0))
    close(action[0], EXPERT_VELOCITY, tol=0.15)


def test_amp_is_deterministic_from_the_seed():
    cfg = dataclasses.replace(TOY_AMP, ppo=dataclasses.replace(TOY_PPO, num_timesteps=2560))
    expert = expert_velocity_pairs(jax.random.PRNGKey(1), 256)
    first = train_amp(VelocityImitation(), expert, cfg).history
    second = train_amp(VelocityImitation(), expert, cfg).history
    assert len(first) == 2 and first == second


def test_amp_rejects_bad_inputs():
    with pytest.raises(ConfigError, match="disc_batch_size"):
        AMPConfig(disc_batch_size=0)
    with pytest.raises(ConfigError, match=r"\(N, 2F\)"):
        train_amp(VelocityImitation(), jnp.zeros((10, 3)), TOY_AMP)
    with pytest.raises(ConfigError, match="length 4"):
        train_amp(VelocityImitation(), jnp.zeros((10, 6)), TOY_AMP)
    with pytest.raises(ConfigError, match="amp_features"):
        train_amp(PointMassReach(), jnp.zeros((10, 4)), TOY_AMP)
