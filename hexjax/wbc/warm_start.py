"""Start a skill from another skill's trained policy (``TrainConfig.init_from``).

Skills observe overlapping but different vectors, described by each env's
``observation_blocks()`` (named consecutive blocks): stand and walk read the same blocks; the kneel
reads the stand's without gait phase, base velocity and reference command. Each skill
also holds some of its entries fixed: the walk's mode one-hot always says "walk" and its
torso-height command never moves, so its observation normaliser learnt a standard deviation of
zero there (brax clips it to 1e-6), and a value the source never saw comes out a million standard
deviations wide: the policy falls within a few control steps. :func:`adapt` makes the source fit
the new skill:

- inputs of a block both skills have are taken over, normaliser statistics and first-layer rows;
- inputs the source lacks, and inputs the source saw (almost) constant, take the mean and
  standard deviation of the new skill's observations (1 where those are constant too),
  consistently in brax's Welford state so that its next updates stay sane, and their rows in the
  policy's and value's first layers are zero: such weights were never trained (a normalised input
  of zero carries no gradient), and with them at zero the adapted networks compute exactly what
  the source computed on the inputs it knew. Training then learns what the new inputs mean;
- inputs only the source has are dropped: the adapted networks compute what the source did with
  them at their running mean (a normalised zero).

On the compact robot (2026-12-13, CPU, 16 episodes of 10 s in the stand env, no training): the
released walk falls after 8-24 control steps in every episode; adapted, it falls after 101-391
steps (2-7.8 s) in 14 and stays up in 2.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.acme.running_statistics import RunningStatisticsState
from jaxtyping import Array, Float

from hexjax.errors import CheckpointError

MIN_STD = 1e-3  # an input whose source standard deviation is below this was never seen to move


def _count(normalizer: RunningStatisticsState) -> float:
    count = normalizer.count
    return float(count.to_numpy() if hasattr(count, "to_numpy") else count)  # brax's UInt64


Blocks = tuple[tuple[str, int], ...]  # an env's ``observation_blocks()``


def input_map(source: Blocks, target: Blocks) -> np.ndarray:
    """For each target input, the index of the same input in the source's observation (-1 where
    the source has no block of that name); a block of both with other sizes is refused."""
    offsets, at = {}, 0
    for name, size in source:
        offsets[name] = (at, int(size))
        at += int(size)
    index = []
    for name, size in target:
        if name not in offsets:
            index += [-1] * int(size)
            continue
        start, source_size = offsets[name]
        if source_size != int(size):
            raise CheckpointError(
                f"observation block {name!r} has {source_size} entries in the source, {size} "
                "here; start from a run of the same robot and observation settings, or from "
                "scratch (--init-from None)"
            )
        index += range(start, start + source_size)
    return np.asarray(index, np.int64)


def _input_rows(params: Any, taken: np.ndarray, zero: np.ndarray, size: int) -> Any:
    """``params`` of a brax MLP whose first layer reads the target's inputs: source kernel rows
    ``taken``, rows ``zero`` set to zero."""
    layers = params["params"]
    first = "hidden_0" if "hidden_0" in layers else min(layers)  # brax's MLP names hidden_<i>
    kernel = layers[first].get("kernel")
    if kernel is None or kernel.ndim != 2 or kernel.shape[0] != size:
        raise CheckpointError(
            f"the source network's first layer {first!r} is not a ({size}, width) kernel; "
            "start from a run with brax's MLP policy, or from scratch (--init-from None)"
        )
    kernel = jnp.where(jnp.asarray(zero)[:, None], 0.0, kernel[jnp.asarray(taken)])
    return {**params, "params": {**layers, first: {**layers[first], "kernel": kernel}}}


def adapt(
    params: tuple[RunningStatisticsState, Any, Any],
    observations: Float[Array, "N O"],
    source_blocks: Blocks | None = None,
    target_blocks: Blocks | None = None,
    min_std: float = MIN_STD,
) -> tuple[tuple[RunningStatisticsState, Any, Any], list[int]]:
    """The source's ``(normalizer, policy, value)`` fitted to a new skill whose observations
    ``observations`` (a batch from its reset states) come from; returns them and the indices of
    the new skill's inputs that start afresh (absent from the source or never seen to move).

    ``source_blocks`` and ``target_blocks`` (both or neither) are the two envs'
    ``observation_blocks()``; without them both skills observe the same vector.
    """
    normalizer, policy, value = params
    obs = np.asarray(observations, np.float64)
    size = int(np.asarray(normalizer.mean).shape[0])
    if (source_blocks is None) != (target_blocks is None):
        raise ValueError("pass both source_blocks and target_blocks, or neither")
    if source_blocks is None:
        source_blocks = target_blocks = (("observation", size),)
    if sum(n for _, n in source_blocks) != size:
        raise CheckpointError(
            f"the source's normaliser has {size} inputs, its observation blocks "
            f"{sum(n for _, n in source_blocks)}; the source run's sidecar does not describe it"
        )
    index = input_map(source_blocks, target_blocks)
    if obs.ndim != 2 or obs.shape[1] != index.size:
        raise CheckpointError(
            f"observations of shape {obs.shape} do not fit this skill's {index.size} inputs; "
            "pass observations of the env being trained"
        )
    taken = np.maximum(index, 0)  # the source input each target input reads (if not fresh)
    fresh = (index < 0) | (np.asarray(normalizer.std)[taken] < min_std)
    if not fresh.any() and np.array_equal(index, np.arange(size)):
        return params, []
    mean, std = obs.mean(0), obs.std(0)
    new_std = np.where(std > min_std, std, 1.0)

    def fit(source, new):
        source = np.asarray(source)
        return jnp.asarray(np.where(fresh, new, source[taken]), dtype=source.dtype)

    normalizer = normalizer.replace(
        mean=fit(normalizer.mean, mean),
        std=fit(normalizer.std, new_std),
        # brax's Welford state: std = sqrt(summed_variance / count)
        summed_variance=fit(normalizer.summed_variance, new_std**2 * _count(normalizer)),
    )
    policy = _input_rows(policy, taken, fresh, size)
    value = _input_rows(value, taken, fresh, size)
    return (normalizer, policy, value), [int(r) for r in np.flatnonzero(fresh)]


def sample_observations(env, n: int = 256, seed: int = 0) -> jax.Array:
    """Observations of ``n`` reset states of ``env`` (randomised commands and references)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return jax.jit(jax.vmap(env.reset))(keys).obs
