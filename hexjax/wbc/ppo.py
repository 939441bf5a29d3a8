"""PPO configuration for the whole-body controllers, and the one boundary into brax.

:class:`PPOConfig` is the only place PPO hyperparameters live. :func:`ppo_train_kwargs` is the
only place they are turned into ``brax.training.agents.ppo.train`` keyword arguments, and
:func:`make_network_factory` the only place they become brax networks (the AMP trainer builds the
same networks from it). :func:`train_ppo` runs brax's trainer after the jax 0.11 shim.

Defaults follow MuJoCo Playground's G1 joystick recipe (8192 envs, unroll 20, 32 minibatches of
256 envs, 4 epochs, lr 3e-4, discount 0.97, networks 512-256-128); tests shrink them with
``dataclasses.replace``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import Any, Literal

from brax import envs
from brax.training import networks
from brax.training.agents.ppo import networks as ppo_networks

from hexjax.compat import ensure_device_put_replicated
from hexjax.errors import ConfigError, UnknownNameError

ProgressFn = Callable[[int, Mapping[str, Any]], None]


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters, as brax names them unless noted.

    The network fields (hidden sizes, activation, observation keys, distribution) reach brax
    through its network factory (make_network_factory).
    """

    num_timesteps: int = 200_000_000  # env steps to train for, over all envs
    num_envs: int = 8192  # envs stepped in parallel
    episode_length: int = 1000  # env steps before an episode is truncated (its time limit)
    action_repeat: int = 1  # env steps each policy action is repeated for
    # Env steps per unroll; one training step collects batch_size * num_minibatches unrolls.
    unroll_length: int = 20
    batch_size: int = 256  # unrolls per minibatch
    # Minibatches per epoch; batch_size * num_minibatches must be a multiple of num_envs.
    num_minibatches: int = 32
    num_updates_per_batch: int = 4  # epochs over each batch
    learning_rate: float = 3e-4  # Adam learning rate (the starting one under adaptive_kl)
    # "constant", or brax's "adaptive_kl": after each minibatch update the rate is divided by 1.5
    # when the policy's KL passes 2 x desired_kl and multiplied by 1.5 below desired_kl / 2,
    # within 1e-5..1e-2 (the schedule of legged_gym / rsl_rl). brax PPO only.
    learning_rate_schedule: Literal["constant", "adaptive_kl"] = "constant"
    desired_kl: float = 0.01  # the KL that adaptive_kl steers towards (unused when constant)
    # Clip of the gradients' global norm (None: no clipping); AMP's discriminator uses it too.
    max_grad_norm: float | None = 1.0
    entropy_cost: float = 5e-3  # weight of the entropy bonus in the PPO loss
    discounting: float = 0.97  # discount factor gamma of the returns, in (0, 1]
    gae_lambda: float = 0.95  # lambda of generalised advantage estimation
    clipping_epsilon: float = 0.2  # PPO clip range of the probability ratio
    reward_scaling: float = 1.0  # factor on the rewards in the PPO loss
    # Bootstrap the value at episode_length truncations instead of treating them as terminal: the
    # episode hits its time limit without failing. brax PPO only.
    bootstrap_on_timeout: bool = False
    normalize_observations: bool = True  # running mean / std normalisation of the observations
    policy_hidden_layer_sizes: tuple[int, ...] = (512, 256, 128)  # hidden sizes of the policy MLP
    value_hidden_layer_sizes: tuple[int, ...] = (512, 256, 128)  # hidden sizes of the value MLP
    activation: str = "swish"  # a name in brax.training.networks.ACTIVATION
    # Key of dict observations that the policy reads; ignored for array observations.
    policy_obs_key: str = "state"
    # Key of dict observations that the value reads; ignored for array observations. A key other
    # than policy_obs_key gives an asymmetric actor-critic (the critic may see privileged
    # simulator state).
    value_obs_key: str = "state"
    # Action distribution. "tanh_normal" (brax's and MuJoCo Playground's default): the policy
    # network outputs the std too (softplus, about 0.69 before tanh at initialisation) and
    # init_noise_std is not used. "normal": a Gaussian with a learned state-independent std that
    # starts at init_noise_std (the env clips actions to [-1, 1]).
    distribution: Literal["tanh_normal", "normal"] = "tanh_normal"
    # Starting std of the "normal" distribution; must stay 1.0 with "tanh_normal" (unused there).
    init_noise_std: float = 1.0
    # Evaluation points: brax splits training into num_evals - 1 equal parts (the untrained
    # policy is the first point); after each part hexjax checkpoints and reports progress.
    num_evals: int = 10
    # False skips brax's evaluator (num_eval_envs fresh episodes of episode_length sequential
    # steps at every point, a fixed cost however many envs train). Progress and checkpoints still
    # come at each point, with the metrics of the training episodes instead: brax's episode/
    # sum_reward, episode/length, episode/<env metric>, each the mean over the last 100 training
    # episodes to end (stochastic policy, randomised envs). The AMP trainer of the kneel honours
    # it too: off, its curves are its per-iteration rewards (task, style).
    run_evals: bool = True
    num_eval_envs: int = 128  # episodes of each evaluation (in parallel envs), with run_evals
    deterministic_eval: bool = False  # evaluate the policy's mode instead of sampling actions
    seed: int = 0  # PRNG seed of training (env resets, network init, action sampling)

    def __post_init__(self):
        positive = (
            "num_timesteps",
            "num_envs",
            "episode_length",
            "action_repeat",
            "unroll_length",
            "batch_size",
            "num_minibatches",
            "num_updates_per_batch",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"PPOConfig.{name} must be > 0, got {getattr(self, name)}")
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ConfigError(
                "PPOConfig: batch_size * num_minibatches "
                f"({self.batch_size} * {self.num_minibatches}) must be a multiple of num_envs "
                f"({self.num_envs}); change batch_size, num_minibatches or num_envs"
            )
        if self.learning_rate <= 0:
            raise ConfigError(f"PPOConfig.learning_rate must be > 0, got {self.learning_rate}")
        if not 0.0 < self.discounting <= 1.0:
            raise ConfigError(f"PPOConfig.discounting must be in (0, 1], got {self.discounting}")
        for name, choices in (
            ("distribution", ("tanh_normal", "normal")),
            ("learning_rate_schedule", ("constant", "adaptive_kl")),
        ):
            if getattr(self, name) not in choices:
                raise ConfigError(
                    f"PPOConfig.{name} must be {' or '.join(map(repr, choices))}, "
                    f"got {getattr(self, name)!r}"
                )
        if self.distribution == "tanh_normal" and self.init_noise_std != 1.0:
            raise ConfigError(
                f"PPOConfig.init_noise_std={self.init_noise_std} has no effect with the "
                "'tanh_normal' distribution (its network outputs the std); pass "
                "--ppo.distribution normal to start from that std, or leave init_noise_std at 1.0"
            )
        if self.desired_kl <= 0:
            raise ConfigError(f"PPOConfig.desired_kl must be > 0, got {self.desired_kl}")
        if self.init_noise_std <= 0:
            raise ConfigError(f"PPOConfig.init_noise_std must be > 0, got {self.init_noise_std}")
        if self.activation not in networks.ACTIVATION:
            raise UnknownNameError("activation", self.activation, networks.ACTIVATION)

    @property
    def env_steps_per_training_step(self) -> int:
        """Environment steps one PPO update consumes (the same count brax uses)."""
        return self.batch_size * self.num_minibatches * self.unroll_length * self.action_repeat


def make_network_factory(cfg: PPOConfig) -> Callable[..., ppo_networks.PPONetworks]:
    """brax's ``network_factory(obs_size, action_size, preprocess_observations_fn)`` for cfg."""
    return functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=tuple(cfg.policy_hidden_layer_sizes),
        value_hidden_layer_sizes=tuple(cfg.value_hidden_layer_sizes),
        activation=networks.ACTIVATION[cfg.activation],
        policy_obs_key=cfg.policy_obs_key,
        value_obs_key=cfg.value_obs_key,
        distribution_type=cfg.distribution,
        init_noise_std=cfg.init_noise_std,
    )


def ppo_train_kwargs(cfg: PPOConfig) -> dict[str, Any]:
    """The keyword arguments of ``brax.training.agents.ppo.train`` that ``cfg`` stands for."""
    return {
        "num_timesteps": cfg.num_timesteps,
        "num_envs": cfg.num_envs,
        "episode_length": cfg.episode_length,
        "action_repeat": cfg.action_repeat,
        "unroll_length": cfg.unroll_length,
        "batch_size": cfg.batch_size,
        "num_minibatches": cfg.num_minibatches,
        "num_updates_per_batch": cfg.num_updates_per_batch,
        "learning_rate": cfg.learning_rate,
        "learning_rate_schedule": "ADAPTIVE_KL"
        if cfg.learning_rate_schedule == "adaptive_kl"
        else None,
        "desired_kl": cfg.desired_kl,
        "bootstrap_on_timeout": cfg.bootstrap_on_timeout,
        "max_grad_norm": cfg.max_grad_norm,
        "entropy_cost": cfg.entropy_cost,
        "discounting": cfg.discounting,
        "gae_lambda": cfg.gae_lambda,
        "clipping_epsilon": cfg.clipping_epsilon,
        "reward_scaling": cfg.reward_scaling,
        "normalize_observations": cfg.normalize_observations,
        "network_factory": make_network_factory(cfg),
        "num_evals": cfg.num_evals,
        "run_evals": cfg.run_evals,
        # Without evaluations the training episodes are the only episode returns there are.
        "log_training_metrics": not cfg.run_evals,
        "num_eval_envs": cfg.num_eval_envs,
        "deterministic_eval": cfg.deterministic_eval,
        "seed": cfg.seed,
    }


class IdleEvalEnv(envs.Env):
    """The env brax's evaluator is built on when it never runs (``run_evals`` off, or no
    evaluations): brax's ``ppo.train`` builds its ``Evaluator`` whatever ``run_evals`` says, and
    the evaluator compiles and runs a reset of its env on construction (18 s on the 2-core CPU
    for the walk env, and as much again on the GPU). This one has the real env's sizes and
    model (brax's wrappers read them, its domain randomisation swaps the model) and a reset
    with nothing to compile; stepping it is an error, since nothing should."""

    def __init__(self, env: envs.Env):
        self._env = env
        self.sys = getattr(env, "sys", None)  # the domain-randomisation wrapper swaps it

    @property
    def observation_size(self):
        return self._env.observation_size

    @property
    def action_size(self) -> int:
        return self._env.action_size

    @property
    def backend(self) -> str:
        return self._env.backend

    def reset(self, rng) -> envs.State:
        import jax.numpy as jnp

        size = self.observation_size
        obs = (
            {k: jnp.zeros(v) for k, v in size.items()}
            if isinstance(size, Mapping)
            else jnp.zeros(size)
        )
        zero = jnp.zeros(())
        return envs.State(pipeline_state=zero, obs=obs, reward=zero, done=zero)

    def step(self, state, action):
        raise RuntimeError("IdleEvalEnv stands in for an evaluator that never runs")


def _fold_training_episodes(progress_fn: ProgressFn) -> ProgressFn:
    """One call per point carrying the training episodes, from brax's two kinds of call.

    With ``log_training_metrics`` brax calls ``progress_fn`` from inside every training step
    (a host callback) with ``episode/*`` metrics only, counting steps its own way (no
    ``action_repeat``, none from a resumed run), and separately at each point with ``training/*``
    losses. The first kind is kept, not passed on; its latest values join the second, less
    ``episode/sps`` and the ``episode/<loss>`` copies of ``training/<loss>``.
    """
    latest: list[Mapping[str, Any]] = [{}]  # replaced whole: the callback may run on another thread

    def progress(step: int, metrics: Mapping[str, Any]) -> None:
        if metrics and all(name.startswith("episode/") for name in metrics):
            latest[0] = dict(metrics)
            return
        episodes = {
            name: value
            for name, value in latest[0].items()
            if name != "episode/sps" and f"training/{name.removeprefix('episode/')}" not in metrics
        }
        progress_fn(step, {**metrics, **episodes})

    return progress


def train_ppo(
    env: envs.Env,
    cfg: PPOConfig,
    progress_fn: ProgressFn | None = None,
    **brax_kwargs: Any,
) -> tuple[Callable[..., Any], Any, Mapping[str, Any]]:
    """Train ``env`` with brax PPO. Returns brax's ``(make_policy, params, final_metrics)``.

    ``env`` is a single (unbatched) brax ``Env``; brax adds the vmap, episode and auto-reset
    wrappers. ``progress_fn(step, metrics)`` is called at each of brax's points: with its
    ``eval/*`` metrics, or with ``cfg.run_evals`` off with the training episodes' ``episode/*``
    (see :func:`_fold_training_episodes`); ``training/*`` losses either way. ``brax_kwargs`` are
    the arguments that are not hyper-parameters (``randomization_fn``, ``restore_params``,
    ``policy_params_fn``, ...) and go to ``brax.training.agents.ppo.train`` unchanged.
    """
    from brax.training.agents.ppo import train as brax_ppo  # heavy; import on use

    kwargs = ppo_train_kwargs(cfg)
    clash = sorted(set(kwargs) & set(brax_kwargs))
    if clash:
        raise ConfigError(f"{clash} are PPOConfig fields: set them in the config, not as arguments")
    progress_fn = progress_fn or (lambda step, metrics: None)
    if not cfg.run_evals:
        progress_fn = _fold_training_episodes(progress_fn)
    if (not cfg.run_evals or cfg.num_evals == 0) and "eval_env" not in brax_kwargs:
        brax_kwargs["eval_env"] = IdleEvalEnv(env)  # brax builds its evaluator regardless
    ensure_device_put_replicated()
    return brax_ppo.train(
        environment=env,
        progress_fn=progress_fn,
        **kwargs,
        **brax_kwargs,
    )
