"""Adversarial motion priors (AMP): discriminator, its losses, the style reward, a replay buffer.

AMP (Peng et al. 2021) replaces frame-wise reference tracking with a discriminator ``D(s, s')``
that scores state transitions: trained to output +1 on pairs from the expert motion and -1 on
pairs produced by the policy, its score becomes a *style* reward ``max(0, 1 - 0.25 (d - 1)^2)``
that the policy maximises with PPO. HEX trains its half-kneel skill this way.

Everything here is a pure function of arrays and pytrees, so the trainer
(:mod:`hexjax.wbc.amp_train`) jits it whole. Shape letters: ``B`` batch, ``F`` per-frame AMP
features, ``P = 2F`` a transition pair ``[s, s']``, ``N`` replay capacity.

The discriminator is a brax-style ``init``/``apply`` network (like the policy and value networks
it trains next to), applied to pairs whose two halves were normalised with the same running
mean/std of single-frame features.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
from brax.training import networks
from brax.training.acme import running_statistics, specs
from flax import linen, struct
from jaxtyping import Array, Float, Int, PRNGKeyArray

from hexjax.errors import ConfigError

FeatureStats = running_statistics.RunningStatisticsState

# ---------------------------------------------------------------------------------------------
# Network and input normalisation.


def make_discriminator(
    feature_size: int,
    hidden_layer_sizes: Sequence[int] = (1024, 512),
    activation: Callable[[jax.Array], jax.Array] = linen.relu,
) -> networks.FeedForwardNetwork:
    """An MLP ``D``: ``init(key) -> params``, ``apply(params, x) -> d`` with ``x`` of shape (B, 2F).

    ``apply`` takes *normalised* pairs (see :func:`normalize_pairs`) and returns one unbounded
    score per pair, shape (B,). The defaults are the AMP paper's (1024, 512) ReLU layers.
    """
    if feature_size <= 0:
        raise ConfigError(f"the AMP feature size must be > 0, got {feature_size}")
    module = networks.MLP(layer_sizes=[*hidden_layer_sizes, 1], activation=activation)
    dummy = jnp.zeros((1, 2 * feature_size))  # (1, P)

    def init(key: PRNGKeyArray):
        return module.init(key, dummy)

    def apply(params, x: Float[Array, "B P"]) -> Float[Array, " B"]:
        return jnp.squeeze(module.apply(params, x), axis=-1)

    return networks.FeedForwardNetwork(init=init, apply=apply)


def init_feature_stats(feature_size: int) -> FeatureStats:
    """Running mean/std of single-frame AMP features, shape (F,), starting at mean 0, std 1.

    A small ``std_eps`` keeps features that are constant in the data (common in a single expert
    clip) from being divided by ~0.
    """
    return running_statistics.init_state(
        specs.Array((feature_size,), jnp.dtype("float32")), std_eps=1e-4
    )


def update_feature_stats(stats: FeatureStats, pairs: Float[Array, "B P"]) -> FeatureStats:
    """Fold both frames of each pair into the running statistics."""
    frames = pairs.reshape(-1, pairs.shape[-1] // 2)  # (2B, F)
    return running_statistics.update(stats, frames)


def normalize_pairs(stats: FeatureStats, pairs: Float[Array, "... P"]) -> Float[Array, "... P"]:
    """Normalise ``s`` and ``s'`` with the same per-frame statistics."""
    size = pairs.shape[-1] // 2
    frames = pairs.reshape(*pairs.shape[:-1], 2, size)  # (..., 2, F)
    return running_statistics.normalize(frames, stats).reshape(pairs.shape)


# ---------------------------------------------------------------------------------------------
# Losses and rewards.


def least_squares_loss(
    d_expert: Float[Array, " B"], d_policy: Float[Array, " B"]
) -> Float[Array, ""]:
    """``E_expert[(D - 1)^2] + E_policy[(D + 1)^2]``: the LSGAN objective of AMP.

    Least squares rather than cross-entropy because its gradient does not vanish when ``D``
    separates the two sets well, which keeps the style reward informative for the policy.
    """
    return jnp.mean(jnp.square(d_expert - 1.0)) + jnp.mean(jnp.square(d_policy + 1.0))


def gradient_penalty(
    disc_fn: Callable[[Float[Array, "B P"]], Float[Array, " B"]], x: Float[Array, "B P"]
) -> Float[Array, ""]:
    """``E_b ||grad_x D(x_b)||^2`` (unweighted).

    The per-sample gradients come from one backward pass of ``sum_b D(x_b)``, which is exact
    because the MLP treats samples independently. Penalising the slope on expert samples keeps
    ``D`` from forming a cliff around the expert manifold, which would make the style reward
    useless as a guide.
    """
    grads = jax.grad(lambda z: jnp.sum(disc_fn(z)))(x)  # (B, P)
    return jnp.mean(jnp.sum(jnp.square(grads), axis=-1))


def discriminator_loss(
    disc_params,
    feature_stats: FeatureStats,
    expert_pairs: Float[Array, "B P"],
    policy_pairs: Float[Array, "B P"],
    network: networks.FeedForwardNetwork,
    grad_penalty_weight: float = 10.0,
) -> tuple[Float[Array, ""], dict[str, Float[Array, ""]]]:
    """AMP's discriminator objective: least squares plus ``w/2 * E_expert||grad D||^2``.

    The gradient is taken with respect to the normalised input the network sees.
    """
    x_expert = normalize_pairs(feature_stats, expert_pairs)  # (B, P)
    x_policy = normalize_pairs(feature_stats, policy_pairs)  # (B, P)
    disc_fn = lambda x: network.apply(disc_params, x)  # noqa: E731
    d_expert = disc_fn(x_expert)  # (B,)
    d_policy = disc_fn(x_policy)  # (B,)
    ls = least_squares_loss(d_expert, d_policy)
    gp = gradient_penalty(disc_fn, x_expert)
    loss = ls + 0.5 * grad_penalty_weight * gp
    return loss, {
        "disc_loss": loss,
        "disc_least_squares": ls,
        "disc_grad_penalty": gp,
        "disc_expert_score": jnp.mean(d_expert),
        "disc_policy_score": jnp.mean(d_policy),
    }


def style_reward(d: Float[Array, "..."]) -> Float[Array, "..."]:
    """``max(0, 1 - 0.25 (d - 1)^2)``: 1 at the expert target d = 1, 0 at the policy target -1."""
    return jnp.maximum(0.0, 1.0 - 0.25 * jnp.square(d - 1.0))


def mix_rewards(
    task_reward: Float[Array, "..."],
    style: Float[Array, "..."],
    task_weight: float,
    style_weight: float,
) -> Float[Array, "..."]:
    """``w_task * r_task + w_style * r_style``: the reward PPO sees under AMP."""
    return task_weight * task_reward + style_weight * style


# ---------------------------------------------------------------------------------------------
# Replay buffer of policy pairs: a fixed-size ring.


@struct.dataclass
class ReplayBuffer:
    """A ring buffer of the last ``N`` inserted rows.

    The discriminator sees old policy samples as well as new ones, so it does not forget the
    behaviours the policy has already moved away from (and the policy cannot cycle back to them).
    """

    data: Float[Array, "N P"]
    position: Int[Array, ""]  # next row to write
    size: Int[Array, ""]  # rows filled so far, at most N


def replay_init(capacity: int, row_size: int) -> ReplayBuffer:
    """An empty buffer of ``capacity`` rows of ``row_size`` floats."""
    if capacity <= 0 or row_size <= 0:
        raise ConfigError(
            f"a replay buffer needs capacity > 0 and row_size > 0, got {capacity}, {row_size}"
        )
    return ReplayBuffer(
        data=jnp.zeros((capacity, row_size), jnp.float32),
        position=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def replay_insert(buffer: ReplayBuffer, rows: Float[Array, "B P"]) -> ReplayBuffer:
    """Write ``rows`` in order after the newest row, overwriting the oldest when full.

    A batch larger than the buffer keeps only its last ``N`` rows, as if inserted one at a time.
    """
    capacity = buffer.data.shape[0]
    count = rows.shape[0]
    kept = rows[-capacity:]  # (min(B, N), P)
    start = buffer.position + (count - kept.shape[0])
    index = (start + jnp.arange(kept.shape[0])) % capacity  # (min(B, N),) distinct
    return ReplayBuffer(
        data=buffer.data.at[index].set(kept.astype(buffer.data.dtype)),
        position=(buffer.position + count) % capacity,
        size=jnp.minimum(buffer.size + count, capacity),
    )


def replay_sample(buffer: ReplayBuffer, key: PRNGKeyArray, count: int) -> Float[Array, "B P"]:
    """``count`` rows drawn uniformly, with replacement, from the filled part of the buffer.

    The filled rows are always ``0 .. size-1`` (the ring only wraps once it is full). An empty
    buffer returns zero rows; callers insert before they sample.
    """
    index = jax.random.randint(key, (count,), 0, jnp.maximum(buffer.size, 1))  # (B,)
    return buffer.data[index]
