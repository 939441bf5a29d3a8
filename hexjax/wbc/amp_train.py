"""AMP trainer: brax PPO's pieces plus a discriminator update in every iteration.

brax's ``ppo.train`` has no hook for a second learner, so this file assembles one PPO iteration
from brax's own parts (``acting.generate_unroll``, ``ppo.losses.compute_ppo_loss``,
``ppo.networks``, ``gradients.gradient_update_fn``, ``acme.running_statistics``) and adds the AMP
steps around it. One jitted iteration:

1. unroll the policy in ``num_envs`` auto-resetting envs, collecting ``(s, s')`` AMP pairs;
2. score the pairs with the discriminator and mix the style reward into the task reward;
3. PPO: ``num_updates_per_batch`` epochs of ``num_minibatches`` minibatches (as brax does);
4. put the pairs in the replay buffer, and update the discriminator on expert pairs against
   pairs sampled from the buffer.

Env contract: after every ``reset`` and ``step`` the (unbatched) env puts its current AMP
feature vector, shape (F,), in ``state.info["amp_features"]``, and ``step`` keeps the other
``info`` keys (as brax's own wrappers already require). The trainer forms the pairs itself, and
pairs the first step after an automatic reset with the reset state's features, never with the
last features of the episode before. Expert data is an array of pairs ``[s, s']``, shape (N, 2F).

Resuming: ``checkpoint_fn`` hands out, at every evaluation point (and after the last iteration),
the policy params and :func:`learner_state` (discriminator params, both Adam states, the
discriminator's feature statistics); an :class:`AMPRestore` of them continues the run. The replay
buffer is not saved (it holds ``replay_size`` pairs, mostly of older policies): a resumed run
starts it empty and refills it within ``replay_size / (batch_size * num_minibatches *
unroll_length)`` iterations.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from typing import Annotated, Any

import jax
import jax.numpy as jnp
import optax
import tyro
from brax import envs
from brax.training import acting, gradients, types
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks
from jaxtyping import Array, Float, PRNGKeyArray

from hexjax.errors import ConfigError
from hexjax.wbc import amp, devices
from hexjax.wbc.amp_state import (
    AMPRestore,
    AMPTrainingState,
    host_copy,
    learner_state,
    restored,
)
from hexjax.wbc.ppo import PPOConfig, make_network_factory

ProgressFn = Callable[[int, Mapping[str, float]], None]
# checkpoint_fn(step, (normalizer, policy, value), learner_state) at every evaluation point.
CheckpointFn = Callable[[int, tuple[Any, Any, Any], Mapping[str, Any]], None]
# brax's randomization_fn(sys, rng) -> (batched sys, in_axes), rng holding one key per env.
RandomizationFn = Callable[[Any, jax.Array], tuple[Any, Any]]


@dataclasses.dataclass(frozen=True)
class AMPConfig:
    """AMP training: the PPO settings plus the discriminator's.

    The discriminator's Adam shares ``ppo.max_grad_norm`` with the policy's. With
    ``task_weight = 0`` the policy is trained on style alone (a pure motion prior).
    """

    # The policy's PPO settings. Hidden from the command line: train_wbc puts TrainConfig.ppo
    # here (the --ppo.* flags).
    ppo: Annotated[PPOConfig, tyro.conf.Suppress] = dataclasses.field(default_factory=PPOConfig)
    disc_hidden_layer_sizes: tuple[int, ...] = (1024, 512)  # discriminator hidden sizes (AMP paper)
    disc_learning_rate: float = 1e-4  # Adam learning rate of the discriminator
    disc_updates_per_iteration: int = 8  # discriminator minibatch steps per PPO iteration
    disc_batch_size: int = 4096  # expert pairs and policy pairs per discriminator step
    grad_penalty_weight: float = 10.0  # w_gp (AMP paper), applied as w_gp / 2
    replay_size: int = 200_000  # policy pairs kept for the discriminator
    # Weight of the style reward: reward = style_weight * r_style + task_weight * r_task.
    style_weight: float = 0.5
    task_weight: float = 0.5  # weight of the env's task reward (0: style alone, a motion prior)

    def __post_init__(self):
        for name in (
            "disc_updates_per_iteration",
            "disc_batch_size",
            "replay_size",
            "disc_learning_rate",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"AMPConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("grad_penalty_weight", "style_weight", "task_weight"):
            if getattr(self, name) < 0:
                raise ConfigError(f"AMPConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class AMPResult:
    """What :func:`train_amp` returns.

    ``params`` is ``(obs_normalizer, policy, value)`` as brax's ``ppo.train`` returns it, so
    ``make_policy(params, deterministic=True)`` gives the policy ``(obs, key) -> (action, extras)``.
    ``history`` holds one dict of metrics per iteration (with ``"step"``, env steps so far, and
    the ``episode/`` means of :func:`episode_means` when a training episode ended in it).
    """

    make_policy: Callable[..., types.Policy]
    params: tuple[Any, Any, Any]
    disc_params: Any
    feature_stats: amp.FeatureStats
    history: list[dict[str, float]]


class AMPPairWrapper(envs.Wrapper):
    """Adds ``info["amp_pair"] = [s, s']`` to each step of a batched, auto-resetting env.

    After a step that ends an episode, brax's auto-reset restores the first observation and
    physics state but leaves ``info`` as the episode ended, so ``info["amp_features"]`` would
    pair the next transition's start with the previous episode's end. This wrapper keeps the
    true ``s'`` in the pair and carries the reset state's features forward instead.
    """

    def reset(self, rng: jax.Array) -> envs.State:
        state = self.env.reset(rng)
        if "amp_features" not in state.info:
            raise ConfigError(
                "the AMP env must put its AMP feature vector in state.info['amp_features'] "
                "after reset and after every step"
            )
        features = state.info["amp_features"]  # (E, F)
        info = {
            **state.info,
            "amp_first_features": features,
            "amp_pair": jnp.concatenate([features, features], axis=-1),
        }
        return state.replace(info=info)

    def step(self, state: envs.State, action: jax.Array) -> envs.State:
        previous = state.info["amp_features"]  # (E, F)
        state = self.env.step(state, action)
        current = state.info["amp_features"]  # (E, F), before any reset
        carried = jnp.where(state.done[:, None] > 0, state.info["amp_first_features"], current)
        info = {
            **state.info,
            "amp_features": carried,
            "amp_pair": jnp.concatenate([previous, current], axis=-1),  # (E, 2F)
        }
        return state.replace(info=info)


# What each unroll step keeps of the env state: brax's episode wrapper's running sums and end
# flags (for the training-episode curves), the truncation flag (for the value bootstrap) and the
# AMP pair.
UNROLL_FIELDS = ("truncation", "amp_pair", "episode_metrics", "episode_done")
EPISODES_ENDED = "episode/ended"


def episode_means(extras: dict) -> dict[str, jax.Array]:
    """Means over the training episodes that ended in an unroll, as brax's PPO logs them:
    ``episode/length`` and ``episode/reward/<term>`` (each term summed over its episode), plus
    ``episode/ended``, their count. The task reward's sum is left out: the AMP curves plot the
    mixed per-step reward instead."""
    done = extras["episode_done"]  # (B, T)
    ended = jnp.sum(done)
    means = {
        f"episode/{name}": jnp.sum(value * done) / jnp.maximum(ended, 1.0)
        for name, value in extras["episode_metrics"].items()
        if name != "sum_reward"
    }
    return {**means, EPISODES_ENDED: ended}


def _batch_major(x: jax.Array) -> jax.Array:
    """(U, T, E, ...) unrolls of E envs -> (U * E, T, ...), the layout brax's PPO loss expects."""
    u, t, e = x.shape[:3]
    return jnp.swapaxes(x, 1, 2).reshape(u * e, t, *x.shape[3:])


def _make_optimizer(learning_rate: float, max_grad_norm: float | None):
    adam = optax.adam(learning_rate)
    if max_grad_norm is None:
        return adam
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam)


def wrap_env(
    env: envs.Env,
    pc: PPOConfig,
    num_envs: int,
    randomization_fn: RandomizationFn | None = None,
    key: PRNGKeyArray | None = None,
) -> envs.Env:
    """``env`` batched over ``num_envs`` with brax's episode and auto-reset wrappers.

    With ``randomization_fn`` (hexjax.sim.randomize.domain_randomizer) each env gets its own
    model, drawn from ``key`` (one split per env), as brax's ``ppo.train`` does it.
    """
    batched_fn = None
    if randomization_fn is not None:
        if key is None:
            raise ConfigError("wrap_env: domain randomisation needs a key")
        batched_fn = functools.partial(randomization_fn, rng=jax.random.split(key, num_envs))
    return envs.training.wrap(env, pc.episode_length, pc.action_repeat, batched_fn)


def train_amp(
    env: envs.Env,
    expert_pairs: Float[Array, "N P"],
    cfg: AMPConfig,
    progress_fn: ProgressFn | None = None,
    eval_env: envs.Env | None = None,
    *,
    randomization_fn: RandomizationFn | None = None,
    restore: AMPRestore | None = None,
    checkpoint_fn: CheckpointFn | None = None,
    local_devices: list[jax.Device] | None = None,
) -> AMPResult:
    """Train a policy on ``env`` with PPO and an AMP style reward from ``expert_pairs``.

    Deterministic given ``cfg.ppo.seed``. ``progress_fn(step, metrics)`` is called after every
    iteration; ``cfg.ppo.num_evals`` evenly spaced evaluations (task reward only) add
    ``eval/episode_reward`` to the metrics of the iterations they follow (none with
    ``cfg.ppo.run_evals`` off: the points stay, for checkpoints). ``checkpoint_fn`` is
    called at the same points (once, after the last iteration, when ``num_evals`` is 0), after
    ``progress_fn``, so a run stopped from outside keeps what it learned.

    ``randomization_fn``: domain randomisation of the training and evaluation envs (brax's
    ``(sys, rng)`` form). ``restore``: continue a run from ``restore.step`` to
    ``cfg.ppo.num_timesteps``; iteration keys continue the saved run's sequence (the envs are
    reset afresh and the replay buffer starts empty). ``local_devices`` (default: all local
    devices) share the env batch (``hexjax.wbc.devices``); ``num_envs`` must split over them.
    """
    pc = cfg.ppo
    if pc.learning_rate_schedule != "constant" or pc.bootstrap_on_timeout:
        raise ConfigError(
            "the AMP trainer keeps a constant learning rate and treats time limits as terminal: "
            "leave --ppo.learning-rate-schedule constant and --ppo.no-bootstrap-on-timeout for "
            "the kneel skill"
        )
    expert_pairs = jnp.asarray(expert_pairs, jnp.float32)
    if expert_pairs.ndim != 2 or expert_pairs.shape[-1] % 2:
        raise ConfigError(
            f"expert_pairs must have shape (N, 2F) (pairs [s, s']), got {expert_pairs.shape}"
        )

    key = jax.random.PRNGKey(pc.seed)
    key_policy, key_value, key_disc, key_env, key_eval, key_train = jax.random.split(key, 6)
    del key

    key_models = key_eval_models = None
    if randomization_fn is not None:  # split only then: runs without DR keep their key streams
        key_env, key_models, key_eval_models = jax.random.split(key_env, 3)
    mesh = devices.env_mesh(pc.num_envs, local_devices)
    train_env = AMPPairWrapper(wrap_env(env, pc, pc.num_envs, randomization_fn, key_models))
    env_state = jax.jit(train_env.reset)(jax.random.split(key_env, pc.num_envs))
    env_state = devices.shard_envs(env_state, mesh, pc.num_envs)
    feature_size = env_state.info["amp_features"].shape[-1]
    if expert_pairs.shape[-1] != 2 * feature_size:
        raise ConfigError(
            f"expert_pairs rows have {expert_pairs.shape[-1]} values but the env's AMP features "
            f"have F = {feature_size}; expert rows must be [s, s'], of length {2 * feature_size}"
        )

    # Networks, optimisers and update functions, from brax's pieces.
    obs_shape = jax.tree.map(lambda x: x.shape[1:], env_state.obs)
    normalize = running_statistics.normalize if pc.normalize_observations else (lambda x, _: x)
    ppo_network = make_network_factory(pc)(
        obs_shape, env.action_size, preprocess_observations_fn=normalize
    )
    make_policy = ppo_networks.make_inference_fn(ppo_network)
    disc_network = amp.make_discriminator(feature_size, cfg.disc_hidden_layer_sizes)
    ppo_optimizer = _make_optimizer(pc.learning_rate, pc.max_grad_norm)
    disc_optimizer = _make_optimizer(cfg.disc_learning_rate, pc.max_grad_norm)
    ppo_loss = functools.partial(
        ppo_losses.compute_ppo_loss,
        ppo_network=ppo_network,
        entropy_cost=pc.entropy_cost,
        discounting=pc.discounting,
        reward_scaling=pc.reward_scaling,
        gae_lambda=pc.gae_lambda,
        clipping_epsilon=pc.clipping_epsilon,
    )
    ppo_update = gradients.gradient_update_fn(ppo_loss, ppo_optimizer, None, has_aux=True)
    disc_loss = functools.partial(
        amp.discriminator_loss,
        network=disc_network,
        grad_penalty_weight=cfg.grad_penalty_weight,
    )
    disc_update = gradients.gradient_update_fn(disc_loss, disc_optimizer, None, has_aux=True)

    ppo_params = ppo_losses.PPONetworkParams(
        policy=ppo_network.policy_network.init(key_policy),
        value=ppo_network.value_network.init(key_value),
    )
    disc_params = disc_network.init(key_disc)
    obs_spec = jax.tree.map(lambda x: specs.Array(x.shape[1:], jnp.dtype("float32")), env_state.obs)
    state = AMPTrainingState(
        ppo_params=ppo_params,
        ppo_optimizer_state=ppo_optimizer.init(ppo_params),
        obs_normalizer=running_statistics.init_state(obs_spec),
        disc_params=disc_params,
        disc_optimizer_state=disc_optimizer.init(disc_params),
        feature_stats=amp.init_feature_stats(feature_size),
        replay=amp.replay_init(cfg.replay_size, 2 * feature_size),
    )
    start = 0
    if restore is not None:
        state, start = restored(state, restore), int(restore.step)
    state, expert_pairs = devices.replicate((state, expert_pairs), mesh)
    if mesh is None:
        # One device: commit every input to it, as the iteration's outputs are; an uncommitted
        # first input makes the second iteration compile the whole program again (45 s of a
        # kneel run's set-up on a 2-core CPU).
        device = (local_devices or jax.local_devices())[0]
        state, env_state, expert_pairs = jax.device_put((state, env_state, expert_pairs), device)
    num_unrolls = pc.batch_size * pc.num_minibatches // pc.num_envs

    def iteration(
        ts: AMPTrainingState, env_state: envs.State, expert: Float[Array, "N P"], key: PRNGKeyArray
    ):
        key_unroll, key_sgd, key_disc_steps = jax.random.split(key, 3)
        del key
        policy = make_policy((ts.obs_normalizer, ts.ppo_params.policy))

        def unroll(carry, _):
            env_state, key = carry
            key_now, key_next = jax.random.split(key)
            env_state, data = acting.generate_unroll(
                train_env, env_state, policy, key_now, pc.unroll_length, UNROLL_FIELDS
            )
            return (env_state, key_next), data

        (env_state, _), data = jax.lax.scan(unroll, (env_state, key_unroll), length=num_unrolls)
        data = jax.tree.map(_batch_major, data)  # (B, T, ...), B = batch_size * num_minibatches
        # The episode sums feed the curves only: taken out here, not shuffled through PPO's epochs.
        state_extras = dict(data.extras["state_extras"])
        episodes = episode_means(
            {k: state_extras.pop(k) for k in ("episode_metrics", "episode_done")}
        )
        data = data._replace(extras={**data.extras, "state_extras": state_extras})

        # Style reward from the discriminator as it was before this iteration's update.
        pairs = data.extras["state_extras"]["amp_pair"]  # (B, T, P)
        flat_pairs = pairs.reshape(-1, pairs.shape[-1])  # (B*T, P)
        x_policy = amp.normalize_pairs(ts.feature_stats, flat_pairs)
        d_policy = disc_network.apply(ts.disc_params, x_policy).reshape(pairs.shape[:2])  # (B, T)
        r_style = amp.style_reward(d_policy)  # (B, T)
        reward = amp.mix_rewards(data.reward, r_style, cfg.task_weight, cfg.style_weight)
        task_reward = data.reward
        data = data._replace(reward=reward)

        # PPO, as brax runs it: normalizer update, then epochs of shuffled minibatches.
        obs_normalizer = running_statistics.update(ts.obs_normalizer, data.observation)

        def minibatch(carry, batch):
            opt_state, params, key = carry
            key, key_loss = jax.random.split(key)
            (_, metrics), params, opt_state = ppo_update(
                params, obs_normalizer, batch, key_loss, optimizer_state=opt_state
            )
            return (opt_state, params, key), metrics

        def epoch(carry, _):
            opt_state, params, key = carry
            key, key_perm, key_grad = jax.random.split(key, 3)
            shuffled = jax.tree.map(
                lambda x: jax.random.permutation(key_perm, x).reshape(
                    pc.num_minibatches, -1, *x.shape[1:]
                ),
                data,
            )
            (opt_state, params, _), metrics = jax.lax.scan(
                minibatch, (opt_state, params, key_grad), shuffled
            )
            return (opt_state, params, key), metrics

        (ppo_opt_state, ppo_params, _), ppo_metrics = jax.lax.scan(
            epoch,
            (ts.ppo_optimizer_state, ts.ppo_params, key_sgd),
            length=pc.num_updates_per_batch,
        )

        # Discriminator: expert pairs against replayed policy pairs.
        replay = amp.replay_insert(ts.replay, flat_pairs)
        feature_stats = amp.update_feature_stats(ts.feature_stats, flat_pairs)

        def disc_step(carry, key):
            opt_state, params, stats = carry
            key_expert, key_policy = jax.random.split(key)
            index = jax.random.randint(key_expert, (cfg.disc_batch_size,), 0, expert.shape[0])
            expert_batch = expert[index]  # (D, P)
            stats = amp.update_feature_stats(stats, expert_batch)
            replayed = amp.replay_sample(replay, key_policy, cfg.disc_batch_size)  # (D, P)
            (_, metrics), params, opt_state = disc_update(
                params, stats, expert_batch, replayed, optimizer_state=opt_state
            )
            return (opt_state, params, stats), metrics

        disc_keys = jax.random.split(key_disc_steps, cfg.disc_updates_per_iteration)
        (disc_opt_state, disc_params, feature_stats), disc_metrics = jax.lax.scan(
            disc_step, (ts.disc_optimizer_state, ts.disc_params, feature_stats), disc_keys
        )

        ts = AMPTrainingState(
            ppo_params=ppo_params,
            ppo_optimizer_state=ppo_opt_state,
            obs_normalizer=obs_normalizer,
            disc_params=disc_params,
            disc_optimizer_state=disc_opt_state,
            feature_stats=feature_stats,
            replay=replay,
        )
        metrics = {
            **episodes,
            **{f"ppo/{k}": jnp.mean(v) for k, v in ppo_metrics.items()},
            **{f"disc/{k}": jnp.mean(v) for k, v in disc_metrics.items()},
            "amp/policy_score": jnp.mean(d_policy),
            "reward/style": jnp.mean(r_style),
            "reward/task": jnp.mean(task_reward),
            "reward/total": jnp.mean(reward),
        }
        return ts, env_state, metrics

    # The expert array is an argument, not a closed-over constant baked into the compiled graph.
    iteration = jax.jit(iteration, donate_argnums=(0, 1))
    evaluator = None
    if pc.num_evals > 0 and pc.run_evals:
        evaluator = acting.Evaluator(
            wrap_env(eval_env or env, pc, pc.num_eval_envs, randomization_fn, key_eval_models),
            functools.partial(make_policy, deterministic=pc.deterministic_eval),
            num_eval_envs=pc.num_eval_envs,
            episode_length=pc.episode_length,
            action_repeat=pc.action_repeat,
            key=key_eval,
        )

    # Iterations are counted over the whole run (a resumed one included): their keys, and the
    # evaluation and checkpoint points, do not depend on where the run was stopped.
    steps_per_iteration = pc.env_steps_per_training_step
    num_iterations = max(1, math.ceil(pc.num_timesteps / steps_per_iteration))
    first = start // steps_per_iteration
    last = num_iterations if pc.num_timesteps > start else first
    marks = max(pc.num_evals, 1)  # evaluation and checkpoint points; the last iteration is one
    history = []
    for it in range(first, last):
        key_it = jax.random.fold_in(key_train, it)
        state, env_state, metrics = iteration(state, env_state, expert_pairs, key_it)
        record = {k: float(v) for k, v in jax.device_get(metrics).items()}
        if record.pop(EPISODES_ENDED) == 0:  # no episode ended in this iteration
            record = {k: v for k, v in record.items() if not k.startswith("episode/")}
        step = start + (it + 1 - first) * steps_per_iteration
        record["step"] = float(step)
        at_mark = (it + 1) * marks // num_iterations > it * marks // num_iterations
        if evaluator is not None and at_mark:
            params = (state.obs_normalizer, state.ppo_params.policy)
            evaluated = evaluator.run_evaluation(params, training_metrics={})
            record["eval/episode_reward"] = float(evaluated["eval/episode_reward"])
        history.append(record)
        if progress_fn is not None:
            progress_fn(step, record)
        if checkpoint_fn is not None and at_mark:
            params = (state.obs_normalizer, state.ppo_params.policy, state.ppo_params.value)
            checkpoint_fn(step, host_copy(params), learner_state(state))

    return AMPResult(
        make_policy=make_policy,
        params=(state.obs_normalizer, state.ppo_params.policy, state.ppo_params.value),
        disc_params=state.disc_params,
        feature_stats=state.feature_stats,
        history=history,
    )
