"""The PPO config boundary, and a tiny brax PPO run that must solve a toy reaching task."""

import dataclasses
import inspect

import jax
import jax.numpy as jnp
import pytest
from brax.training.agents.ppo import train as brax_ppo
from toy_envs import PointMassReach

from hexjax.errors import ConfigError, UnknownNameError
from hexjax.wbc.ppo import (
    IdleEvalEnv,
    PPOConfig,
    _fold_training_episodes,
    make_network_factory,
    ppo_train_kwargs,
    train_ppo,
)

TINY = PPOConfig(
    num_timesteps=20_000,
    num_envs=32,
    episode_length=30,
    unroll_length=10,
    batch_size=32,
    num_minibatches=4,
    num_updates_per_batch=4,
    learning_rate=3e-3,
    entropy_cost=1e-3,
    discounting=0.9,
    policy_hidden_layer_sizes=(32, 32),
    value_hidden_layer_sizes=(32, 32),
    num_evals=2,  # one eval of the untrained policy, one at the end
    num_eval_envs=64,
    deterministic_eval=True,
)


def test_kwargs_are_brax_ppo_train_parameters():
    kwargs = ppo_train_kwargs(TINY)
    brax_params = inspect.signature(brax_ppo.train).parameters
    assert set(kwargs) <= set(brax_params), set(kwargs) - set(brax_params)
    assert kwargs["num_timesteps"] == 20_000 and kwargs["batch_size"] == 32
    assert kwargs["max_grad_norm"] == 1.0 and kwargs["normalize_observations"] is True


def test_network_factory_uses_configured_sizes():
    nets = make_network_factory(TINY)(4, 2)
    policy = nets.policy_network.init(jax.random.PRNGKey(0))
    kernels = [v["kernel"].shape for v in policy["params"].values()]
    assert kernels == [(4, 32), (32, 32), (32, 4)]  # tanh-normal: mean and scale per action
    value_params = nets.value_network.init(jax.random.PRNGKey(1))
    value = nets.value_network.apply(None, value_params, jnp.zeros((3, 4)))
    assert value.shape == (3,)


def test_config_errors_name_the_fix():
    with pytest.raises(ConfigError, match="multiple of num_envs"):
        PPOConfig(num_envs=3, batch_size=4, num_minibatches=1)
    with pytest.raises(ConfigError, match="unroll_length"):
        PPOConfig(unroll_length=0)
    with pytest.raises(UnknownNameError, match="swish"):
        PPOConfig(activation="swishh")
    assert dataclasses.replace(TINY, seed=3).seed == 3


def test_tiny_ppo_reaches_the_target():
    rewards = {}

    def progress(step, metrics):
        rewards[step] = float(metrics["eval/episode_reward"])

    train_ppo(PointMassReach(), TINY, progress)
    first, last = rewards[0], rewards[max(rewards)]
    # 30 steps of 1 - distance: the untrained policy earns < 5, a policy that reaches every target
    # within about 15 steps earns > 20.
    assert max(rewards) >= TINY.num_timesteps
    assert last > 18.0, rewards
    assert last > first + 10.0, rewards


def test_adaptive_kl_schedule_moves_the_learning_rate():
    seen = []
    cfg = dataclasses.replace(
        TINY,
        num_timesteps=5_000,
        learning_rate_schedule="adaptive_kl",
        desired_kl=1e-6,
        num_evals=3,
    )
    kwargs = ppo_train_kwargs(cfg)
    assert kwargs["learning_rate_schedule"] == "ADAPTIVE_KL" and kwargs["desired_kl"] == 1e-6
    assert ppo_train_kwargs(TINY)["learning_rate_schedule"] is None  # constant: brax's default
    train_ppo(PointMassReach(), cfg, lambda step, m: seen.append(m.get("training/learning_rate")))
    rates = [float(r) for r in seen if r is not None]
    # Every update overshoots a KL of 1e-6: the rate falls by 1.5 x per minibatch step.
    assert rates and rates[-1] < TINY.learning_rate / 10
    with pytest.raises(ConfigError, match="learning_rate_schedule"):
        PPOConfig(learning_rate_schedule="cosine")
    with pytest.raises(ConfigError, match="desired_kl"):
        PPOConfig(desired_kl=0.0)


def test_run_evals_off_asks_brax_for_training_episode_metrics():
    on = ppo_train_kwargs(TINY)
    assert on["run_evals"] is True and on["log_training_metrics"] is False
    off = ppo_train_kwargs(dataclasses.replace(TINY, run_evals=False))
    assert off["run_evals"] is False and off["log_training_metrics"] is True
    assert off["num_evals"] == TINY.num_evals  # the points (and checkpoints) stay


def test_training_episodes_fold_into_the_call_at_each_point():
    calls = []
    progress = _fold_training_episodes(lambda step, metrics: calls.append((step, metrics)))
    progress(5, {"training/total_loss": 1.0})  # a point before any episode ended
    assert calls == [(5, {"training/total_loss": 1.0})]
    # brax's per-training-step logger: kept, not passed on; the latest one wins.
    progress(40, {"episode/sps": 9.0, "episode/sum_reward": 1.0, "episode/total_loss": 7.0})
    progress(80, {"episode/sps": 9.0, "episode/sum_reward": 3.0, "episode/length": 30.0})
    assert len(calls) == 1
    progress(128, {"training/total_loss": 2.0, "training/sps": 100.0})
    assert calls[1] == (
        128,
        {
            "training/total_loss": 2.0,
            "training/sps": 100.0,
            "episode/sum_reward": 3.0,
            "episode/length": 30.0,
        },
    )
    # The loss copies are dropped only where brax's point reports the loss itself.
    progress(160, {"episode/sps": 9.0, "episode/total_loss": 7.0})
    progress(256, {"training/sps": 1.0})
    assert calls[2] == (256, {"training/sps": 1.0, "episode/total_loss": 7.0})


def test_gaussian_policy_starts_from_init_noise_std_and_tanh_refuses_it():
    """``distribution="normal"``: a learned state-independent std that starts at
    ``init_noise_std``; brax's tanh_normal outputs its std from the network, so a non-default
    ``init_noise_std`` there would silently do nothing and is refused."""
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    cfg = dataclasses.replace(TINY, distribution="normal", init_noise_std=0.4)
    nets = make_network_factory(cfg)(4, 2)
    policy = nets.policy_network.init(jax.random.key(0))
    assert jnp.allclose(policy["params"]["std_param"]["value"], 0.4)
    tanh = make_network_factory(TINY)(4, 2).policy_network.init(jax.random.key(0))
    assert "std_param" not in tanh["params"]
    norm = running_statistics.init_state(jax.ShapeDtypeStruct((4,), jnp.float32))
    act = ppo_networks.make_inference_fn(nets)((norm, policy), deterministic=True)
    assert act(jnp.ones((3, 4)), jax.random.key(1))[0].shape == (3, 2)
    with pytest.raises(ConfigError, match="--ppo.distribution normal"):
        dataclasses.replace(TINY, init_noise_std=0.5)
    with pytest.raises(ConfigError, match="tanh_normal' or 'normal'"):
        dataclasses.replace(TINY, distribution="beta")


class _Captured(Exception):
    pass


def _brax_kwargs(monkeypatch, cfg: PPOConfig) -> dict:
    """The keyword arguments train_ppo hands to brax (brax itself is not run)."""
    captured = {}

    def spy(**kwargs):
        captured.update(kwargs)
        raise _Captured

    monkeypatch.setattr(brax_ppo, "train", spy)
    with pytest.raises(_Captured):
        train_ppo(PointMassReach(), cfg)
    return captured


def test_an_evaluator_that_never_runs_is_built_on_an_idle_env(monkeypatch):
    """brax builds (and compiles a reset for) its evaluator even when it never evaluates."""
    idle = _brax_kwargs(monkeypatch, dataclasses.replace(TINY, run_evals=False))["eval_env"]
    assert isinstance(idle, IdleEvalEnv)
    assert _brax_kwargs(monkeypatch, dataclasses.replace(TINY, num_evals=0))["eval_env"] is not None
    assert "eval_env" not in _brax_kwargs(monkeypatch, TINY)  # evaluations run on the real env
    state = idle.reset(jax.random.key(0))
    assert state.obs.shape == (PointMassReach().observation_size,)
    assert idle.action_size == 2
    with pytest.raises(RuntimeError, match="never runs"):
        idle.step(state, jnp.zeros(2))
