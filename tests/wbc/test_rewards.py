"""Reward terms against values computed by hand."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexjax.errors import ConfigError, UnknownNameError
from hexjax.wbc import rewards as R


def close(actual, expected, tol=1e-6):
    np.testing.assert_allclose(np.asarray(actual), expected, rtol=tol, atol=tol)


def test_deepmimic_terms_by_hand():
    # pose: 2 * (0.1^2 + 0.2^2) = 0.1; velocity: 0.1 * (1 + 4) = 0.5
    close(R.pose_reward(jnp.array([0.1, -0.2]), jnp.zeros(2), 2.0), math.exp(-0.1))
    close(R.velocity_reward(jnp.array([1.0, 2.0]), jnp.zeros(2), 0.1), math.exp(-0.5))
    # end effectors: two sites each 0.1 off -> 40 * (0.01 + 0.01) = 0.8
    p_ee = jnp.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])
    close(R.end_effector_reward(p_ee, jnp.zeros((2, 3)), 40.0), math.exp(-0.8))
    # com: 10 * 0.1^2 = 0.1
    close(R.com_reward(jnp.array([0.0, 0.0, 0.1]), jnp.zeros(3), 10.0), math.exp(-0.1))


def test_deepmimic_total_uses_paper_weights_and_scales():
    cfg = R.RewardConfig()
    terms = R.deepmimic_terms(
        cfg,
        q=jnp.array([0.1, -0.2]),
        q_ref=jnp.zeros(2),
        qd=jnp.array([1.0, 2.0]),
        qd_ref=jnp.zeros(2),
        p_ee=jnp.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]]),
        p_ee_ref=jnp.zeros((2, 3)),
        p_com=jnp.array([0.0, 0.0, 0.1]),
        p_com_ref=jnp.zeros(3),
    )
    total, metrics = R.combine_rewards(terms, cfg)
    expected = (
        0.65 * math.exp(-2 * 0.05)
        + 0.1 * math.exp(-0.1 * 5)
        + 0.15 * math.exp(-40 * 0.02)
        + 0.1 * math.exp(-10 * 0.01)
    )
    close(total, expected)
    close(metrics["reward/pose"], 0.65 * math.exp(-0.1))
    assert set(metrics) == {"reward/pose", "reward/velocity", "reward/end_effector", "reward/com"}


def test_perfect_tracking_earns_one_and_batches():
    cfg = R.RewardConfig()
    q = jnp.arange(12.0).reshape(4, 3)  # (B, J)
    p = jnp.ones((4, 2, 3))  # (B, E, 3)
    c = jnp.ones((4, 3))  # (B, 3)
    terms = R.deepmimic_terms(cfg, q, q, q, q, p, p, c, c)
    total, _ = R.combine_rewards(terms, cfg)
    assert total.shape == (4,)
    close(total, np.ones(4))


def test_command_terms_by_hand():
    # |(1, 0) - (0.5, 0)|^2 / 0.25 = 1
    v, v_cmd = jnp.array([1.0, 0.0]), jnp.array([0.5, 0.0])
    close(R.command_velocity_reward(v, v_cmd, 0.25), math.exp(-1))
    # (0.3^2 + 0.4^2) / 0.5 = 0.5
    close(R.upper_body_reward(jnp.array([0.3, 0.4]), jnp.zeros(2), 0.5), math.exp(-0.5))
    # (0.72 - 1.02)^2 / 0.02 = 4.5, batched over two heights
    np.testing.assert_allclose(
        R.height_reward(jnp.array([0.72, 1.02]), 1.02, 0.02), [math.exp(-4.5), 1.0], rtol=1e-5
    )
    # (0.3^2 + 0.4^2) / 0.05 = 5, and in place: 1
    xy = jnp.array([[0.3, -0.4], [0.1, 0.2]])
    target = jnp.array([[0.0, 0.0], [0.1, 0.2]])
    np.testing.assert_allclose(R.position_reward(xy, target, 0.05), [math.exp(-5), 1.0], rtol=1e-5)
    # The heading kernel wraps the turn: 3.0 against -3.0 rad is 2 pi - 6 = 0.283 rad off.
    yaw, target_yaw = jnp.array([0.3, 3.0]), jnp.array([0.0, -3.0])
    turn = 2 * math.pi - 6.0
    want = [math.exp(-0.09 / 0.1), math.exp(-(turn**2) / 0.1)]
    np.testing.assert_allclose(R.heading_reward(yaw, target_yaw, 0.1), want, rtol=1e-5)


def test_regularisers_by_hand():
    close(R.action_rate_cost(jnp.array([1.0, 2.0]), jnp.array([0.0, 0.0])), 5.0)
    close(R.torque_cost(jnp.array([3.0, 4.0])), 25.0)
    lower, upper = jnp.array([-1.0, -1.0]), jnp.array([1.0, 1.0])
    # soft range with fraction 0.5 is [-0.5, 0.5]
    close(R.joint_limit_cost(jnp.array([0.7, -0.2]), lower, upper, 0.5), 0.2)
    close(R.joint_limit_cost(jnp.array([-0.9, 0.6]), lower, upper, 0.5), 0.5)
    close(R.joint_limit_cost(jnp.array([0.4, -0.4]), lower, upper, 0.5), 0.0)
    # only the foot in contact counts: 1^2
    vel = jnp.array([[1.0, 0.0], [0.0, 2.0]])
    close(R.feet_slip_cost(vel, jnp.array([1.0, 0.0])), 1.0)
    close(R.orientation_cost(jnp.array([0.0, 0.0, -1.0])), 0.0)
    close(R.orientation_cost(jnp.array([0.6, 0.0, -0.8])), 0.36)
    close(R.base_height_cost(jnp.array(0.7), 0.75), 0.0025)


def test_combine_weights_costs_negatively_and_jits():
    cfg = dataclasses.replace(R.RewardConfig(), action_rate=-0.1)
    terms = {"pose": jnp.array(0.5), "action_rate": jnp.array(2.0)}
    total, metrics = jax.jit(R.combine_rewards, static_argnums=1)(terms, cfg)
    close(total, 0.65 * 0.5 - 0.1 * 2.0)
    close(metrics["reward/action_rate"], -0.2)
    close(metrics["reward/pose"], 0.325)


def test_unknown_term_names_the_valid_ones():
    with pytest.raises(UnknownNameError, match="feet_slip"):
        R.combine_rewards({"poze": jnp.array(1.0)}, R.RewardConfig())
    with pytest.raises(ConfigError):
        R.combine_rewards({}, R.RewardConfig())


def test_config_validation():
    with pytest.raises(ConfigError, match="command_velocity_sigma"):
        R.RewardConfig(command_velocity_sigma=0.0)
    with pytest.raises(ConfigError, match="joint_limit_soft_fraction"):
        R.RewardConfig(joint_limit_soft_fraction=1.5)
    assert set(R.TERM_NAMES) <= {f.name for f in dataclasses.fields(R.RewardConfig)}
